"""The native CPU backend of the flow automaton passes the JAX path's exact tests.

The exact statistical tests of tests/test_flow_rule.py (H-fold convolution of the
3x3 kernel for several n, two-material Eq. 4 one-step probabilities, lateral
variance and sqrt(h) scaling, threshold, air gap, m = 0) and the conservation,
determinism, checkpoint/resume and bookkeeping tests of tests/test_flow_simulate.py
are run *unchanged* with the native kernel: a fixture swaps ``flow.run_period``,
``flow.simulate``, ``flow.simulate_ensemble`` and ``flow.simulate_scan`` for their
``backend="native"`` versions. They run the default order, sequential;
tests/test_flow_order.py runs them in the sweep order on both kernels. Their
references are independent of both kernels (numpy convolutions, Eq. 4 by hand,
counting). Added here: agreement in distribution between the backends (two-sample
tests), mixing backends mid-run, float32, and the failure modes (no compiler, bad
backend name).

Skipped, not failed, where the prebuilt module is missing (a build without a C++
compiler).
"""

import functools
import warnings

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_flow_rule as rule
import test_flow_simulate as sim
from scipy import stats

import jaxcave
from jaxcave import flow
from jaxcave.flow import _native
from jaxcave.flow._simulate import _run_period_vmap, _vmapped
from jaxcave.flow._state import batch_states

pytestmark = pytest.mark.skipif(
    not flow.native_available(), reason="the native flow kernel was not built"
)

P_REJECT = 1e-3  # as in test_flow_rule: a correct rule fails one test in 1000


@pytest.fixture
def native(monkeypatch):
    for name in ("run_period", "simulate", "simulate_ensemble", "simulate_scan"):
        f = getattr(flow, name)
        monkeypatch.setattr(flow, name, functools.partial(f, backend="native"))


# --- the JAX path's exact tests, on the native kernel -------------------------


@pytest.mark.parametrize("n", [0.0, 2.0, 4.0])
def test_top_offset_is_h_fold_convolution(native, n):
    rule.test_top_offset_is_h_fold_convolution(n)


def test_two_material_one_step_probabilities(native):
    rule.test_two_material_one_step_probabilities()


def test_lateral_variance_and_sqrt_height_scaling(native):
    rule.test_lateral_variance_and_sqrt_height_scaling()


def test_threshold_blocks_and_releases(native):
    rule.test_threshold_blocks_and_releases()


def test_air_gap_under_solid_rock_and_subsidence_under_air(native):
    rule.test_air_gap_under_solid_rock_and_subsidence_under_air()


def test_no_preferential_flow_when_m_is_zero(native):
    rule.test_no_preferential_flow_when_m_is_zero()


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exact_conservation_random_models_and_schedules(native, seed):
    sim.test_exact_conservation_random_models_and_schedules(seed)


def test_determinism_and_key_dependence(native):
    sim.test_determinism_and_key_dependence()


def test_checkpoint_resume_is_identical(native, tmp_path):
    sim.test_checkpoint_resume_is_identical(tmp_path)


def test_vmap_replicates_match_single_runs_and_scan(native):
    sim.test_vmap_replicates_match_single_runs_and_scan()


def test_exhausted_drawpoint_is_reported(native):
    sim.test_exhausted_drawpoint_is_reported()


def test_derived_outputs(native):
    sim.test_derived_outputs()


# --- native-specific --------------------------------------------------------


def _layered():
    # coarse ore under fine diluent; drawpoints far enough apart that their
    # movement zones never meet, so both processing orders follow the same law
    mat = np.zeros((15, 9, 12), np.int32)
    mat[:, :, 6:] = 1
    d50 = np.where(mat == 1, 0.2, 1.0)
    bm = flow.BlockModel(mat, 2700.0, d50, cell_size=2.0)
    dps = flow.Drawpoints(["a", "b"], [(3, 4, 0), [(10, 4, 0), (11, 4, 0)]])
    t = float(bm.cell_tonnes[0, 0, 0])
    return bm, dps, np.full((2, 2), 25 * t)


def test_backends_agree_in_distribution():
    """Diluent tonnes per drawpoint over replicates: the two backends must not be
    told apart by a two-sample Kolmogorov-Smirnov test (p > 1e-3), and the test
    can fail (m = 0 vs m = 1 is rejected)."""
    bm, dps, sched = _layered()
    p = flow.FlowParams(4.0, 1.0)
    R = 300
    out = {}
    for backend, seed in (("jax", 0), ("native", 1)):
        keys = jax.random.split(jax.random.key(seed), R)
        _, h = flow.simulate_ensemble(
            bm, dps, sched, p, keys=keys, progress=False, backend=backend
        )
        out[backend] = np.asarray(h.tonnes_by_material)[..., 1].sum(axis=1)  # (R, D)
    assert not np.array_equal(out["jax"], out["native"])
    for d in range(2):
        pv = stats.ks_2samp(out["jax"][:, d], out["native"][:, d]).pvalue
        assert pv > P_REJECT, (d, pv)
    _, h0 = flow.simulate_ensemble(
        bm,
        dps,
        sched,
        flow.FlowParams(4.0, 0.0),
        keys=jax.random.split(jax.random.key(2), R),
        progress=False,
        backend="native",
    )
    m0 = np.asarray(h0.tonnes_by_material)[..., 1].sum(axis=1)
    assert stats.ks_2samp(m0[:, 0], out["native"][:, 0]).pvalue < P_REJECT


def test_native_continues_a_jax_state_exactly_conserving():
    """The state is shared: voids left in flight by the JAX kernel (threshold 2) are
    taken over by the native kernel; every parcel is conserved."""
    bm, dps, sched = sim._random_model(5)
    p = flow.FlowParams(3.0, 0.5, threshold=2)
    key = jax.random.key(3)
    st = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    st, h1 = flow.simulate(bm, dps, sched[:2], p, key=key, state=st, backend="jax")
    st, h2 = flow.simulate(bm, dps, sched[2:], p, key=key, state=st, backend="native")
    cm = np.asarray(flow.cell_markers(st))
    log = flow.extraction_log(st)
    initial = np.flatnonzero(np.asarray(bm.granular).reshape(-1))
    now = np.concatenate([cm[cm >= 0], log["marker"]])
    np.testing.assert_array_equal(np.sort(now), initial)
    # voids in the grid are exactly the active slots
    assert (cm == flow.VOID).sum() == int(np.asarray(st.slot_active).sum())
    drawn = np.asarray(h1.tonnes).sum(0) + np.asarray(h2.tonnes).sum(0)
    np.testing.assert_allclose(drawn + np.asarray(st.owed), sched.sum(0), rtol=1e-12)


def test_float32_mode():
    with jax.enable_x64(False):
        bm, dps, sched = sim._random_model(7)
        assert bm.density.dtype == jnp.float32
        st, h = flow.simulate(
            bm,
            dps,
            sched,
            flow.FlowParams(4.0, 1.0),
            key=jax.random.key(0),
            backend="native",
        )
        assert h.tonnes.dtype == jnp.float32 and st.parcel_distance.dtype == jnp.float32
        cm = np.asarray(flow.cell_markers(st))
        now = np.concatenate([cm[cm >= 0], flow.extraction_log(st)["marker"]])
        initial = np.flatnonzero(np.asarray(bm.granular).reshape(-1))
        np.testing.assert_array_equal(np.sort(now), initial)


def test_backend_errors_and_fallback(monkeypatch, tmp_path):
    """A bad name is an error; a missing prebuilt module warns once and runs the
    JAX kernel (nothing is compiled); a module in a directory others can write is
    refused."""
    bm, dps, sched = sim._random_model(0)
    p = flow.FlowParams(4.0, 0.0)
    with pytest.raises(ValueError, match="backend='cuda'"):
        flow.simulate(bm, dps, sched, p, key=jax.random.key(0), backend="cuda")
    monkeypatch.setattr(_native, "_MODULE", "jaxcave.flow._no_such_module")
    monkeypatch.setattr(_native, "_warned", False)
    _native._module.cache_clear()
    try:
        assert not flow.native_available()
        with pytest.warns(RuntimeWarning, match="running the JAX kernel instead"):
            a, _ = flow.simulate(
                bm, dps, sched, p, key=jax.random.key(0), backend="native"
            )
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # once only
            flow.simulate(bm, dps, sched, p, key=jax.random.key(0), backend="auto")
        b, _ = flow.simulate(bm, dps, sched, p, key=jax.random.key(0), backend="jax")
        np.testing.assert_array_equal(np.asarray(a.grid), np.asarray(b.grid))
    finally:
        monkeypatch.undo()
        _native._module.cache_clear()
    assert flow.native_available()
    lib = tmp_path / "lib.so"
    lib.write_bytes(b"")
    lib.chmod(0o666)
    with pytest.raises(flow.NativeBackendError, match="writable by others"):
        _native._check_not_writable_by_others(str(lib))
    lib.chmod(0o600)
    tmp_path.chmod(0o777)
    with pytest.raises(flow.NativeBackendError, match="writable by others"):
        _native._check_not_writable_by_others(str(lib))
    tmp_path.chmod(0o700)
    _native._check_not_writable_by_others(str(lib))


def test_no_callback_and_in_place_under_jit_scan_vmap():
    """The kernel is one XLA custom call (no host callback), also under vmap and
    scan; under vmap the shared parcel tables enter once (no replicate axis)."""
    bm, dps, sched = sim._random_model(1)
    st = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    p = flow.FlowParams(4.0, 1.0)
    t = jnp.asarray(sched[0])
    # the input checks (equinox.error_if) raise through a callback that runs only
    # on an error; with them switched off the period is the custom call alone
    # (the switch applies to functions traced from then on: clear the trace caches
    # on the way in and out, so no other test reuses the unchecked trace)
    jax.clear_caches()
    with jaxcave.jit_checks(False):
        txt = str(
            jax.make_jaxpr(
                lambda s: flow.run_period(
                    s, t, p, key=jax.random.key(0), backend="native"
                )
            )(st)
        )
        states = batch_states(st, 3)
        keys = jax.random.split(jax.random.key(0), 3)
        hlo = (
            jax.jit(
                lambda s, k: _vmapped(s, t, p, k, "native"),
            )
            .lower(states, keys)
            .as_text()
        )
    jax.clear_caches()
    assert "ffi_call" in txt and "callback" not in txt
    assert states.parcel_d50.shape == st.parcel_d50.shape  # one copy
    assert hlo.count("jaxcave_flow_period") == 1  # one batched call, no loop
    assert "callback" not in hlo


def test_threaded_batch_matches_single_runs(monkeypatch):
    """Replicates of a batch run on threads: each equals its single run exactly,
    whatever the number of threads; nested vmap folds into one batch."""
    bm, dps, sched = sim._random_model(2)
    p = flow.FlowParams(3.0, 0.5)
    st = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    t = jnp.asarray(sched[0])
    keys = jax.random.split(jax.random.key(5), 6)
    singles = [flow.run_period(st, t, p, key=k, backend="native")[0].grid for k in keys]
    for threads in ("1", "2", "5"):
        monkeypatch.setenv("JAXCAVE_FLOW_THREADS", threads)
        out, rec = _run_period_vmap(batch_states(st, 6), t, p, keys, "native")
        for r in range(6):
            np.testing.assert_array_equal(out.grid[r], singles[r])
    nested = jax.vmap(
        jax.vmap(lambda k: flow.run_period(st, t, p, key=k, backend="native")[0].grid)
    )(keys.reshape(2, 3))
    np.testing.assert_array_equal(nested.reshape(6, -1), np.stack(singles))


SCORE_CASES = [(0.0, False), (0.7, False), (0.7, True)]


@pytest.mark.parametrize(("m", "one_d50"), SCORE_CASES)
def test_score_matches_the_chosen_path(m, one_d50):
    """One drawpoint, one cell drawn per period, threshold 1, in a column of random
    d50 (or of one d50): the void climbs alone. From the grids before and after,
    the path is recovered (the void's moves are the parcels displaced, one per
    level), and the score sum of d/dn, d/dm log p(chosen) is recomputed in numpy.
    Moves with fewer than 9 granular candidates (walls, the subsided surface) are
    among them."""
    rng = np.random.default_rng(0)
    nx, ny, nz = 5, 5, 6
    d50 = rng.uniform(0.05, 1.0, (nx, ny, nz))
    if one_d50:
        d50 = np.full((nx, ny, nz), 0.4)
    bm = flow.BlockModel(np.zeros((nx, ny, nz), np.int32), 2700.0, d50, cell_size=1.0)
    dps = flow.Drawpoints(["a"], [(2, 2, 0)])
    n = 3.0
    p = flow.FlowParams(n, m, score=True)
    t = float(bm.cell_tonnes[0, 0, 0])
    st = flow.init_state(bm, dps, log_capacity=16)
    g = st.geometry
    d50_flat = np.asarray(st.parcel_d50)
    expect = np.zeros(2)
    partial = 0  # moves with some candidates not granular
    for period in range(4):
        grid0 = np.asarray(st.grid)
        st, rec = flow.run_period(
            st, jnp.asarray([t]), p, key=jax.random.key(period), backend="native"
        )
        grid1 = np.asarray(st.grid)
        # the void started at the drawpoint cell and moved up level by level: at
        # level k it took the parcel now at its old position
        v = g.flat(2, 2, 0)
        for _ in range(int(rec.moves)):
            mk0 = grid0[
                v
                + (g.sx * g.sy)
                + np.array([dy * g.sx + dx for dy in (-1, 0, 1) for dx in (-1, 0, 1)])
            ]
            cand = mk0 >= 0
            partial += int(1 < cand.sum() < 9)
            chosen = grid1[v]
            j = int(np.flatnonzero(mk0 == chosen)[0])
            dy, dx = divmod(j, 3)
            dist = np.sqrt(1.0 + (dx - 1) ** 2 + (dy - 1) ** 2)
            ld = np.log(
                np.sqrt(
                    1.0 + (np.arange(9) % 3 - 1) ** 2 + (np.arange(9) // 3 - 1) ** 2
                )
            )
            lw = np.where(cand, np.log(d50_flat[np.maximum(mk0, 0)]), 0.0)
            w = np.where(cand, np.exp(-n * ld - m * lw), 0.0)
            pk = w / w.sum()
            if cand.sum() > 1:
                expect += [(pk * ld).sum() - np.log(dist), (pk * lw).sum() - lw[j]]
            v = v + (g.sx * g.sy) + (dy - 1) * g.sx + (dx - 1)
        assert int(rec.moves) > 0
    # m > 0: ln d50 enters through a float32 table (relative 1e-7 per term, ~30
    # terms); m = 0: float64 logarithms. The sum is O(1).
    np.testing.assert_allclose(np.asarray(st.score), expect, rtol=1e-5, atol=1e-6)
    assert partial > 0
    assert abs(expect[0]) > 1e-2  # both parts exercised, d/dm where d50 varies
    if one_d50:
        # the d/dm terms cancel, to the round-off of ~20 float64 terms of O(1)
        # (the JAX kernels skip them: exactly 0; the native m != 0 carry sums them)
        assert abs(expect[1]) < 1e-12 and abs(np.asarray(st.score)[1]) < 1e-12
    else:
        assert abs(expect[1]) > 1e-2


def test_score_is_zero_for_one_d50_and_one_candidate():
    """With one d50 everywhere the d/dm terms vanish exactly; a void with a single
    candidate (a one-cell-wide column) contributes nothing to either part."""
    bm = flow.BlockModel(np.zeros((1, 1, 8), np.int32), 2700.0, 0.5, cell_size=1.0)
    dps = flow.Drawpoints(["a"], [(0, 0, 0)])
    t = float(bm.cell_tonnes[0, 0, 0])
    st = flow.init_state(bm, dps, log_capacity=8)
    st, rec = flow.run_period(
        st, jnp.asarray([3 * t]), flow.FlowParams(4.0, 1.0, score=True),
        key=jax.random.key(0), backend="native",
    )  # fmt: skip
    assert int(rec.moves) > 0
    np.testing.assert_array_equal(np.asarray(st.score), 0.0)
    bm, dps, sched = sim._random_model(4)
    bm = flow.BlockModel(bm.material, bm.density, 0.3, cell_size=bm.cell_size)
    st = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    st, rec = flow.run_period(
        st, jnp.asarray(sched[0]), flow.FlowParams(4.0, 0.0, score=True),
        key=jax.random.key(1), backend="native",
    )  # fmt: skip
    assert int(rec.moves) > 0 and float(st.score[0]) != 0.0
    assert float(st.score[1]) == 0.0
