"""The draw-control rule: limits never broken, excess carried (nothing lost),
shares against a brute-force water-filling, strategies, jit/vmap, and the rule
inside a lax.scan with the flow simulator."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow, planning as pl


def _bisect_waterfill(total, w, cap):
    """Reference: bisection on lambda of sum(min(cap, lambda w)) = total."""
    w, cap = np.asarray(w, float), np.asarray(cap, float)
    pos = w > 0
    room = cap[pos].sum()
    if total >= room:
        return np.where(pos, cap, 0.0)
    lo, hi = 0.0, 1.0
    while np.minimum(cap, hi * w)[pos].sum() < total:
        hi *= 2
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        if np.minimum(cap, mid * w)[pos].sum() < total:
            lo = mid
        else:
            hi = mid
    return np.where(pos, np.minimum(cap, hi * w), 0.0)


@pytest.mark.parametrize("seed", range(6))
def test_waterfill_matches_bisection(seed):
    rng = np.random.default_rng(seed)
    D = 9
    w = rng.uniform(0, 3, D) * (rng.random(D) > 0.2)
    cap = rng.uniform(0, 100, D)
    cap[rng.integers(D)] = np.inf
    total = rng.uniform(0, 500)
    got = np.asarray(pl.waterfill(total, jnp.asarray(w), jnp.asarray(cap)))
    want = _bisect_waterfill(total, w, cap)
    np.testing.assert_allclose(got, want, rtol=1e-10, atol=1e-9)
    assert got.sum() == pytest.approx(min(total, cap[w > 0].sum()), rel=1e-12)


def _layout(nx=3, ny=2, s=10.0):
    xy = np.array([(i * s, j * s) for j in range(ny) for i in range(nx)])
    return xy, pl.neighbours_within(xy, pl.default_neighbour_radius(xy))


def _strategies(nb, D):
    return {
        "uniform": pl.Uniform(),
        "sequenced": pl.Sequenced(),
        "band": pl.UniformityBand(2.0, nb),
        "scheduled": pl.Scheduled(),
    }


@pytest.mark.parametrize("name", ["uniform", "sequenced", "band", "scheduled"])
def test_limits_never_broken_and_nothing_lost(name):
    """A schedule that asks for far more than the rates and HOD limits allow."""
    rng = np.random.default_rng(1)
    xy, nb = _layout()
    D, P = len(xy), 14
    tpm = rng.uniform(80, 120, D)
    hod = rng.uniform(10, 30, D)
    rate = rng.uniform(200, 400, D)
    opens = np.array([0, 0, 1, 2, 3, 5])
    ctrl = pl.DrawControl(hod, tpm, rate, opens, _strategies(nb, D)[name])
    targets = rng.uniform(1000, 3000, (P, D))  # about 6x the total rate
    sched, info, final = pl.plan_schedule(targets, ctrl)
    s = np.asarray(sched)
    assert np.all(s >= 0)
    assert np.all(s <= rate[None, :] * (1 + 1e-12))  # max rate per period
    cum = np.cumsum(s, axis=0)
    assert np.all(cum <= hod * tpm * (1 + 1e-12))  # HOD limit
    np.testing.assert_allclose(np.asarray(info.hod_m), cum / tpm, rtol=1e-12)
    if name != "uniform":  # nothing before a drawpoint opens
        for d in range(D):
            assert np.all(s[: opens[d], d] == 0)
    # nothing lost: every period, in = out; over the run, asked = given + carried
    tin = np.asarray(info.target_t) + np.asarray(info.carried_in_t)
    tout = s.sum(1) + np.asarray(info.carried_t)
    np.testing.assert_allclose(tin, tout, rtol=1e-12)
    np.testing.assert_allclose(
        targets.sum(), s.sum() + float(final.carried_t), rtol=1e-12
    )
    assert float(final.carried_t) > 0.5 * targets.sum()  # the excess is carried
    # a drawpoint at its HOD limit is reported closed from the next period on
    lim = np.asarray(info.limit)
    assert set(np.unique(lim)) <= set(range(len(pl.LIMIT_NAMES)))
    full = cum[:-1] >= hod * tpm * (1 - 1e-12)
    assert full.any()
    assert np.all(lim[1:][full] == pl.LIMIT_NAMES.index("closed"))


def test_band_keeps_neighbours_within_the_band():
    rng = np.random.default_rng(3)
    xy, nb = _layout(4, 3)
    D, P = len(xy), 25
    tpm = rng.uniform(50, 150, D)
    band = 1.5
    ctrl = pl.DrawControl(
        1e3, tpm, rng.uniform(100, 600, D), None, pl.UniformityBand(band, nb)
    )
    sched, info, _ = pl.plan_schedule(jnp.full(P, 2000.0), ctrl)
    hod = np.asarray(info.hod_m)
    gap = np.abs(hod[:, :, None] - hod[:, None, :])[:, nb]
    assert gap.max() <= band * (1 + 1e-9)
    # without the band the same rates spread the HODs far wider
    free = pl.DrawControl(1e3, tpm, np.asarray(ctrl.max_rate_t), None, pl.Uniform())
    _, info2, _ = pl.plan_schedule(jnp.full(P, 2000.0), free)
    hod2 = np.asarray(info2.hod_m)
    assert np.abs(hod2[:, :, None] - hod2[:, None, :])[:, nb].max() > 3 * band


def test_uniform_equal_shares_and_scheduled_split():
    D = 4
    ctrl = pl.DrawControl(1e6, np.full(D, 100.0), np.inf, None, pl.Uniform())
    t, st, info = pl.draw_rule(400.0, pl.init_draw_control(ctrl), ctrl)
    np.testing.assert_allclose(np.asarray(t), 100.0)
    sch = pl.DrawControl(1e6, np.full(D, 100.0), 150.0, None, pl.Scheduled())
    req = jnp.asarray([300.0, 100.0, 0.0, 100.0])
    t, st, info = pl.draw_rule(req, pl.init_draw_control(sch), sch)
    # 0 is capped at 150; its excess goes to 1 and 3 in proportion, each to 150;
    # drawpoint 2 asked for nothing and gets nothing; 50 t are carried
    np.testing.assert_allclose(np.asarray(t), [150.0, 150.0, 0.0, 150.0])
    assert float(info.carried_t) == pytest.approx(50.0)
    assert list(np.asarray(info.limit)) == [1, 1, 0, 1]
    # the carried tonnes come first next period
    t2, _, info2 = pl.draw_rule(jnp.zeros(D), st, sch)
    assert float(info2.carried_in_t) == pytest.approx(50.0)


def test_rule_is_pure_jit_vmap_and_errors():
    xy, nb = _layout()
    D = len(xy)
    ctrl = pl.DrawControl(20.0, np.full(D, 100.0), 300.0, None, pl.Uniform())
    tg = jnp.full(6, 2500.0)
    a = pl.plan_schedule(tg, ctrl)[0]
    b = jax.jit(pl.plan_schedule)(tg, ctrl)[0]
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    rates = jnp.asarray([100.0, 300.0, 1000.0])

    def total(rate):
        c = pl.DrawControl(20.0, np.full(D, 100.0), 300.0, None, pl.Uniform())
        c = jax.tree_util.tree_map(lambda x: x, c)
        import equinox as eqx

        c = eqx.tree_at(lambda x: x.max_rate_t, c, jnp.full(D, rate))
        return pl.plan_schedule(tg, c)[0].sum()

    got = jax.vmap(total)(rates)
    np.testing.assert_allclose(np.asarray(got), [6 * 600, 6 * 1800, 12000.0])
    with pytest.raises(ValueError, match="max_rate_t: expected > 0"):
        pl.DrawControl(20.0, np.full(D, 100.0), 0.0)
    with pytest.raises(ValueError, match="hod_limit_m"):
        pl.DrawControl(-1.0, np.full(D, 100.0))
    with pytest.raises(ValueError, match="band_m"):
        pl.UniformityBand(0.0, nb)
    with pytest.raises(ValueError, match=r"strategy.neighbours: expected \(6, 6\)"):
        pl.DrawControl(
            20.0, np.full(D, 100.0), strategy=pl.UniformityBand(1.0, nb[:2, :2])
        )
    with pytest.raises(ValueError, match="target"):
        pl.draw_rule(jnp.ones(3), pl.init_draw_control(ctrl), ctrl)


def test_controlled_scan_with_the_flow_simulator():
    """Rule and simulator in one lax.scan: limits hold to the kernel's half cell,
    exhausted drawpoints close and their tonnes come back, nothing is lost."""
    nx, ny, nz = 7, 6, 6
    mat = np.zeros((nx, ny, nz), np.int32)
    mat[:, :, 4:] = 1
    bm = flow.BlockModel(
        mat, 2700.0, np.full(mat.shape, 0.5), cell_size=1.0, n_materials=2
    )
    dps = flow.Drawpoints(["a", "b", "c"], [(1, 1, 0), (5, 1, 0), (3, 4, 0)])
    cell_t = 2.7  # 1 m cells of 2.7 t/m^3
    tpm = np.full(3, 9 * cell_t)  # a 3 x 3 cell tributary area
    ctrl = pl.DrawControl(3.0, tpm, 20.0, None, pl.Uniform())
    P = 12
    targets = jnp.full(P, 100.0)  # asks for 1200 t; the limits allow 3 * 72.9 t
    st0 = flow.init_state(bm, dps, log_capacity=2000)
    (fs, cs), (rec, info) = jax.jit(
        lambda s, t: pl.controlled_scan(
            s, t, flow.FlowParams(3.0, 0.0), ctrl, key=jax.random.key(0)
        )
    )(st0, targets)
    drawn = np.asarray(rec.tonnes)
    given = np.asarray(info.tonnes)
    assert np.all(given <= 20.0 + 1e-12)
    # the kernel draws whole cells: per drawpoint, cumulative drawn within half a
    # cell of cumulative given, so the HOD limit holds to half a cell
    cum = np.cumsum(drawn, 0)
    assert np.all(cum <= np.cumsum(given, 0) + 0.5 * cell_t + 1e-9)
    assert np.all(cum[-1] <= 3.0 * tpm + 0.5 * cell_t + 1e-9)
    # mass: asked = drawn + still owed in the flow state + carried by the rule
    np.testing.assert_allclose(
        float(targets.sum()),
        drawn.sum() + float(np.asarray(fs.owed).sum()) + float(cs.carried_t),
        rtol=1e-12,
    )


def test_controlled_scan_closes_an_exhausted_drawpoint():
    """A drawpoint whose column runs out is closed; what it still owed returns to
    the rule's carried tonnes (and goes to the other drawpoint), nothing lost."""
    nx, ny, nz = 6, 3, 4
    mat = np.zeros((nx, ny, nz), np.int32)
    cave = np.zeros(mat.shape, bool)
    cave[0, 1, :] = True  # drawpoint a: a single column of 4 cells
    cave[3:, :, :] = True  # drawpoint b: a wide block
    bm = flow.BlockModel(mat, 1000.0, np.full(mat.shape, 0.5), cave=cave, cell_size=1.0)
    dps = flow.Drawpoints(["a", "b"], [(0, 1, 0), (4, 1, 0)])
    ctrl = pl.DrawControl(1e3, np.full(2, 1.0), 3.0, None, pl.Uniform())
    targets = jnp.full(6, 4.0)  # 2 t each per period; a holds 4 t in all
    st0 = flow.init_state(bm, dps, log_capacity=200)
    (fs, cs), (rec, info) = pl.controlled_scan(
        st0, targets, flow.FlowParams(3.0, 0.0), ctrl, key=jax.random.key(1)
    )
    ex = np.asarray(rec.exhausted)
    assert ex[:, 0].any() and not ex[:, 1].any()
    assert bool(cs.closed[0]) and not bool(cs.closed[1])
    first = int(np.argmax(ex[:, 0]))
    given = np.asarray(info.tonnes)
    assert np.all(given[first + 1 :, 0] == 0)  # closed: nothing more given to a
    drawn = np.asarray(rec.tonnes)
    assert drawn[:, 0].sum() == pytest.approx(4.0)  # a's whole column
    np.testing.assert_allclose(
        float(targets.sum()),
        drawn.sum() + float(np.asarray(fs.owed).sum()) + float(cs.carried_t),
        rtol=1e-12,
    )
    assert float(fs.owed[0]) == 0.0


def test_band_hand_worked_line_of_three():
    """A - B - C in a line (A, C both neighbours of B only), 100 t/m each, band
    2 m, B's rate 100 t (1 m) per period, A and C unlimited. By hand: B can reach
    1 m, so A and C can reach 1 + 2 = 3 m (300 t). Asked 900 t: 300, 100, 300
    given, 200 carried (pass 1: 200, 100, 200 under the band from 0 m; pass 2:
    100, 0, 100 from B's 1 m; pass 3 places nothing). Asked 400 t: equal shares,
    B capped: 400 = 100 + 2 x 150: 150, 100, 150 in one pass. The old rule (one
    pass: the band from the start-of-period HODs) gave 200, 100, 200 for the
    first, carrying 400 t."""
    nb = np.array([[0, 1, 0], [1, 0, 1], [0, 1, 0]], bool)
    ctrl = pl.DrawControl(
        1e3, np.full(3, 100.0), np.array([np.inf, 100.0, np.inf]), None,
        pl.UniformityBand(2.0, nb),
    )  # fmt: skip
    st = pl.init_draw_control(ctrl)
    given, nxt, info = pl.draw_rule(900.0, st, ctrl)
    np.testing.assert_allclose(np.asarray(given), [300.0, 100.0, 300.0], rtol=1e-12)
    assert float(nxt.carried_t) == pytest.approx(200.0, rel=1e-12)
    assert [pl.LIMIT_NAMES[k] for k in np.asarray(info.limit)] == [
        "band", "rate", "band",
    ]  # fmt: skip
    given, _, _ = pl.draw_rule(400.0, st, ctrl)
    np.testing.assert_allclose(np.asarray(given), [150.0, 100.0, 150.0], rtol=1e-12)
    # over two periods B (the slow one) holds A and C within 2 m of it: 2 m and 4 m
    sched, info, _ = pl.plan_schedule(jnp.full(2, 900.0), ctrl)
    np.testing.assert_allclose(np.asarray(info.hod_m)[-1], [4.0, 2.0, 4.0])


def test_band_does_not_cap_the_advance():
    """Neighbours that can all advance advance together: with 3 m per period of
    room under the rate and a 0.5 m band, every drawpoint of an equal layout
    advances 3 m per period, not 0.5 m (the old rule's rate cap)."""
    xy, nb = _layout(4, 3)
    D = len(xy)
    ctrl = pl.DrawControl(1e3, np.full(D, 100.0), 300.0, None,
                          pl.UniformityBand(0.5, nb))  # fmt: skip
    sched, info, final = pl.plan_schedule(jnp.full(5, 300.0 * D), ctrl)
    np.testing.assert_allclose(np.asarray(sched), 300.0, rtol=1e-12)
    assert float(final.carried_t) == pytest.approx(0.0, abs=1e-9)


@pytest.mark.parametrize("seed", range(4))
def test_band_invariant_with_sequenced_opening(seed):
    """Random tonnes per m, rates, HOD limits and openings: at the end of each
    period live neighbours that started it within the band end within it, and a
    drawpoint that started above the band over a live neighbour either did not
    advance or ended within the band of it."""
    rng = np.random.default_rng(seed)
    xy, nb = _layout(4, 3)
    D, P, band = len(xy), 20, 1.0
    tpm = rng.uniform(50, 150, D)
    ctrl = pl.DrawControl(
        rng.uniform(6, 15, D), tpm, rng.uniform(50, 400, D),
        rng.integers(0, 6, D), pl.UniformityBand(band, nb),
    )  # fmt: skip
    targets = rng.uniform(500, 3000, P)
    st = pl.init_draw_control(ctrl)
    nbs = np.asarray(ctrl.strategy.neighbours)
    rule = jax.jit(pl.draw_rule)
    waited = 0
    for p in range(P):
        h0 = np.asarray(st.drawn_t) / tpm
        live = (np.asarray(ctrl.open_period) <= p) & (
            np.asarray(st.drawn_t) < np.asarray(ctrl.hod_limit_m) * tpm * (1 - 1e-12)
        )
        given, st, info = rule(targets[p], st, ctrl)
        h1 = np.asarray(info.hod_m)
        for a in range(D):
            for b in range(D):
                if not (nbs[a, b] and live[a] and live[b]):
                    continue
                if h1[a] > h0[a] + 1e-12:
                    assert h1[a] - h1[b] <= band + 1e-9, (p, a, b)
                elif h0[a] - h0[b] > band:
                    waited += 1
    assert waited > 0  # the case of a drawpoint waiting for a neighbour occurs
