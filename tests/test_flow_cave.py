"""The cave over time: growth with swell, the propagation rule, free fall, rilling.

References are closed forms independent of the code: a collapsed 1D pile is the
triangle of the angle of repose holding the same mass; the propagation rule's
advance follows from its stated limit, rate and swell; caving ``t`` cells of swell
``s`` closes the air gap by ``(s - 1) t`` cells; every marker is conserved exactly
(set equality against the blocks that have a parcel).
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow
from jaxcave.flow import _cave as C


def _state(cave=None, air=None, shape=(5, 5, 20), h=1.0, dps=((2, 2, 0),), dens=2000.0):
    mat = np.zeros(shape, int)
    bm = flow.BlockModel(mat, dens, 0.3, cave=cave, air=air, cell_size=h)
    d = flow.Drawpoints([f"d{i}" for i in range(len(dps))], list(dps))
    st = flow.init_state(bm, d, log_capacity=64)
    return bm, d, st


def _heights(st):
    return (np.asarray(flow.cell_markers(st)) >= 0).sum(axis=2)


def _markers(st):
    cm = np.asarray(flow.cell_markers(st))
    return np.sort(cm[cm >= 0])


_free_fall = jax.jit(C.free_fall)
_propagate = jax.jit(C.propagate)
_cave_to = jax.jit(C.cave_to)
_profile = jax.jit(C.cave_profile)
_rill = jax.jit(C.rill)


def _with_period(st, p):
    return eqx.tree_at(lambda s: s.period, st, jnp.asarray(p, jnp.int32))


# --- free fall ----------------------------------------------------------------------


def test_free_fall_is_a_column_permutation_with_fall_distances():
    shape = (3, 3, 10)
    cave = np.zeros(shape, bool)
    cave[:, :, :8] = True
    air = np.zeros(shape, bool)
    air[1, 1, 2:5] = True  # a hole under three parcels (5, 6, 7) in one column
    _, _, st = _state(cave, air, shape, h=2.0, dps=((0, 0, 0),))
    before = _markers(st)
    st2, fallen = _free_fall(st)
    assert int(fallen) == 3
    np.testing.assert_array_equal(_markers(st2), before)
    col = np.asarray(flow.cell_markers(st2))[1, 1]
    base = (1 * 3 + 1) * 10
    # order kept, parcels at the bottom, empties on top, rock cap untouched
    np.testing.assert_array_equal(col[:5], base + np.array([0, 1, 5, 6, 7]))
    assert np.all(col[5:8] < 0) and np.all(col[8:] == flow.ROCK)
    dist = np.asarray(st2.parcel_distance)
    np.testing.assert_allclose(dist[base + np.array([5, 6, 7])], 3 * 2.0)
    assert dist[base + 1] == 0.0


# --- cave growth and swell ----------------------------------------------------------


def test_caving_closes_the_air_gap_by_the_swell_and_conserves_parcels():
    shape = (4, 4, 20)
    cave = np.zeros(shape, bool)
    cave[:, :, :8] = True
    air = np.zeros(shape, bool)
    air[:, :, 4:8] = True  # 4-cell air gap under the cave back at k = 8
    _, _, st = _state(cave, air, shape, h=2.0, dps=((0, 0, 0),))
    cv = C.init_cave_state(st)
    spec = C.CaveSpec(swell=1.25)
    p0 = _profile(st, cv)
    np.testing.assert_allclose(p0["air_gap_m"], 4 * 2.0)
    np.testing.assert_allclose(p0["cave_back_m"], 8 * 2.0)
    mask = np.zeros(shape, bool)
    mask[:, :, :8] = True
    mask[1, 2, :12] = True  # one column caves 4 more cells
    st2, cv2, n = _cave_to(st, cv, mask, spec)
    st2, fallen = _free_fall(st2)
    assert int(n) == 4 and int(fallen) == 4
    p = _profile(st2, cv2)
    # closed form: cave back +4 cells, gap - (1.25 - 1) * 4 cells
    assert float(p["cave_back_m"][1, 2]) == 12 * 2.0
    np.testing.assert_allclose(float(p["air_gap_m"][1, 2]), (4 - 0.25 * 4) * 2.0)
    np.testing.assert_allclose(float(p["muck_top_m"][1, 2]), (8 + 0.25 * 4) * 2.0)
    np.testing.assert_allclose(float(p["air_gap_m"][0, 0]), 8.0)
    bal = C.parcel_balance(st2, cv2)
    assert bal["ok"] and bal["parcels"] == 4 * 4 * 4 + 4
    assert bal["tonnes_accounted"] == bal["tonnes_expected"]
    # the new parcels are the caved blocks themselves (marker = cell id)
    col = np.asarray(flow.cell_markers(st2))[1, 2]
    base = (1 * 4 + 2) * 20
    np.testing.assert_array_equal(col[4:8], base + np.arange(8, 12))
    assert np.all(np.asarray(cv2.caved_period)[base + np.arange(8, 12)] == 0)
    assert np.all(np.asarray(cv2.excess)[base + np.arange(8, 12)] == 0.25)


# --- the propagation rule -----------------------------------------------------------


def _gap_state(gap=8, back=10, nz=40):
    shape = (3, 3, nz)
    cave = np.zeros(shape, bool)
    cave[:, :, :back] = True
    air = np.zeros(shape, bool)
    air[:, :, back - gap : back] = True
    return _state(cave, air, shape, h=1.0, dps=((0, 0, 0),))


def _propagate_periods(st, spec, P):
    cv = C.init_cave_state(st)
    backs, gaps = [], []
    for p in range(P):
        st = _with_period(st, p)
        st, cv, _ = _propagate(st, cv, spec)
        st, _ = _free_fall(st)
        prof = _profile(st, cv)
        backs.append(float(prof["cave_back_m"][1, 1]))
        gaps.append(float(prof["air_gap_m"][1, 1]))
    return st, cv, backs, gaps


def test_propagation_advances_at_the_stated_rate_while_the_gap_exceeds_the_limit():
    # no swell: the gap never closes, so the back advances at exactly the rate:
    # floor((p + 1) r / h) - floor(p r / h) cells = 2, 3, 2, 3 for r = 2.5 m
    _, _, st = _gap_state()
    spec = C.CaveSpec(swell=1.0, propagation_limit_m=0.5, propagation_rate_m=2.5)
    st, cv, backs, gaps = _propagate_periods(st, spec, 4)
    assert backs == [12.0, 15.0, 17.0, 20.0]
    assert gaps == [8.0] * 4
    assert C.parcel_balance(st, cv)["ok"]


def test_propagation_stops_at_the_limit_by_bulking():
    # swell 1.25: each caved cell closes 0.25 m of gap; from 8 m to the 3 m limit
    # takes ceil(5 / 0.25) = 20 cells, capped at 10 per period: 10, 10, then none
    _, _, st = _gap_state()
    spec = C.CaveSpec(swell=1.25, propagation_limit_m=3.0, propagation_rate_m=10.0)
    st, cv, backs, gaps = _propagate_periods(st, spec, 3)
    assert backs == [20.0, 30.0, 30.0]
    np.testing.assert_allclose(gaps, [5.5, 3.0, 3.0])
    bal = C.parcel_balance(st, cv)
    assert bal["ok"] and bal["parcels"] == 9 * 2 + 9 * 20


def test_propagation_chokes_when_the_swollen_rock_does_not_fit():
    # gap 1 cell, swell 1.6: one cell fits (0.6 <= 1), a second does not (0.6 > 0.4)
    _, _, st = _gap_state(gap=1)
    spec = C.CaveSpec(swell=1.6, propagation_limit_m=0.0, propagation_rate_m=5.0)
    _, _, backs, gaps = _propagate_periods(st, spec, 2)
    assert backs == [11.0, 11.0]
    np.testing.assert_allclose(gaps, [0.4, 0.4])


# --- rilling ------------------------------------------------------------------------


@pytest.mark.parametrize("deg", [26.57, 35.0, 45.0, 60.0])
def test_rilled_tower_is_the_repose_triangle_within_one_cell(deg):
    # a 1D tower of N parcels against a wall collapses to H(x) = h0 - tan(phi) x
    # with h0^2 / (2 tan phi) = N (same mass); every column within one cell
    nx, nz = 30, 24
    air = np.ones((nx, 1, nz), bool)
    air[0] = False
    _, _, st = _state(None, air, (nx, 1, nz), dps=((0, 0, 0),))
    before = _markers(st)
    spec = C.CaveSpec(repose_deg=deg)
    st2, moves, settled = _rill(st, spec)
    assert bool(settled) and int(moves) > 0
    np.testing.assert_array_equal(_markers(st2), before)
    H = _heights(st2)[:, 0]
    t = math.tan(math.radians(deg))
    h0 = math.sqrt(2 * nz * t)
    line = np.maximum(h0 - t * (np.arange(nx) + 0.5), 0.0)
    assert np.abs(H - line).max() <= 1.0, (H, line)


def _max_slope_excess(H, t, radius):
    nx, ny = H.shape
    worst = -np.inf
    for dx in range(-radius, radius + 1):
        for dy in range(-radius, radius + 1):
            L = math.hypot(dx, dy)
            if L == 0 or L > radius:
                continue
            a = H[max(0, dx) : nx + min(0, dx), max(0, dy) : ny + min(0, dy)]
            b = H[max(0, -dx) : nx + min(0, -dx), max(0, -dy) : ny + min(0, -dy)]
            worst = max(worst, float((a - b - t * L).max()))
    return worst


def test_pile_drawn_from_one_drawpoint_settles_to_the_repose_within_one_cell():
    # the draw from one drawpoint under a cave back digs a crater into the muck
    # pile about as steep as the void rule makes it (~35-40 degrees); for a
    # material of 20 degrees' repose rilling must flatten it until the surface is
    # nowhere steeper than the angle by a cell (over every baseline up to the
    # rule's radius); without rilling it is steeper (so the test can fail)
    nx, ny, nz = 11, 11, 14
    cave = np.zeros((nx, ny, nz), bool)
    cave[:, :, :12] = True
    bm = flow.BlockModel(
        np.zeros((nx, ny, nz), int), 2000.0, 0.3, cave=cave, cell_size=1.0
    )
    dps = flow.Drawpoints(["a"], [(5, 5, 0)])
    sched = np.full((2, 1), 40 * 2.0)
    deg = 20.0
    t = math.tan(math.radians(deg))
    key = jax.random.key(3)
    params = flow.FlowParams(8.0)
    on = C.simulate_cave(
        bm, dps, sched, params, C.CaveSpec(repose_deg=deg), key=key, progress=False
    )
    off = C.simulate_cave(bm, dps, sched, params, C.CaveSpec(), key=key, progress=False)
    H_on, H_off = _heights(on.state), _heights(off.state)
    assert _max_slope_excess(H_off, t, 4) >= 1.0  # the test can fail
    assert _max_slope_excess(H_on, t, 4) < 1.0
    assert int(np.asarray(on.cave_history.rilled).sum()) > 0
    assert bool(np.all(np.asarray(on.cave_history.rill_settled)))
    for run in (on, off):
        bal = C.parcel_balance(run.state, run.cave)
        assert bal["ok"] and bal["drawn"] == 80
    # the rilled parcels carry their markers: the grid holds exactly the undrawn
    log = np.asarray(on.state.log_marker)[: int(on.state.log_count)]
    np.testing.assert_array_equal(
        np.sort(np.concatenate([_markers(on.state), log])),
        np.flatnonzero(cave.reshape(-1)),
    )


# --- a growing cave over periods, both backends -------------------------------------


_RUNS = {}


def _growing(backend, key):
    k = (backend, int(jax.random.key_data(key)[-1]))
    if k not in _RUNS:
        _RUNS[k] = _growing_run(backend, key)
    return _RUNS[k]


def _growing_run(backend, key):
    nx, ny, nz = 7, 7, 14
    cave = np.zeros((nx, ny, nz), bool)
    cave[:, :, :5] = True
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), 2000.0, 0.3, cave=cave)
    dps = flow.Drawpoints(["a", "b"], [(2, 3, 0), (4, 3, 0)])
    shapes = np.zeros((3, nx, ny, nz), bool)
    for p, top in enumerate((5, 8, 11)):
        shapes[p, :, :, :top] = True
    t = 2000.0 * 8 / 1000
    spec = C.CaveSpec(swell=1.1, repose_deg=38.0)
    return C.simulate_cave(
        bm,
        dps,
        np.full((3, 2), 12 * t),
        flow.FlowParams(4.0),
        spec,
        key=key,
        shapes=shapes,
        backend=backend,
        progress=False,
    )


@pytest.mark.parametrize(
    "backend",
    [
        "jax",
        pytest.param(
            "native",
            marks=pytest.mark.skipif(
                not flow.native_available(), reason="no C compiler"
            ),
        ),
    ],
)
def test_three_surveyed_periods_grow_the_cave_and_conserve_every_parcel(backend):
    run = _growing(backend, jax.random.key(0))
    back = np.asarray(run.cave_history.cave_back_m)
    for p, top in enumerate((5, 8, 11)):
        np.testing.assert_array_equal(back[p], top * 2.0)
    np.testing.assert_array_equal(
        np.asarray(run.cave_history.caved_cells), [0, 3 * 49, 3 * 49]
    )
    gap = np.asarray(run.cave_history.air_gap_m)
    assert np.all(gap >= 0) and np.all(np.isfinite(gap))
    bal = C.parcel_balance(run.state, run.cave)
    assert bal["ok"], bal
    assert bal["parcels"] == 49 * 11 and bal["drawn"] == 72
    np.testing.assert_allclose(np.asarray(run.history.tonnes).sum(), 72 * 16.0)


def test_cave_steps_are_one_function_for_both_backends():
    # the between-period steps are backend independent by construction: applied to
    # the same state they give the same result whichever kernel drew the period
    pytest.importorskip("jaxcave.flow._native")
    if not flow.native_available():
        pytest.skip("no C compiler")
    run = _growing("native", jax.random.key(0))
    spec = C.CaveSpec(swell=1.1, repose_deg=38.0)
    a = jax.jit(C.settle)(run.state, spec)
    b = C.settle(run.state, spec)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_ensemble_replicate_equals_single_run():
    keys = jax.random.split(jax.random.key(5), 2)
    nx, ny, nz = 5, 5, 10
    cave = np.zeros((nx, ny, nz), bool)
    cave[:, :, :4] = True
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), 2000.0, 0.3, cave=cave)
    dps = flow.Drawpoints(["a"], [(2, 2, 0)])
    shapes = np.zeros((2, nx, ny, nz), bool)
    shapes[1, :, :, :7] = True
    spec = C.CaveSpec(swell=1.2, repose_deg=35.0)
    args = (bm, dps, np.full((2, 1), 80.0), flow.FlowParams(4.0), spec)
    ens = C.simulate_cave_ensemble(*args, keys=keys, shapes=shapes, progress=False)
    one = C.simulate_cave(*args, key=keys[1], shapes=shapes, progress=False)
    np.testing.assert_array_equal(
        np.asarray(ens.state.grid[1]), np.asarray(one.state.grid)
    )
    np.testing.assert_array_equal(
        np.asarray(ens.cave_history.air_gap_m[1]),
        np.asarray(one.cave_history.air_gap_m),
    )


def test_drawpoint_air_gap_mean_and_max_over_the_footprint():
    a = np.full((2, 4, 3), np.nan)
    a[:, 0, 0], a[:, 1, 0], a[:, 3, 2] = 1.0, 3.0, 5.0
    dps = flow.Drawpoints(
        ["x", "y", "z"], [[(0, 0, 0), (1, 0, 0)], (3, 2, 0), (2, 1, 0)]
    )
    mean, mx = C.drawpoint_air_gap(a, dps)
    np.testing.assert_array_equal(mean[0], [2.0, 5.0, np.nan])
    np.testing.assert_array_equal(mx[1], [3.0, 5.0, np.nan])


# --- malformed input ----------------------------------------------------------------


@pytest.mark.parametrize(
    "kw, msg",
    [
        (dict(swell=0.9), "CaveSpec.swell"),
        (dict(swell=float("nan")), "CaveSpec.swell"),
        (dict(repose_deg=90.0), "CaveSpec.repose_deg"),
        (dict(repose_deg=-1), "CaveSpec.repose_deg"),
        (dict(propagation_limit_m=-1.0, propagation_rate_m=1.0), "propagation_limit"),
        (dict(propagation_limit_m=1.0), "CaveSpec.propagation_rate_m"),
        (dict(rill_radius=0), "CaveSpec.rill_radius"),
        (dict(max_rill_rounds=0), "CaveSpec.max_rill_rounds"),
    ],
)
def test_bad_cave_spec_is_a_one_line_error(kw, msg):
    with pytest.raises(ValueError, match=msg) as e:
        C.CaveSpec(**kw)
    assert "\n" not in str(e.value)


def test_bad_shapes_and_cells_are_one_line_errors():
    nx, ny, nz = 3, 3, 6
    cave = np.zeros((nx, ny, nz), bool)
    cave[:, :, :2] = True
    dens = np.full((nx, ny, nz), 2000.0)
    dens[1, 1, 4] = np.nan
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), dens, 0.3, cave=cave)
    dps = flow.Drawpoints(["a"], [(1, 1, 0)])
    args = (bm, dps, np.ones((2, 1)), flow.FlowParams(4.0), C.CaveSpec())
    key = jax.random.key(0)
    with pytest.raises(ValueError, match=r"shapes: expected \(S, nx, ny, nz\)"):
        C.simulate_cave(*args, key=key, shapes=np.ones((2, 3, 3, 5), bool))
    with pytest.raises(ValueError, match="3 cave shapes for 2 periods"):
        C.simulate_cave(*args, key=key, shapes=np.ones((3, 3, 3, 6), bool))
    with pytest.raises(ValueError, match=r"cell \(1, 1, 4\) can cave but its density"):
        C.simulate_cave(*args, key=key, shapes=np.ones((1, 3, 3, 6), bool))
    spec = C.CaveSpec(swell=[1.1, 1.2])
    with pytest.raises(ValueError, match="2 values for 1 materials"):
        C.simulate_cave(*args[:4], spec, key=key)


@pytest.mark.slow
@pytest.mark.skipif(not flow.native_available(), reason="no C compiler")
def test_both_backends_agree_in_law_on_a_growing_cave():
    # the draws differ in their random streams, the cave steps are shared: the
    # mean air gap and the rilled parcels over 32 replicates agree within 4
    # standard errors of the difference (Welch), backend by backend
    nx, ny, nz = 6, 6, 10
    cave = np.zeros((nx, ny, nz), bool)
    cave[:, :, :5] = True
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), 2000.0, 0.3, cave=cave)
    dps = flow.Drawpoints(["a"], [(2, 3, 0)])
    shapes = np.zeros((2, nx, ny, nz), bool)
    shapes[1, :, :, :7] = True
    spec = C.CaveSpec(swell=1.1, repose_deg=20.0)
    keys = jax.random.split(jax.random.key(11), 32)
    stats = {}
    for backend in ("jax", "native"):
        run = C.simulate_cave_ensemble(
            bm, dps, np.full((3, 1), 10 * 16.0), flow.FlowParams(4.0), spec,
            keys=keys, shapes=shapes, backend=backend, progress=False,
        )  # fmt: skip
        gap = np.nansum(np.asarray(run.cave_history.air_gap_m), axis=(2, 3))  # (R, P)
        rilled = np.asarray(run.cave_history.rilled).sum(axis=1)
        stats[backend] = (gap[:, -1], rilled)
        for r in range(keys.shape[0]):
            one = jax.tree.map(lambda x, r=r: x[r], (run.state, run.cave))
            assert C.parcel_balance(*one)["ok"]
    for q in range(2):
        a, b = stats["jax"][q].astype(float), stats["native"][q].astype(float)
        se = np.sqrt(a.var(ddof=1) / a.size + b.var(ddof=1) / b.size)
        assert abs(a.mean() - b.mean()) < 4 * se + 1e-12, (q, a.mean(), b.mean(), se)
        assert a.std() > 0  # the statistic is random, so the comparison says something
