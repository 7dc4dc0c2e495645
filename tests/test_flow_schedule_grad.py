"""Gradients of expected flow outputs with respect to the draw schedule, under the
Bernoulli cell count (``FlowParams(draw_count="bernoulli")``), in both backends.

References independent of the estimator: (a) closed forms: in a one-cell-wide
column (solid rock around it) every void climbs straight up, so the k-th cell a
drawpoint draws is the one that stood k - 1 cells above it; with ore below height H
and waste above, the waste drawn over P periods is c max(S - H, 0) and dilution has
reported iff S > H, S = sum_p N_p, N_p = floor(x_p) + Bernoulli(frac_p): a sum of
independent Bernoullis (Poisson binomial), whose expectation is written out over the
2^P outcomes and differentiated with ``jax.grad`` of that formula; (b) common-
random-number (CRN) central finite differences of ensemble means on a small mine of
two drawpoints whose draw zones mix (n = 1); (c) the count's exact distribution
(chi-square over the joint outcomes of every drawpoint and period) and its score's
exact values; (d) mass conservation and same-key reproducibility with the count on.

Tolerances: with fixed keys every check is deterministic. The estimator averages R
independent replicates, so it is close to normal; ``K_SE = 4`` standard errors is
exceeded by a correct estimator with probability 6e-5 per check, about 1e-3 over the
~20 checks of this file. Against a CRN quotient the two standard errors add in
quadrature (the quotient runs on other keys, so the two are independent); the
quotient has no bias here: along one coordinate the expected loss is linear between
whole cells (its count is floor + Bernoulli of frac, frac linear in the tonnes) and
every t +- h stays inside one such interval. Each check also has power: the same
test rejects the estimate with the wrong sign (and where stated doubled or halved).
"""

import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import stats

from jaxcave import flow

K_SE = 4.0
_needs_native = pytest.mark.skipif(
    not flow.native_available(), reason="no C compiler for the native kernel"
)
BACKENDS = ["jax", pytest.param("native", marks=_needs_native)]
BERN = flow.FlowParams(1.0, 0.0, draw_count="bernoulli")


def _assert_within_and_has_power(est, exact, se, what, factors=(-1.0, 2.0, 0.5)):
    z = (est - exact) / se
    assert abs(z) < K_SE, (what, est, exact, se, z)
    for f in factors:
        assert abs((f * est - exact) / (abs(f) * se)) > K_SE, (what, "no power", f)


# ---- (a) and (c): isolated one-cell-wide columns -----------------------------------

H_ORE = (5, 3)  # ore height (cells) of each column; waste above
NZ = 12


def _columns():
    """Two one-cell-wide columns of NZ cells (at x = 1 and x = 3), rock around."""
    mat = np.zeros((5, 3, NZ), np.int32)
    cave = np.zeros(mat.shape, bool)
    for x, h in zip((1, 3), H_ORE, strict=True):
        mat[x, 1, h:] = 1
        cave[x, 1, :] = True
    bm = flow.BlockModel(mat, 2500.0, 1.0, cave=cave, cell_size=2.0)
    dps = flow.Drawpoints(["a", "b"], [(1, 1, 0), (3, 1, 0)])
    return bm, dps, float(bm.cell_tonnes[1, 1, 0])


#: cells per period (P = 3) for each column: fractions chosen away from 0 and 1,
#: and S straddles H so that both losses move with every period's tonnes
CELLS = np.array([[2.4, 1.5], [1.6, 0.6], [1.3, 1.4]])


def _closed(t, c, H):
    """E[waste tonnes], P(dilution reported) of one column, tonnes t (P,)."""
    x = t / c
    k, f = jnp.floor(x), x - jnp.floor(x)
    e_w = e_d = 0.0
    for b in itertools.product((0, 1), repeat=t.shape[0]):
        b = jnp.asarray(b, t.dtype)
        pr = jnp.prod(jnp.where(b > 0, f, 1.0 - f))
        S = jnp.sum(k) + jnp.sum(b)
        e_w = e_w + pr * c * jnp.maximum(S - H, 0.0)
        e_d = e_d + pr * jnp.where(S > H, 1.0, 0.0)
    return e_w, e_d


def _waste(st, h):  # waste tonnes per period, both drawpoints (P,)
    return jnp.sum(h.tonnes_by_material[:, :, 1], axis=1)


#: replicates: the chi-square of (c) has 64 joint outcomes, the rarest expected
#: ~15 times; on the mine the score's standard error (~0.02 waste t per t)
#: resolves slopes of ~0.25 with the wrong sign rejected
R = 4000
#: one extraction log for every run: with the same grid, drawpoints and R, every
#: test shares one compiled kernel (the default log grows with the tonnes)
LOG = 64


def _start(bm, dps, n):
    return flow.batch_states(flow.init_state(bm, dps, log_capacity=LOG), n)


@pytest.fixture(scope="module", params=BACKENDS)
def column_runs(request):
    bm, dps, c = _columns()
    keys = jax.random.split(jax.random.key(3), R)
    st, h = flow.simulate_ensemble(
        bm, dps, CELLS * c, BERN, keys=keys, states=_start(bm, dps, R),
        progress=False, backend=request.param,
    )  # fmt: skip
    return request.param, bm, dps, c, keys, st, h


def test_closed_form_one_boundary_per_drawpoint(column_runs):
    backend, bm, dps, c, keys, st, h = column_runs
    t = jnp.asarray(CELLS * c)
    waste_dp = np.asarray(h.tonnes_by_material[..., 1])  # (R, P, D)
    report = (waste_dp.sum(axis=1) > 0).astype(float)  # (R, D)
    scores = h.schedule_score
    for d, H in enumerate(H_ORE):
        ew, ed = _closed(t[:, d], c, H)
        gw = jax.grad(lambda tt, d=d, H=H: _closed(tt, c, H)[0])(t[:, d])
        gd = jax.grad(lambda tt, d=d, H=H: _closed(tt, c, H)[1])(t[:, d])
        for L, e, g, what in (
            (waste_dp[:, :, d].sum(1), ew, gw, "waste"),
            (report[:, d], ed, gd, "reported"),
        ):
            mean, est, se = flow.schedule_score_estimate(L, scores)
            sd = L.std(ddof=1) / np.sqrt(L.shape[0])
            assert abs(float(mean) - float(e)) < K_SE * sd, (what, d, mean, e)
            for p in range(CELLS.shape[0]):
                _assert_within_and_has_power(
                    float(est[p, d]), float(g[p]), float(se[p, d]), (what, d, p)
                )
                # the other column's tonnes do not reach this one: gradient 0
                o = 1 - d
                assert abs(float(est[p, o])) < K_SE * float(se[p, o]), (what, d, p)
        # per-period terms (the causal estimator) of this column's waste
        mean, est, se = flow.schedule_score_estimate(waste_dp[:, :, d], scores)
        assert np.all(np.asarray(se[1:, d]) <= np.asarray(
            flow.schedule_score_estimate(waste_dp[:, :, d].sum(1), scores)[2][1:, d]
        ) * 1.001)  # fmt: skip
        for p in range(CELLS.shape[0]):
            _assert_within_and_has_power(
                float(est[p, d]), float(gw[p]), float(se[p, d]), ("togo", d, p)
            )


def test_schedule_grad_runs_the_estimate(column_runs):
    backend, bm, dps, c, keys, st, h = column_runs
    # the same keys and schedule: the same runs, so the same estimate exactly
    m, g, se = flow.schedule_grad(
        _waste, BERN, keys, bm, dps, CELLS * c, states=_start(bm, dps, R),
        backend=backend,
    )  # fmt: skip
    # _waste gives one term per period: the causal (reward-to-go) estimate
    per_period = np.asarray(h.tonnes_by_material[..., 1]).sum(-1)  # (R, P)
    m2, g2, se2 = flow.schedule_score_estimate(per_period, h.schedule_score)
    np.testing.assert_allclose(np.asarray(g), np.asarray(g2), rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(float(m), float(m2), rtol=1e-12)


@pytest.mark.slow  # plumbing, but a compile per batch shape and a Python loop
@_needs_native
def test_schedule_grad_batches_and_python_losses_give_the_same_estimate():
    bm, dps, c = _columns()
    keys = jax.random.split(jax.random.key(8), 200)
    run = dict(backend="native")
    ref = flow.schedule_grad(_waste, BERN, keys, bm, dps, CELLS * c, **run)
    got = flow.schedule_grad(_waste, BERN, keys, bm, dps, CELLS * c,
                             batch_size=100, vmap_loss=False, **run)  # fmt: skip
    for a, b in zip(ref, got, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    with pytest.raises(ValueError, match=r"loss returned shape \(2,\)"):
        flow.schedule_grad(lambda st, h: h.tonnes[0], BERN, keys, bm, dps,
                           CELLS * c, **run)  # fmt: skip


def test_count_distribution_chi_square_and_exact_score(column_runs):
    backend, bm, dps, c, keys, st, h = column_runs
    N = np.asarray(h.cells)  # (R, P, D): the columns never block, so cells = count
    k = np.floor(CELLS)
    f = CELLS - k
    B = N - k[None]
    assert set(np.unique(B)) <= {0, 1}, np.unique(B)
    # joint outcome of the 6 Bernoullis, against the product law
    idx = (B.reshape(B.shape[0], -1) * (2 ** np.arange(6))).sum(1)
    obs = np.bincount(idx.astype(int), minlength=64)
    fl = f.reshape(-1)
    exp = (
        np.array(
            [np.prod(np.where((i >> np.arange(6)) & 1, fl, 1 - fl)) for i in range(64)]
        )
        * B.shape[0]
    )
    assert exp.min() > 5  # the chi-square approximation holds
    chi2 = float(((obs - exp) ** 2 / exp).sum())
    # 63 degrees of freedom; reject at 1e-4 (fixed keys: deterministic)
    assert chi2 < stats.chi2.ppf(1 - 1e-4, 63), chi2
    # exact mean and variance of the tonnes: E = t, Var = c^2 f (1 - f)
    tn = np.asarray(h.tonnes)
    se = np.sqrt(c**2 * f * (1 - f) / tn.shape[0])
    assert np.all(np.abs(tn.mean(0) - CELLS * c) < K_SE * se)
    # the score: +1/(c f) if the Bernoulli came up, -1/(c (1 - f)) if not
    want = np.where(B > 0, 1.0 / (c * f), -1.0 / (c * (1 - f)))
    np.testing.assert_allclose(np.asarray(h.schedule_score), want, rtol=1e-12)


def test_whole_cells_owed_give_a_certain_count_and_zero_score():
    bm, dps, c = _columns()
    keys = jax.random.split(jax.random.key(0), R)
    sched = np.array([[2.0, 0.0], [1.0, 3.0]]) * c
    _, h = flow.simulate_ensemble(
        bm, dps, sched, BERN, keys=keys, states=_start(bm, dps, R), progress=False
    )
    np.testing.assert_array_equal(
        np.asarray(h.cells), np.broadcast_to(sched / c, (R, 2, 2))
    )
    np.testing.assert_array_equal(np.asarray(h.schedule_score), 0.0)


# ---- (b) and (d): a small mine of two drawpoints -----------------------------------


def _mine():
    # the columns' grid and drawpoints (one compiled kernel for every test), all
    # caved: the draw zones of the two drawpoints mix
    mat = np.zeros((5, 3, NZ), np.int32)
    mat[:, :, 2:] = 1  # ore below z = 2, waste above
    air = np.zeros(mat.shape, bool)
    air[:, :, 8:] = True
    bm = flow.BlockModel(mat, 2500.0, 1.0, air=air, cell_size=2.0)
    dps = flow.Drawpoints(["a", "b"], [(1, 1, 0), (3, 1, 0)])
    c = float(bm.cell_tonnes[0, 0, 0])
    # fractions 1/2: t +- h/c stays inside one whole-cell interval
    return bm, dps, c, np.array([[2.5, 1.5], [1.5, 2.5]]) * c


def _total_waste(st, h):
    return jnp.sum(h.tonnes_by_material[:, :, 1])


def _losses(bm, dps, sched, keys, backend):
    st, h = flow.simulate_ensemble(
        bm, dps, sched, BERN, keys=keys, states=_start(bm, dps, keys.shape[0]),
        progress=False, backend=backend,
    )  # fmt: skip
    return np.asarray(
        jax.vmap(_total_waste, in_axes=(flow.replicate_axes(st), 0))(st, h)
    )


@pytest.fixture(scope="module", params=BACKENDS)
def mine_runs(request):
    bm, dps, c, sched = _mine()
    keys = jax.random.split(jax.random.key(1), R)
    st, h = flow.simulate_ensemble(
        bm, dps, sched, BERN, keys=keys, states=_start(bm, dps, R),
        progress=False, backend=request.param,
    )  # fmt: skip
    return request.param, bm, dps, c, sched, keys, st, h


def test_schedule_grad_matches_crn_finite_differences(mine_runs):
    backend, bm, dps, c, sched, keys, st, h = mine_runs
    mean, g, se = flow.schedule_grad(
        _total_waste, BERN, keys, bm, dps, sched, states=_start(bm, dps, R),
        backend=backend,
    )  # fmt: skip
    k2 = jax.random.split(jax.random.key(2), R)  # the quotient's own keys
    hh = 0.25 * c
    for p, d in itertools.product(range(2), range(2)):
        e = np.zeros_like(sched)
        e[p, d] = hh
        diff = (_losses(bm, dps, sched + e, k2, backend)
                - _losses(bm, dps, sched - e, k2, backend)) / (2 * hh)  # fmt: skip
        fd, se_fd = diff.mean(), diff.std(ddof=1) / np.sqrt(R)
        assert abs(fd) > K_SE * se_fd  # a real slope
        tol = K_SE * np.hypot(float(se[p, d]), se_fd)
        assert abs(float(g[p, d]) - fd) < tol, (p, d, float(g[p, d]), fd, tol)
        # the wrong sign fails the same check
        assert abs(-float(g[p, d]) - fd) > tol, (p, d, "no power")


def test_mass_conserved_and_same_key_same_run(mine_runs):
    backend, bm, dps, c, sched, keys, st, h = mine_runs
    # the same keys again: the same run, bit for bit
    st2, h2 = flow.simulate_ensemble(
        bm, dps, sched, BERN, keys=keys, states=_start(bm, dps, R),
        progress=False, backend=backend,
    )  # fmt: skip
    for a, b in ((st, st2), (h, h2)):
        for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    gran = int(np.asarray(bm.granular).sum())
    tonnes = np.asarray(st.parcel_density) * (bm.cell_size**3 / 1000.0)
    grid, logm = np.asarray(st.grid), np.asarray(st.log_marker)
    n_log = np.asarray(st.log_count)
    tn = np.asarray(h.tonnes)  # (R, P, D)
    for r in range(R):
        logged = logm[r, : n_log[r]]
        held = np.concatenate([grid[r][grid[r] >= 0], logged])
        # every parcel once: in the grid or in the extraction log
        assert held.size == gran and np.unique(held).size == gran, r
        # whole cells: the tonnes drawn are the logged cells' tonnes
        assert n_log[r] == int(np.asarray(h.cells[r]).sum())
        np.testing.assert_allclose(tn[r].sum(), tonnes[logged].sum(), rtol=1e-12)
    # another key, another count somewhere (the fractions are 1/2)
    assert len({tuple(np.asarray(h.cells[r]).reshape(-1)) for r in range(8)}) > 1
    # the expected tonnes are the schedule: Var(N c) = c^2 f (1 - f) = c^2 / 4
    assert np.all(np.asarray(h.owed) == 0.0)  # everything owed was drawn
    se = c / 2 / np.sqrt(R)
    assert np.all(np.abs(tn.mean(0) - sched) < K_SE * se), tn.mean(0) - sched
    assert np.all(np.abs(tn.mean(0) - sched) > 0)  # random, not the schedule itself


# ---- the option and its checks -----------------------------------------------------


def test_default_count_is_nearest_and_records_no_score():
    assert flow.FlowParams().draw_count == "nearest"
    bm, dps, c, sched = _mine()
    backend = "native" if flow.native_available() else "jax"  # no JAX compile
    _, h = flow.simulate(bm, dps, sched, flow.FlowParams(1.0), key=jax.random.key(0),
                         progress=False, backend=backend)  # fmt: skip
    np.testing.assert_array_equal(np.asarray(h.schedule_score), 0.0)
    # nearest: the remainder is carried, so the total is the schedule's within
    # a cell
    assert abs(float(np.asarray(h.tonnes).sum()) - sched.sum()) <= c
    assert flow.with_score(BERN).draw_count == "bernoulli"


def test_bad_inputs_name_the_field():
    with pytest.raises(ValueError, match="draw_count='poisson'"):
        flow.FlowParams(draw_count="poisson")
    bm, dps, c, sched = _mine()
    keys = jax.random.split(jax.random.key(0), 4)
    with pytest.raises(ValueError, match="draw_count='nearest'.*'bernoulli'"):
        flow.schedule_grad(_total_waste, flow.FlowParams(), keys, bm, dps, sched)
    with pytest.raises(ValueError, match=r"scores \(R, P, D\)"):
        flow.schedule_score_estimate(np.zeros(4), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="at least 2"):
        flow.schedule_score_estimate(np.zeros(1), np.zeros((1, 2, 2)))
    with pytest.raises(ValueError, match="baseline"):
        flow.schedule_score_estimate(np.zeros(4), np.zeros((4, 2, 2)), baseline="x")
    with pytest.raises(ValueError, match="draw_count"):
        flow.log_capacity_for(bm, sched, "poisson")


def test_pathwise_gradient_in_the_tonnes_raises_naming_schedule_grad():
    bm, dps, c, sched = _mine()
    st0 = flow.init_state(bm, dps, log_capacity=64)

    def f(t):
        _, rec = flow.run_period(st0, t, BERN, key=jax.random.key(0))
        return jnp.sum(rec.tonnes_by_material[:, 1])

    with pytest.raises(flow.PathwiseGradientError, match="schedule_grad"):
        jax.grad(f)(jnp.asarray(sched[0]))


@pytest.mark.slow  # 5x the replicates, both orders: a tighter check of the same slopes
@pytest.mark.parametrize("order", ["sequential", "sweep"])
@pytest.mark.parametrize("backend", BACKENDS)
def test_schedule_grad_many_replicates(backend, order):
    bm, dps, c, sched = _mine()
    n = 5 * R
    prm = flow.FlowParams(1.0, 0.0, order=order, draw_count="bernoulli")
    st0 = flow.batch_states(flow.init_state(bm, dps, log_capacity=LOG), n)
    keys = jax.random.split(jax.random.key(21), n)
    _, g, se = flow.schedule_grad(
        _total_waste, prm, keys, bm, dps, sched, states=st0, backend=backend
    )
    k2 = jax.random.split(jax.random.key(22), n)
    hh = 0.25 * c

    def losses(s):
        st, h = flow.simulate_ensemble(
            bm, dps, s, prm, keys=k2, states=st0, progress=False, backend=backend
        )
        ax = (flow.replicate_axes(st), 0)
        return np.asarray(jax.vmap(_total_waste, in_axes=ax)(st, h))

    for p, d in itertools.product(range(2), range(2)):
        e = np.zeros_like(sched)
        e[p, d] = hh
        diff = (losses(sched + e) - losses(sched - e)) / (2 * hh)
        fd, se_fd = diff.mean(), diff.std(ddof=1) / np.sqrt(n)
        tol = K_SE * np.hypot(float(se[p, d]), se_fd)
        assert abs(float(g[p, d]) - fd) < tol, (p, d, float(g[p, d]), fd, tol)
        # wrong sign, doubled and halved all fail at these replicates
        for f in (-1.0, 2.0, 0.5):
            tol_f = K_SE * np.hypot(abs(f) * float(se[p, d]), se_fd)
            assert abs(f * float(g[p, d]) - fd) > tol_f, (p, d, f, "no power")
