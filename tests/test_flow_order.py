"""The processing order of the voids (``FlowParams.order``), a model choice.

- ``order`` is validated, static, defaults to ``"sequential"`` (the calibrations'
  order; also in scenarios), and survives jit, vmap, ``tree_at`` and the places
  that rebuild parameters (gradients, fits, the scenario runner); the fits run the
  order they are given (their first step equals a direct ensemble in that order).
- The sweep order, in the pure-JAX kernel and in the native one, passes the exact
  tests that tests/test_flow_rule.py, tests/test_flow_simulate.py (JAX) and
  tests/test_flow_native.py (native) run on the default, sequential order (H-fold
  convolution of the 3x3 kernel, two-material Eq. 4, lateral variance, threshold,
  air gap, m = 0, exact conservation, determinism, checkpoint/resume, vmap = single
  runs): a fixture makes ``flow.FlowParams`` default to ``order="sweep"`` and the
  tests run unchanged. Their references are independent of the kernels.
- Where the rule leaves no choice (a two-column chimney and n = 60, so each move
  has one candidate or one of weight 1 - 1e-9), the JAX sequential kernel equals the
  native kernel move for move, waiting voids and threshold included, and the sweep
  order is seen to differ.
- Agreement in law, JAX vs native, per order, on interacting draws (adjacent
  drawpoints whose movement zones overlap, two materials): two-sample tests of the
  total moves, per-drawpoint tonnes of each material and the subsidence, over
  fixed-key ensembles; and the same statistics do separate laws that differ.
"""

import functools
import re

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_flow_rule as rule
import test_flow_simulate as sim
from scipy import stats

from jaxcave import flow, runner, scenarios as sc
from jaxcave.flow import _kernel, _marker_fit, _native, _sequential
from jaxcave.flow._model import FlowParams

# As in test_flow_rule: a correct rule fails a single test one time in 1000. The
# keys are fixed, so each test is deterministic; the level is the chance that a
# correct kernel would have given keys that fail.
P_REJECT = 1e-3


def _native_supports(order: str) -> bool:
    """Whether the native kernel runs ``order`` (an older kernel without
    ``native_supports`` runs only the sequential order)."""
    if not flow.native_available():
        return False
    f = getattr(_native, "native_supports", None)
    return order == "sequential" if f is None else bool(f(order))


needs_native = pytest.mark.skipif(
    not flow.native_available(), reason="the native flow kernel was not built"
)


# --- the option ---------------------------------------------------------------


def test_order_is_validated_with_field_value_and_expectation():
    # the one default of both backends: the order the calibrations were fitted in;
    # and no score unless a gradient is asked
    assert FlowParams(4.0).order == "sequential" and FlowParams(4.0).score is False
    assert FlowParams(4.0, 0.0, 2, order="sweep").order == "sweep"
    assert FlowParams(4.0, 0.0, 2, order="sequential").order == "sequential"
    for bad in ("random", "Sweep", 1, None):
        with pytest.raises(ValueError, match=r"FlowParams\.order=.*expected one of "
                           r"'sweep', 'sequential'"):  # fmt: skip
            FlowParams(4.0, order=bad)
    # static: not a leaf, part of the tree structure
    p = FlowParams(4.0, 0.5, order="sequential")
    assert len(jax.tree.leaves(p)) == 2
    assert jax.tree.structure(p) != jax.tree.structure(
        FlowParams(4.0, 0.5, order="sweep")
    )


def test_order_survives_transformations_and_rebuilds():
    p = FlowParams(3.0, 0.5, 2, order="sequential")
    assert eqx.filter_jit(lambda q: q)(p).order == "sequential"
    assert jax.jit(lambda q: q)(p).order == "sequential"
    out = jax.vmap(lambda n: eqx.tree_at(lambda q: q.n, p, n))(jnp.arange(3.0))
    assert out.order == "sequential" and out.n.shape == (3,)
    q = eqx.tree_at(lambda q: (q.n, q.m), p, (jnp.asarray(-1.0), jnp.asarray(2.0)))
    assert (q.order, q.threshold) == ("sequential", 2)
    arr, static = eqx.partition(p, eqx.is_array)  # the sharded ensemble's split
    assert eqx.combine(arr, static).order == "sequential"
    # the period's own rebuilds: input checks, the pathwise-gradient guard
    from jaxcave.flow._checks import check_period_inputs
    from jaxcave.flow._grad import _as_params
    from jaxcave.flow._kernel import _no_pathwise_gradient

    bm, dps, sched = sim._random_model(0)
    st = flow.init_state(bm, dps, log_capacity=64)
    assert check_period_inputs(st, jnp.asarray(sched[0]), p)[2].order == "sequential"
    assert _no_pathwise_gradient(p).order == "sequential"
    assert _as_params(p, jnp.asarray([-0.3, 0.1])).order == "sequential"

    # the calibrated flow was fitted with the sequential order and says so
    assert FlowParams(**sc.CALIBRATED_FLOW).order == "sequential"


@pytest.mark.slow  # 530 s on the 2-core machine at load ~25 (8 helpers at once)
def test_fits_run_the_order_they_are_given():
    """The fits build FlowParams from scalars and an ``order``: the first step of
    each (its ensemble mean at n0) equals a direct ensemble run in that order with
    the same keys, and differs from the other order's (threshold 2: voids wait,
    and the two orders' trajectories part). The marker fit's mean is the lateral
    reach of ``lateral_reach``; the flow calibration's the mean early residuals."""
    backend = "native" if flow.native_available() else "jax"
    keys = jax.random.split(jax.random.key(0), 4)
    bm, dps, sched = sim._random_model(5)
    st = flow.init_state(bm, dps, log_capacity=64)
    cid = np.flatnonzero(np.asarray(bm.granular).reshape(-1))
    obs = flow.synthetic_recoveries(st, cid)
    stat = _marker_fit.lateral_reach(cid, dps, bm.shape)
    direct = {}
    for order in flow._model.ORDERS:
        sts, h = flow.simulate_ensemble(
            bm, dps, sched, FlowParams(4.0, 0.0, 2, order=order), keys=keys,
            progress=False, backend=backend,
        )  # fmt: skip
        direct[order] = float(jnp.mean(jax.vmap(stat, in_axes=(
            flow.replicate_axes(sts), 0))(sts, h)))  # fmt: skip
    assert direct["sweep"] != direct["sequential"]
    for order in flow._model.ORDERS:
        fit = _marker_fit.fit_recoveries(
            bm, dps, sched, cid, obs, keys=keys, thresholds=(2,), steps=0,
            backend=backend, order=order,
        )  # fmt: skip
        assert fit.history[0][1] == 4.0 and fit.history[0][2] == direct[order]
    # the flow calibration: residual means of its first step against the readings
    from jaxcave.scenarios._flow_calibration import FIT_KG, residuals

    k2 = keys[:2]
    means = {}
    for order in flow._model.ORDERS:
        rd = sc.isolated_draw_readings(
            FlowParams(4.0, 0.0, 2, order=order), k2, FIT_KG, backend=backend
        )
        means[order] = residuals(rd)[0].mean(0)
        out = sc.fit_isolated_draw(
            2, k2, steps=0, backend=backend, order=order, log=lambda *a: None
        )
        np.testing.assert_array_equal(out["history"][0][2], means[order])
    assert not np.array_equal(means["sweep"], means["sequential"])


def test_scenario_key_flow_order(tmp_path):
    import shutil

    from test_runner_scenario import BUNDLED, _minimal, _write

    from jaxcave.runner import _scenario

    assert _scenario._ORDERS == flow._model.ORDERS
    data = tmp_path / "data"
    shutil.copytree(BUNDLED, data)
    # no [flow] order: the default law, FlowParams' own (the calibrations' order)
    s = runner.load_scenario(_write(tmp_path, _minimal().format(d="data")))
    assert "order" not in _minimal() and s.order == "sequential"
    assert runner.build_inputs(s).params.order == FlowParams(4.0).order
    text = _minimal(flow='n = 3.0\norder = "sweep"').format(d="data")
    s = runner.load_scenario(_write(tmp_path, text))
    assert s.order == "sweep"
    assert runner.build_inputs(s).params.order == "sweep"
    bad = _minimal(flow='n = 3.0\norder = "parallel"').format(d="data")
    with pytest.raises(runner.ScenarioError, match=r"flow\.order.*parallel"):
        runner.load_scenario(_write(tmp_path, bad))


# --- the sweep order passes the exact tests unchanged, on both kernels -------


def _patch(monkeypatch, backend, order):
    """``flow.FlowParams`` defaults to ``order`` (the tests of test_flow_rule /
    test_flow_simulate build their parameters through it) and the drivers run
    ``backend``."""
    monkeypatch.setattr(flow, "FlowParams", functools.partial(FlowParams, order=order))
    assert flow.FlowParams(4.0).order == order
    if backend == "native":
        if not flow.native_available():
            pytest.skip("the native flow kernel was not built")
        for name in ("run_period", "simulate", "simulate_ensemble", "simulate_scan"):
            f = getattr(flow, name)
            monkeypatch.setattr(flow, name, functools.partial(f, backend="native"))
    return backend


@pytest.fixture(params=["jax", "native"])
def sweep(request, monkeypatch):
    """The sweep order on each backend (test_flow_rule / test_flow_simulate run the
    exact tests on the JAX kernel's default, sequential order, test_flow_native on
    the native kernel's)."""
    return _patch(monkeypatch, request.param, "sweep")


@pytest.fixture(params=["jax", "native"])
def sequential(request, monkeypatch):
    """The sequential order on each backend, for the tests of that order's own
    machinery (it is the default: this only names it)."""
    return _patch(monkeypatch, request.param, "sequential")


@pytest.fixture(
    params=[(b, o) for b in ("jax", "native") for o in ("sequential", "sweep")],
    ids=lambda bo: "-".join(bo),
)
def pair(request, monkeypatch):
    """Every backend x order pair."""
    return _patch(monkeypatch, *request.param)


@pytest.mark.parametrize("n", [0.0, 2.0, 4.0])
def test_sweep_top_offset_is_h_fold_convolution(sweep, n):
    rule.test_top_offset_is_h_fold_convolution(n)


def test_sweep_two_material_one_step_probabilities(sweep):
    rule.test_two_material_one_step_probabilities()


@pytest.mark.slow  # ~10 s; the H-fold convolution above checks the same law
def test_sweep_lateral_variance_and_sqrt_height(sweep):
    rule.test_lateral_variance_and_sqrt_height_scaling()


def test_sweep_threshold_blocks_and_releases(sweep):
    rule.test_threshold_blocks_and_releases()


def test_sweep_air_gap_and_subsidence(sweep):
    rule.test_air_gap_under_solid_rock_and_subsidence_under_air()


def test_sweep_no_preferential_flow_when_m_is_zero(sweep):
    rule.test_no_preferential_flow_when_m_is_zero()


@pytest.mark.parametrize("seed", [0, 1])
def test_sweep_exact_conservation(sweep, seed):
    sim.test_exact_conservation_random_models_and_schedules(seed)


def test_sweep_determinism_and_key_dependence(sweep):
    sim.test_determinism_and_key_dependence()


def test_sweep_checkpoint_resume_is_identical(sweep, tmp_path):
    sim.test_checkpoint_resume_is_identical(tmp_path)


def test_sweep_vmap_matches_single_runs_and_scan(sweep):
    sim.test_vmap_replicates_match_single_runs_and_scan()


@pytest.mark.slow  # bookkeeping shared with the sweep kernel (_finish, outputs)
def test_sweep_exhausted_and_derived_outputs(sweep):
    sim.test_exhausted_drawpoint_is_reported()
    sim.test_derived_outputs()


@pytest.mark.parametrize(("m", "one_d50"), [(0.0, False), (0.7, False), (0.7, True)])
def test_score_matches_the_chosen_path(pair, monkeypatch, m, one_d50):
    """The score sum of d/dn, d/dm log p(chosen) over a lone void's path, recomputed
    in numpy from the grids (the native kernel's test, run on each backend and
    order)."""
    import test_flow_native as nat

    run = flow.run_period

    def run_on(*a, backend=None, **k):
        return run(*a, backend=pair, **k)

    monkeypatch.setattr(flow, "run_period", run_on)
    nat.test_score_matches_the_chosen_path(m, one_d50)


@pytest.mark.parametrize("m", [0.0, 1.0])
def test_sequential_climb_between_walls_is_the_exact_markov_chain(sequential, m):
    """A void climbing a column 3 x 2 cells wide: every step has candidates in the
    wall, and with m > 0 each cell has its own d50, so the JAX kernel's whole-carry
    speculation rejects and redraws many proposals per carry (the walls, and the
    acceptance test of d50^-m). The column above the void is untouched by its own
    climb, so its lateral position is a Markov chain over the 6 columns whose step
    from level z weighs the in-column cells at z + 1 by d^-n d50^-m: the law of
    the top cell it vacates is that chain's, computed in numpy. Chi-square as in
    test_flow_rule; a kernel that clamps at the walls instead is rejected."""
    nx, ny, H = 3, 2, 9
    rng = np.random.default_rng(7)
    d50 = rng.uniform(0.2, 1.0, (nx, ny, H + 1))
    air = np.zeros((nx, ny, H + 1), bool)
    air[:, :, H] = True
    bm = flow.BlockModel(
        np.zeros((nx, ny, H + 1), np.int32), 2700.0, d50, air=air, cell_size=2.0
    )
    n = 2.0
    states = rule._one_void(
        bm,
        flow.Drawpoints(["dp"], [(0, 0, 0)]),
        flow.FlowParams(n, m),
        jax.random.split(jax.random.key(5), 3000),
    )
    cm = np.asarray(jax.vmap(flow.cell_markers)(states))
    top = cm[:, :, :, H - 1] == flow.AIR
    assert np.all(top.sum(axis=(1, 2)) == 1)

    def law(clamp):
        # clamp: the wrong kernel that moves a wall candidate's weight to the
        # cell straight above instead of renormalising over the column's cells
        p = np.zeros((nx, ny))
        p[0, 0] = 1.0
        for z in range(H - 1):
            nxt = np.zeros((nx, ny))
            for x in range(nx):
                for y in range(ny):
                    w = np.zeros((nx, ny))
                    for dx in (-1, 0, 1):
                        for dy in (-1, 0, 1):
                            wd = np.sqrt(1.0 + dx * dx + dy * dy) ** -n
                            if 0 <= x + dx < nx and 0 <= y + dy < ny:
                                w[x + dx, y + dy] += (
                                    wd * d50[x + dx, y + dy, z + 1] ** -m
                                )
                            elif clamp:
                                w[x, y] += wd * d50[x, y, z + 1] ** -m
                    nxt += p[x, y] * w / w.sum()
            p = nxt
        return p

    assert rule._chi2(top.sum(axis=0), law(clamp=False)) > P_REJECT
    # and the test can fail: the clamped law is rejected for these counts
    assert rule._chi2(top.sum(axis=0), law(clamp=True)) < P_REJECT


def test_sequential_conserves_with_waiting_voids_across_periods():
    """Threshold 2 leaves voids waiting at the end of periods; they are carried
    over and retried. Every parcel is conserved, the grid's voids are the active
    slots, and tonnes drawn + owed = scheduled."""
    bm, dps, sched = sim._random_model(5)
    p = FlowParams(3.0, 0.5, threshold=2, order="sequential")
    st, h = flow.simulate(bm, dps, sched, p, key=jax.random.key(3), progress=False)
    cm = np.asarray(flow.cell_markers(st))
    now = np.concatenate([cm[cm >= 0], flow.extraction_log(st)["marker"]])
    np.testing.assert_array_equal(
        np.sort(now), np.flatnonzero(np.asarray(bm.granular).reshape(-1))
    )
    assert (cm == flow.VOID).sum() == int(np.asarray(st.slot_active).sum()) > 0
    np.testing.assert_allclose(
        np.asarray(h.tonnes).sum(0) + np.asarray(st.owed), sched.sum(0), rtol=1e-12
    )
    # last moved / distance: a parcel moved in a period iff it is not where the
    # period found it; distances are sums of steps of 1, sqrt 2, sqrt 3 cells
    lm = np.asarray(st.parcel_last_moved)
    moved = lm >= 0
    assert moved.sum() > 0
    assert np.all((np.asarray(st.parcel_distance) > 0) == moved)


def test_sequential_float32_mode():
    with jax.enable_x64(False):
        bm, dps, sched = sim._random_model(7)
        assert bm.density.dtype == jnp.float32
        p = FlowParams(4.0, 1.0, 2, order="sequential")
        st, h = flow.simulate(bm, dps, sched, p, key=jax.random.key(0), progress=False)
        assert h.tonnes.dtype == jnp.float32 and st.score.dtype == jnp.float32
        assert int(h.moves.sum()) > 0
        cm = np.asarray(flow.cell_markers(st))
        now = np.concatenate([cm[cm >= 0], flow.extraction_log(st)["marker"]])
        initial = np.flatnonzero(np.asarray(bm.granular).reshape(-1))
        np.testing.assert_array_equal(np.sort(now), initial)


def test_sequential_period_split_is_the_same_law():
    """Drawing a period's tonnes in two periods (half each) is the same law as one
    period (the sequential order ends a period only when nothing can change, and
    the next one starts with a round of draws, as the next round would). Compared
    on the same statistics as the backends below, fixed keys."""
    bm, dps, _, _ = _interacting(threshold=2)
    t = float(bm.cell_tonnes[0, 0, 0])
    # The same tonnes for every drawpoint in each half, so the rounds of draws
    # interleave the drawpoints the same way. Unequal halves are another
    # schedule: the drawpoints paid off in the first period stop drawing while
    # the others go on, where one period would have drawn all of them in turn.
    # Threshold 2: voids wait, also across the end of the first period.
    sched = np.full((2, 3), 12 * t)
    p = FlowParams(4.0, 0.0, 2, order="sequential")
    R = 150
    one = _stats(bm, dps, sched.sum(0, keepdims=True), p, "jax", 10, R)
    two = _stats(bm, dps, sched, p, "jax", 11, R)
    pv = _pvalues(one, two)
    assert min(pv.values()) > P_REJECT, pv


def test_sequential_granular_bitmap_packs_sets_and_reads_like_numpy():
    rng = np.random.default_rng(0)
    for n in (64, 77, 1001):  # whole words, and a partial last word
        grid = rng.integers(-3, 50, n).astype(np.int32)
        bits = jax.jit(_sequential._granular_bits)(jnp.asarray(grid))
        ref = np.packbits(grid >= 0, bitorder="little")
        ref = np.concatenate([ref, np.zeros(-len(ref) % 4, np.uint8)]).view("<u4")
        np.testing.assert_array_equal(np.asarray(bits), ref)
        p = jnp.arange(n, dtype=jnp.int32)
        np.testing.assert_array_equal(_sequential._granular(bits, p), grid >= 0)
        for cell, value, on in [
            (n - 1, False, True),
            (5, True, True),
            (6, True, False),
        ]:
            bits = _sequential._set_granular(bits, jnp.int32(cell), value, on)
            if on:
                grid[cell] = 0 if value else -1
        np.testing.assert_array_equal(_sequential._granular(bits, p), grid >= 0)


# the default run keeps m = 1 (the d50 weights on); m = 0 at both thresholds is in
# the slow set (about 60-90 s each in the 2-worker suite, mostly compilation)
@pytest.mark.parametrize(
    "threshold, m",
    [
        pytest.param(1, 0.0, marks=pytest.mark.slow),
        (1, 1.0),
        pytest.param(2, 0.0, marks=pytest.mark.slow),
    ],
)
def test_sequential_granular_bitmap_tracks_the_grid(threshold, m):
    """The sequential kernel reads granularity from a bitmap that each carry
    updates in two bits. After periods with walls, surface air, gaps and waiting
    voids, the bitmap it carried is the bitmap of the grid it made, bit for bit."""
    bm, dps, sched = sim._random_model(5)
    # with the score: the bitmap is made for every threshold (see the end)
    p = FlowParams(3.0, m, threshold=threshold, order="sequential", score=True)
    st = flow.init_state(bm, dps, log_capacity=4000)
    key = jax.random.key(1)

    @jax.jit
    def period(st, tonnes):
        acc0 = _kernel._start_accumulators(st, tonnes)
        kp = jax.random.fold_in(key, st.period)
        return _sequential._rounds(st.geometry, p, st, acc0, kp)

    total = 0
    for t in 3 * sched:
        new, acc, _, moves = period(st, jnp.asarray(t))
        total += int(moves)
        np.testing.assert_array_equal(
            np.asarray(acc["granular"]),
            np.asarray(_sequential._granular_bits(new.grid)),
        )
        # the same period as the public kernel runs it
        st, _ = flow.run_period(st, t, p, key=key, backend="jax")
        np.testing.assert_array_equal(np.asarray(st.grid), np.asarray(new.grid))
    assert total > 50  # 64 moves with threshold 2 (voids wait), ~1000 with 1
    if threshold > 1:
        # nothing reads the bitmap with threshold > 1 and no score: none is made
        # (the trajectory is the same: test_flow_score_option)
        off = FlowParams(3.0, m, threshold=threshold, order="sequential", score=False)
        acc0 = _kernel._start_accumulators(st, jnp.asarray(sched[0]))
        _, acc, _, _ = _sequential._rounds(st.geometry, off, st, acc0, key)
        assert "granular" not in acc


def test_sequential_no_grid_sized_copies_in_the_loop():
    nx, ny, nz = 13, 11, 17  # sizes chosen so the padded grid size is unique
    bm = flow.BlockModel(np.zeros((nx, ny, nz), np.int32), 2700.0, 1.0)
    dps = flow.Drawpoints(["a", "b"], [(3, 5, 0), [(8, 5, 0), (9, 5, 0)]])
    st = flow.init_state(bm, dps, log_capacity=100)
    size = st.geometry.size
    for thr in (1, 2):
        p = FlowParams(4.0, 1.0, thr, order="sequential", score=True)
        txt = (
            jax.jit(lambda s, t, k, p=p: flow.run_period(s, t, p, key=k))
            .lower(st, jnp.ones(2, st.parcel_density.dtype), jax.random.key(0))
            .compile()
            .as_text()
        )
        copies = [
            ln for ln in txt.splitlines() if re.search(rf"\[{size}\]\S* copy\(", ln)
        ]
        # at most one copy at the entry of the period (the non-donated input)
        assert len(copies) <= 1, copies
        # and none of the granular bitmap, which is made inside the period
        words = -(-size // 32)
        assert not re.search(rf"u32\[{words}\]\S* copy\(", txt)


# --- move for move where the rule leaves no choice ----------------------------


def _chimney(nz=8):
    # two caved columns side by side under air; n = 60 makes the centre above
    # weigh 1 - 1e-9 when it is granular, else the side column is the only one
    nx, ny = 4, 3
    mat = np.zeros((nx, ny, nz), np.int32)
    mat[:, :, nz // 2 :] = 1
    cave = np.zeros(mat.shape, bool)
    cave[1:3, 1, :] = True
    air = np.zeros(mat.shape, bool)
    air[:, :, nz - 1] = cave[:, :, nz - 1]
    bm = flow.BlockModel(mat, 2700.0, 1.0, cave=cave, air=air)
    return bm, flow.Drawpoints(["a", "b"], [(1, 1, 0), (2, 1, 0)])


@needs_native
@pytest.mark.parametrize("threshold", [1, 2, 3])
def test_sequential_jax_equals_native_move_for_move(threshold):
    bm, dps = _chimney()
    t = float(bm.cell_tonnes[1, 1, 0])
    sched = np.array([[3 * t, 2 * t], [t, 3 * t], [0.0, 2 * t], [2 * t, 0.0]])
    p = FlowParams(60.0, 0.0, threshold, order="sequential")
    out = {}
    for backend in ("jax", "native"):
        out[backend] = flow.simulate(
            bm, dps, sched, p, key=jax.random.key(0), backend=backend, progress=False
        )
    (a, ha), (b, hb) = out["jax"], out["native"]
    fields = ("grid", "slot_pos", "slot_active", "slot_birth", "log_marker",
              "log_drawpoint", "log_period", "emit_count",
              "parcel_last_moved")  # fmt: skip
    for f in fields:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f), err_msg=f)
    np.testing.assert_allclose(a.parcel_distance, b.parcel_distance, rtol=1e-6)
    for f in ("moves", "sweeps", "cells", "tonnes_by_material", "owed", "exhausted"):
        np.testing.assert_array_equal(getattr(ha, f), getattr(hb, f), err_msg=f)
    assert int(ha.moves.sum()) > 0 or threshold == 3
    if threshold == 2:
        # the voids wait for each other here, and the sweep order differs
        sw, hs = flow.simulate(
            bm, dps, sched, FlowParams(60.0, 0.0, 2, order="sweep"),
            key=jax.random.key(0), progress=False,
        )  # fmt: skip
        assert not np.array_equal(np.asarray(hs.moves), np.asarray(ha.moves))


# --- agreement in law on interacting draws ------------------------------------


def _interacting(threshold=1, m_fines=1.0):
    """Three drawpoints 2 cells apart (movement zones overlap), ore under a fine
    diluent, air above: the voids of different drawpoints meet on their way up."""
    nx, ny, nz = 9, 7, 10
    mat = np.zeros((nx, ny, nz), np.int32)
    mat[:, :, 5:] = 1
    d50 = np.where(mat == 1, 0.2, 1.0)
    air = np.zeros(mat.shape, bool)
    air[:, :, nz - 1] = True
    bm = flow.BlockModel(mat, 2700.0, d50, air=air, cell_size=2.0)
    if threshold == 1:
        cells = [(2, 3, 0), (4, 3, 0), (6, 3, 0)]
    else:  # footprints of two cells, so that threshold 2 lets voids climb
        cells = [[(2, 3, 0), (2, 4, 0)], [(4, 3, 0), (4, 4, 0)],
                 [(6, 3, 0), (6, 4, 0)]]  # fmt: skip
    dps = flow.Drawpoints(["a", "b", "c"], cells)
    t = float(bm.cell_tonnes[0, 0, 0])
    sched = np.array([[14 * t, 10 * t, 14 * t], [10 * t, 14 * t, 10 * t]])
    return bm, dps, sched, nz


def _stats(bm, dps, sched, p, backend, seed, R):
    """Per replicate: total moves, tonnes per drawpoint and material, and the
    subsidence (air cells per plan column: its spread and its maximum)."""
    keys = jax.random.split(jax.random.key(seed), R)
    st, h = flow.simulate_ensemble(
        bm, dps, sched, p, keys=keys, progress=False, backend=backend
    )
    g = st.geometry
    grid = np.asarray(st.grid).reshape(R, g.sz, g.sy, g.sx)[:, : g.nz, 1:-1, 1:-1]
    depth = (grid == flow.AIR).sum(axis=1).reshape(R, -1)  # (R, plan columns)
    out = {"moves": np.asarray(h.moves).sum(1)}
    # rounded to a gram: the same cells summed in another order (over periods,
    # or in another kernel) differ in the last bits, which KS would count as
    # different values
    bym = np.round(np.asarray(h.tonnes_by_material).sum(1), 6)  # (R, D, M)
    for d in range(bym.shape[1]):
        for m in range(bym.shape[2]):
            out[f"tonnes dp{d} mat{m}"] = bym[:, d, m]
    out["subsidence spread"] = depth.std(axis=1)
    out["subsidence max"] = depth.max(axis=1)
    return out


def _pvalues(a, b):
    """Two-sample KS p-value per statistic (None where both are one constant)."""
    pv = {}
    for k in a:
        if np.ptp(np.concatenate([a[k], b[k]])) == 0:
            continue
        pv[k] = stats.ks_2samp(a[k], b[k]).pvalue
    return pv


_CASES = {
    "n4 m0 t1": dict(p=(4.0, 0.0, 1), threshold=1),
    "n4 m1 t1": dict(p=(4.0, 1.0, 1), threshold=1),
    "n4 m0 t2": dict(p=(4.0, 0.0, 2), threshold=2),
}
_ORDERS = [
    "sequential",
    pytest.param(
        "sweep",
        marks=pytest.mark.skipif(
            not _native_supports("sweep"),
            reason="the native kernel does not run the sweep order yet "
            "(flow._native.native_supports('sweep') is absent or False)",
        ),
    ),
]


@needs_native
@pytest.mark.parametrize("case", list(_CASES))
@pytest.mark.parametrize("order", _ORDERS)
def test_backends_agree_in_law_on_interacting_draws(order, case):
    """Fixed keys, R = 200 replicates per backend. A statistic that the two
    backends' laws share passes a KS test at p > 1e-3 with probability 0.999; with
    ~9 statistics per case the chance that a correct pair of kernels fails a case
    is below 1 % (Bonferroni), and the keys are fixed, so it either always passes
    or always fails. KS on integer-valued statistics is conservative (it rejects
    less often than its level), which errs towards passing; the power check below
    shows the statistics do reject laws that really differ."""
    c = _CASES[case]
    bm, dps, sched, _ = _interacting(threshold=c["threshold"])
    p = FlowParams(*c["p"], order=order)
    R = 200
    a = _stats(bm, dps, sched, p, "jax", 0, R)
    b = _stats(bm, dps, sched, p, "native", 1, R)
    assert not np.array_equal(a["moves"], b["moves"])  # independent streams
    pv = _pvalues(a, b)
    assert len(pv) >= 8
    bad = {k: v for k, v in pv.items() if v <= P_REJECT}
    assert not bad, (order, case, bad)


@needs_native
def test_agreement_statistics_have_power():
    """The same statistics, same R, tell apart laws that differ: n = 4 vs n = 2
    (native vs JAX, sequential order; measured min p: moves 3e-11, tonnes 1e-18,
    subsidence spread 3e-11) and, at threshold 2, the sweep order vs the
    sequential order (both on the JAX kernels; the sweep order makes about twice
    the moves there, p ~ 1e-119). At threshold 1 the two orders were not told
    apart on this problem with R = 200 (min p 0.09 at m = 0, 0.02 at m = 1)."""
    bm, dps, sched, _ = _interacting(threshold=1)
    R = 200
    a = _stats(bm, dps, sched, FlowParams(4.0, 0.0, 1, "sequential"), "jax", 0, R)
    b = _stats(bm, dps, sched, FlowParams(2.0, 0.0, 1, "sequential"), "native", 1, R)
    pv = _pvalues(a, b)
    # each kind of statistic rejects on its own
    for kind in ("moves", "tonnes", "subsidence"):
        assert min(v for k, v in pv.items() if k.startswith(kind)) < P_REJECT, pv
    bm, dps, sched, _ = _interacting(threshold=2)
    a = _stats(bm, dps, sched, FlowParams(4.0, 0.0, 2, "sequential"), "jax", 0, R)
    b = _stats(bm, dps, sched, FlowParams(4.0, 0.0, 2, "sweep"), "jax", 1, R)
    pv = _pvalues(a, b)
    assert min(pv.values()) < P_REJECT, pv
