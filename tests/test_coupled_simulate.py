"""The coupled driver: exact reduction to the flow simulator, readings, the hook."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import coupled, flow
from jaxcave.coupled import AbstractFragmentation, FragState
from jaxcave.stress import CAStressParams, PiecewiseLinear, StressGrid, ca_stress

CS = 0.5


def _setup():
    shape = (6, 6, 9)
    bm = flow.BlockModel(np.zeros(shape, np.int32), 2000.0, 0.3, cell_size=CS)
    dps = flow.Drawpoints(["A", "B"], [(1, 2, 0), (4, 3, 0)])
    t = float(np.asarray(bm.cell_tonnes)[0, 0, 0])
    sched = np.array([[3 * t, 2 * t], [t, 4 * t], [2 * t, 0.0], [0.0, 3 * t]])
    return bm, dps, sched


def _coupling(interval=1):
    return coupled.StressCoupling(
        0.95,
        3.0,
        0.5,
        0.3,
        PiecewiseLinear(jnp.asarray([0.0, 4.0]), jnp.asarray([0.7, 0.5])),
        window=1,
        interval=interval,
    )


def _assert_tree_equal(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.parametrize("with_stress", [False, True])
def test_reproduces_uncoupled_simulator_exactly(with_stress):
    bm, dps, sched = _setup()
    p = flow.FlowParams(n=3.0, m=0.2)
    key = jax.random.key(11)
    st, hist = flow.simulate(bm, dps, sched, p, key=key, progress=False)
    res = coupled.simulate_coupled(
        bm,
        dps,
        sched,
        p,
        key=key,
        stress=_coupling() if with_stress else None,
        probes=[coupled.LoadCellProbe("c", [(2, 2)])] if with_stress else (),
        progress=False,
    )
    # Stress is read-only for the flow: with or without it, bit-identical.
    _assert_tree_equal(res.state, st)
    _assert_tree_equal(res.history, hist)
    assert (res.probes is None) == (not with_stress)


def test_readings_interval_initial_value_and_mass():
    bm, dps, sched = _setup()
    key = jax.random.key(4)
    c = _coupling(interval=2)
    probe = coupled.LoadCellProbe("c", [(2, 2), (3, 2)])
    res = coupled.simulate_coupled(
        bm,
        dps,
        sched,
        flow.FlowParams(n=3.0),
        key=key,
        stress=c,
        probes=[probe],
        progress=False,
    )
    ps = res.probes
    np.testing.assert_array_equal(np.asarray(ps.period), [0, 2, 4])
    cum = np.concatenate([[0.0], np.cumsum(np.asarray(res.history.tonnes).sum(1))])
    np.testing.assert_allclose(np.asarray(ps.mass_drawn_t), cum[[0, 2, 4]])
    # Reading 0 is the static CA field of the filled model, same s field.
    g = StressGrid.homogeneous(bm.shape, 2000.0, CS)
    r0 = ca_stress(
        g,
        CAStressParams(c.E, c.mu_s, c.sigma_s),
        key=coupled.stress_key_for(key),
        boundary=c.boundary,
        save_field=False,
    )
    np.testing.assert_allclose(float(ps.sigma_v0_Pa[0]), float(probe(r0)), rtol=1e-12)
    np.testing.assert_allclose(np.asarray(ps.ratio[0]), 1.0)
    lb = np.asarray(res.load_balance)
    np.testing.assert_allclose(lb[:, 0], lb[:, 1:].sum(1), rtol=1e-12)


class _Recorder(AbstractFragmentation):
    """Accumulates moved_m and sigma*moved per parcel; halves nothing."""

    def init(self, flow_state):
        n = flow_state.parcel_d50.shape[0]
        z = jnp.zeros((n,), flow_state.parcel_d50.dtype)
        return FragState(stress_time=z, d50_initial=z)

    def update(self, flow_state, frag_state, sigma, moved, dt_days):
        return flow_state, FragState(
            stress_time=frag_state.stress_time + sigma * dt_days,
            d50_initial=frag_state.d50_initial + moved,
        )

    def report(self, flow_state, frag_state, record):
        return {"tonnes": record.tonnes}


def test_hook_gets_travel_and_lithostatic_stress_without_stress_model():
    bm, dps, sched = _setup()
    key = jax.random.key(8)
    res = coupled.simulate_coupled(
        bm,
        dps,
        sched,
        flow.FlowParams(n=3.0),
        key=key,
        fragmentation=_Recorder(),
        period_days=2.0,
        progress=False,
    )
    # Sum of per-period travel = total distance travelled (direct).
    np.testing.assert_allclose(
        np.asarray(res.frag_state.d50_initial),
        np.asarray(res.state.parcel_distance),
        rtol=1e-12,
        atol=1e-12,
    )
    # The hook saw the lithostatic field: a top-level parcel that never moved sat
    # under nothing, so sigma = its own rho g dz in every period (x 2 days).
    mk = np.asarray(flow.cell_markers(res.state))[:, :, 8].ravel()
    never = np.asarray(res.state.parcel_last_moved)[mk] < 0
    assert never.any()
    top = mk[never][0]
    expect = 2000.0 * 9.81 * CS * 2.0 * sched.shape[0]
    assert float(res.frag_state.stress_time[top]) == pytest.approx(expect)
    assert res.frag_report["tonnes"].shape == (4, 2)


def test_bad_driver_inputs():
    bm, dps, sched = _setup()
    key = jax.random.key(0)
    p = flow.FlowParams(n=3.0)
    with pytest.raises(ValueError, match="period_days"):
        coupled.simulate_coupled(bm, dps, sched, p, key=key, period_days=-1.0)
    pr = coupled.LoadCellProbe("x", [(0, 0)])
    with pytest.raises(ValueError, match="duplicate names"):
        coupled.simulate_coupled(bm, dps, sched, p, key=key, probes=[pr, pr])
    with pytest.raises(ValueError, match="outside"):
        coupled.simulate_coupled(
            bm, dps, sched, p, key=key, probes=[coupled.LoadCellProbe("y", [(9, 0)])]
        )


def test_concurrent_ensemble_equals_sequential_runs():
    # replicates in host threads: each must be exactly its own sequential run
    # (no shared state between concurrent replicates), in key order
    bm, dps, sched = _setup()
    params = flow.FlowParams(4.0, 0.0)
    probes = (coupled.LoadCellProbe("dp", [(1, 2)], level=0),)
    keys = jax.random.split(jax.random.key(3), 5)
    kw = dict(stress=_coupling(), probes=probes)
    ens = coupled.simulate_coupled_ensemble(
        bm, dps, sched, params, keys=keys, workers=3, progress=False, **kw
    )
    assert len(ens) == 5
    logs = set()
    for k, got in zip(keys, ens, strict=True):
        want = coupled.simulate_coupled(
            bm, dps, sched, params, key=k, progress=False, **kw
        )
        _assert_tree_equal(
            (got.state, got.history, got.probes),
            (want.state, want.history, want.probes),
        )
        logs.add(np.asarray(got.state.log_marker).tobytes())
    assert len(logs) == 5  # the replicates differ from each other
    with pytest.raises(ValueError, match="workers"):
        coupled.simulate_coupled_ensemble(bm, dps, sched, params, keys=keys, workers=0)
    with pytest.raises(ValueError, match="stress_key"):
        coupled.simulate_coupled_ensemble(
            bm, dps, sched, params, keys=keys, stress_key=keys[0]
        )


@pytest.mark.parametrize("interval", [1, 2])
def test_resumed_run_equals_one_call(interval):
    # a run in two chunks (the second resuming the first) is bit for bit one call
    # over the whole schedule: flow, stress readings, probes, fragmentation
    import jaxcave.comminution as cm

    bm, dps, sched = _setup()
    params = flow.FlowParams(4.0, 0.5)
    sizes = coupled.sieve_series(600.0, 10)
    frag = coupled.TravelDistanceFragmentation(
        jnp.asarray(0.05),
        jnp.asarray(1.0),
        jnp.asarray(0.05),
        coupled.BCCMReport(
            [coupled.psd_from_percentiles(sizes, 0.15, 0.3)], cm.bccm_preset("A")
        ),
    )
    bm = flow.BlockModel(
        np.zeros(bm.shape, np.int32),
        2000.0,
        0.3,
        attributes={"ucs_MPa": np.full(bm.shape, 60.0)},
        cell_size=CS,
    )
    kw = dict(
        key=jax.random.key(4),
        stress=_coupling(interval),
        fragmentation=frag,
        probes=(coupled.LoadCellProbe("dp", [(1, 2)], level=0),),
        progress=False,
    )
    days = np.array([30.0, 20.0, 30.0, 10.0])
    whole = coupled.simulate_coupled(bm, dps, sched, params, period_days=days, **kw)
    big = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    first = coupled.simulate_coupled(
        bm, dps, sched[:2], params, period_days=days[:2], state=big, **kw
    )
    both = coupled.simulate_coupled(
        bm, dps, sched[2:], params, period_days=days[2:], resume=first, **kw
    )
    _assert_tree_equal(
        (both.state, both.history, both.probes, both.frag_state, both.frag_report),
        (whole.state, whole.history, whole.probes, whole.frag_state, whole.frag_report),
    )
    assert whole.probes.period.shape[0] == 1 + 4 // interval
    if interval == 2:  # a chunk that does not end on a reading cannot be resumed
        one = coupled.simulate_coupled(
            bm, dps, sched[:1], params, period_days=days[:1], state=big, **kw
        )
        with pytest.raises(ValueError, match="multiple of"):
            coupled.simulate_coupled(
                bm, dps, sched[1:], params, period_days=days[1:], resume=one, **kw
            )
