"""Conservation, determinism, checkpoint/resume, bookkeeping, errors, HLO copies."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow


def _random_model(seed, one_d50=False):
    rng = np.random.default_rng(seed)
    nx, ny, nz = 8, 7, 9
    mat = rng.integers(0, 3, (nx, ny, nz)).astype(np.int32)
    dens = rng.uniform(1800, 3000, mat.shape)
    d50 = rng.uniform(0.05, 1.2, mat.shape)
    if one_d50:  # the same draws otherwise: the same model with one d50
        d50 = np.full(mat.shape, 0.5)
    cave = rng.random(mat.shape) > 0.15
    cave[:, :, 0:2] = True
    air = np.zeros(mat.shape, bool)
    air[:, :, 7:] = rng.random((nx, ny, 2)) > 0.3
    bm = flow.BlockModel(
        mat, dens, d50, cave=cave, air=air, attributes={"cu": rng.random(mat.shape)}
    )
    dps = flow.Drawpoints(
        ["a", "b", "c"], [(2, 2, 0), [(5, 4, 0), (6, 4, 0)], (2, 5, 1)]
    )
    sched = rng.uniform(0, 200, (4, 3))
    sched[1, 0] = 0.0
    return bm, dps, sched


@pytest.mark.parametrize("seed", [0, 1])
def test_exact_conservation_random_models_and_schedules(seed):
    bm, dps, sched = _random_model(seed)
    params = flow.FlowParams(3.0, 1.0)
    st, h = flow.simulate(bm, dps, sched, params, key=jax.random.key(seed))
    cm = np.asarray(flow.cell_markers(st))
    log = flow.extraction_log(st)
    gran0 = np.asarray(bm.granular).reshape(-1)
    initial = np.flatnonzero(gran0)
    now = np.concatenate([cm[cm >= 0], log["marker"]])
    # the multiset of markers is preserved: no parcel lost or duplicated
    np.testing.assert_array_equal(np.sort(now), initial)
    # markers sit where they belong: the grid holds only ids of granular cells
    assert len(np.unique(cm[cm >= 0])) == (cm >= 0).sum()
    # tonnes per material: extracted (from history) + in grid = initial
    t0 = np.asarray(bm.cell_tonnes).reshape(-1)
    m0 = np.asarray(bm.material).reshape(-1)
    for mat in range(bm.n_materials):
        init = t0[initial][m0[initial] == mat].sum()
        in_grid = t0[cm[cm >= 0]][m0[cm[cm >= 0]] == mat].sum()
        drawn = float(np.asarray(h.tonnes_by_material)[:, :, mat].sum())
        np.testing.assert_allclose(drawn + in_grid, init, rtol=1e-12)
    # no tonnes lost to rounding: scheduled = drawn + carried remainder
    np.testing.assert_allclose(
        np.asarray(h.tonnes).sum(0) + np.asarray(h.owed)[-1], sched.sum(0), rtol=1e-12
    )
    assert np.all(np.abs(np.asarray(h.owed)) <= 0.5 * 3000 * 8 / 1000 + 1e-9)
    # the log's tonnes agree with the history
    np.testing.assert_allclose(log["tonnes"].sum(), float(np.asarray(h.tonnes).sum()))


def test_determinism_and_key_dependence():
    bm, dps, sched = _random_model(3)
    p = flow.FlowParams(4.0, 0.5)
    a, _ = flow.simulate(bm, dps, sched, p, key=jax.random.key(11))
    b, _ = flow.simulate(bm, dps, sched, p, key=jax.random.key(11))
    c, _ = flow.simulate(bm, dps, sched, p, key=jax.random.key(12))
    np.testing.assert_array_equal(np.asarray(a.grid), np.asarray(b.grid))
    np.testing.assert_array_equal(np.asarray(a.log_marker), np.asarray(b.log_marker))
    assert not np.array_equal(np.asarray(a.grid), np.asarray(c.grid))


def test_checkpoint_resume_is_identical(tmp_path):
    bm, dps, sched = _random_model(4)
    p = flow.FlowParams(4.0, 1.0)
    key = jax.random.key(5)
    full, hf = flow.simulate(bm, dps, sched, p, key=key)
    half, _ = flow.simulate(
        bm,
        dps,
        sched[:2],
        p,
        key=key,
        state=flow.init_state(bm, dps, log_capacity=full.geometry.log_capacity),
    )
    path = tmp_path / "state.jxc"
    flow.save_checkpoint(path, half)
    like = flow.init_state(bm, dps, log_capacity=full.geometry.log_capacity)
    resumed = flow.load_checkpoint(path, like)
    end, hr = flow.simulate(bm, dps, sched[2:], p, key=key, state=resumed)
    for a, b in zip(jax.tree.leaves(full), jax.tree.leaves(end), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_array_equal(np.asarray(hf.tonnes)[2:], np.asarray(hr.tonnes))


def test_vmap_replicates_match_single_runs_and_scan():
    bm, dps, sched = _random_model(6)
    p = flow.FlowParams(4.0, 0.0)
    keys = jax.random.split(jax.random.key(0), 3)
    states, hist = flow.simulate_ensemble(bm, dps, sched, p, keys=keys)
    single, hs = flow.simulate(bm, dps, sched, p, key=keys[1])
    np.testing.assert_array_equal(np.asarray(states.grid[1]), np.asarray(single.grid))
    np.testing.assert_array_equal(np.asarray(hist.tonnes[1]), np.asarray(hs.tonnes))
    st0 = flow.init_state(bm, dps, log_capacity=single.geometry.log_capacity)
    sc, _ = jax.jit(lambda s, t: flow.simulate_scan(s, t, p, key=keys[1]))(
        st0, jnp.asarray(sched)
    )
    np.testing.assert_array_equal(np.asarray(sc.grid), np.asarray(single.grid))
    bands = flow.ensemble_bands(hist.tonnes)
    assert bands["mean"].shape == hist.tonnes.shape[1:]


def test_exhausted_drawpoint_is_reported():
    mat = np.zeros((3, 3, 3), np.int32)
    bm = flow.BlockModel(mat, 2500.0, 1.0)
    dps = flow.Drawpoints(["dp"], [(1, 1, 0)])
    st, h = flow.simulate(
        bm, dps, [[1e6]], flow.FlowParams(4.0, 0.0), key=jax.random.key(0)
    )
    assert bool(h.exhausted[0, 0])
    assert int(h.cells[0, 0]) <= 27
    np.testing.assert_allclose(float(h.tonnes[0, 0] + h.owed[0, 0]), 1e6)


def test_derived_outputs():
    mat = np.zeros((11, 11, 12), np.int32)
    mat[:, :, 6:] = 1
    bm = flow.BlockModel(
        mat,
        2700.0,
        np.where(mat == 1, 0.1, 1.0),
        attributes={"cu": np.where(mat == 0, 1.0, 0.0)},
    )
    dps = flow.Drawpoints(["dp"], [(5, 5, 0)])
    st, h = flow.simulate(
        bm, dps, [[21.6 * 40]] * 3, flow.FlowParams(4.0, 1.0), key=jax.random.key(1)
    )
    dil = np.asarray(flow.dilution(h, 1))[:, 0]
    cu = np.asarray(h.attributes)[:, 0, 0]
    np.testing.assert_allclose(dil + cu, 1.0)  # grade 1 in ore, 0 in diluent
    ez, mz = np.asarray(flow.extraction_zone(st)), np.asarray(flow.movement_zone(st))
    assert ez.sum() == 120 and np.all(mz[ez])  # IEZ inside IMZ
    assert flow.zone_height(mz, 2.0) >= flow.zone_height(ez, 2.0)
    with pytest.raises(TypeError, match="half_width"):
        flow.draw_column_tonnes(bm, dps)  # the column width is required
    with pytest.raises(ValueError, match="half_width"):
        flow.draw_column_tonnes(bm, dps, half_width=-1)
    # closed form: a (2 hw + 1)^2 prism from the drawpoint level up, clipped to
    # the grid, every cell caved and of one density
    nz = bm.shape[2]
    tc = float(np.asarray(bm.cell_tonnes)[0, 0, 0])
    for hw in (0, 2):
        col = flow.draw_column_tonnes(bm, dps, half_width=hw)
        assert col[0] == pytest.approx((2 * hw + 1) ** 2 * nz * tc, rel=1e-12)
    col = flow.draw_column_tonnes(bm, dps, half_width=0)
    de = flow.dilution_entry(st, 1, col)
    log = flow.extraction_log(st)
    first = np.argmax(log["material"] == 1)
    np.testing.assert_allclose(de[0], 100 * 21.6 * first / col[0])


def test_bad_input_errors():
    mat = np.zeros((4, 4, 4), np.int32)
    bm = flow.BlockModel(mat, 2700.0, 1.0)
    with pytest.raises(ValueError, match="outside the grid"):
        flow.Drawpoints(["a"], [(9, 0, 0)]).validate(bm)
    cave = np.ones(mat.shape, bool)
    cave[0, 0, 0] = False
    with pytest.raises(ValueError, match="solid rock"):
        flow.Drawpoints(["a"], [(0, 0, 0)]).validate(
            flow.BlockModel(mat, 2700.0, 1.0, cave=cave)
        )
    with pytest.raises(ValueError, match="duplicate drawpoint name"):
        flow.Drawpoints(["a", "a"], [(0, 0, 0), (1, 1, 0)])
    dps = flow.Drawpoints(["a"], [(1, 1, 0)])
    with pytest.raises(ValueError, match="unknown drawpoint"):
        flow.make_schedule(dps, {"zz": [1.0]})
    with pytest.raises(ValueError, match="finite and >= 0"):
        flow.make_schedule(dps, [[-1.0]])
    with pytest.raises(ValueError, match="density"):
        flow.BlockModel(mat, np.nan, 1.0)
    with pytest.raises(ValueError, match="d50"):
        flow.BlockModel(mat, 2700.0, 0.0)
    with pytest.raises(ValueError, match="FlowParams.n"):
        flow.FlowParams(-1.0, 0.0)
    with pytest.raises(ValueError, match="FlowParams.m"):
        flow.FlowParams(1.0, -0.5)
    cave = np.ones(mat.shape, bool)
    cave[:, :, 1] = False
    with pytest.raises(ValueError, match="no flow path"):
        flow.Drawpoints(["a"], [(1, 1, 0)]).validate(
            flow.BlockModel(mat, 2700.0, 1.0, cave=cave)
        )
    with pytest.raises(ValueError, match="already belongs"):
        flow.Drawpoints(["a", "b"], [(1, 1, 0), [(2, 2, 0), (1, 1, 0)]]).validate(bm)


@pytest.mark.parametrize("threshold", [1, 2])
def test_no_grid_sized_copies_in_the_hot_loop(threshold):
    nx, ny, nz = 13, 11, 17  # sizes chosen so the padded grid size is unique
    bm = flow.BlockModel(np.zeros((nx, ny, nz), np.int32), 2700.0, 1.0)
    dps = flow.Drawpoints(["a", "b"], [(3, 5, 0), [(8, 5, 0), (9, 5, 0)]])
    st = flow.init_state(bm, dps, log_capacity=100)
    # the sweep kernel's loop (the sequential kernel's: tests/test_flow_order.py)
    p = flow.FlowParams(4.0, 1.0, threshold, order="sweep")
    dt = st.parcel_density.dtype
    txt = (
        jax.jit(lambda s, t, k: flow.run_period(s, t, p, key=k))
        .lower(st, jnp.ones(2, dt), jax.random.key(0))
        .compile()
        .as_text()
    )
    size = st.geometry.size
    copies = [ln for ln in txt.splitlines() if re.search(rf"\[{size}\]\S* copy\(", ln)]
    # one copy at entry of the period loop is allowed (the donated-less input);
    # none inside the sweep loop
    body = [ln for ln in copies if "while/body" in ln]
    assert len(copies) <= 1 and not body, copies
