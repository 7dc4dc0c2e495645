"""Movement and extraction zones measured as the thesis does (displacement tolerance,
IMZ width/radius/height), against hand-built states."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow


def _column_run(cells_drawn):
    # a 1-cell-wide column: every void climbs straight up, so after drawing c cells
    # the parcels left in the column have all moved down by exactly c cells
    mat = np.zeros((1, 1, 8), np.int32)
    air = np.zeros(mat.shape, bool)
    air[:, :, 7] = True
    bm = flow.BlockModel(mat, 2700.0, 1.0, air=air, cell_size=2.0)
    dps = flow.Drawpoints(["dp"], [(0, 0, 0)])
    t = float(bm.cell_tonnes[0, 0, 0])
    st, _ = flow.simulate(
        bm,
        dps,
        [[t]] * cells_drawn,
        flow.FlowParams(3.0),
        key=jax.random.key(0),
        progress=False,
    )
    return st


def test_displacement_and_tolerance_on_a_column():
    st = _column_run(2)
    d = np.asarray(flow.displacement(st))[0, 0]
    assert np.all(np.isinf(d[:2]))  # the two extracted cells
    np.testing.assert_allclose(d[2:7], 4.0)  # 2 cells x 2 m
    assert d[7] == 0.0  # air
    mz = np.asarray(flow.movement_zone(st))[0, 0]
    np.testing.assert_array_equal(mz, [True] * 7 + [False])
    np.testing.assert_array_equal(mz, np.asarray(flow.displaced_zone(st))[0, 0])
    # displaced by 2 cells (4 m): everything; by more than 2 cells: extracted only
    assert np.asarray(flow.movement_zone(st, tolerance=4.0)).sum() == 7
    assert np.asarray(flow.movement_zone(st, tolerance=4.1)).sum() == 2
    with pytest.raises(ValueError, match="tolerance"):
        flow.movement_zone(st, tolerance=0.0)


def test_default_movement_zone_is_the_displaced_zone_on_a_random_run():
    mat = np.zeros((7, 7, 8), np.int32)
    bm = flow.BlockModel(mat, 2700.0, 1.0, cell_size=2.0)
    dps = flow.Drawpoints(["dp"], [(3, 3, 0)])
    t = float(bm.cell_tonnes[0, 0, 0])
    st, _ = flow.simulate(
        bm,
        dps,
        [[5 * t]] * 2,
        flow.FlowParams(3.0),
        key=jax.random.key(1),
        progress=False,
    )
    mz = np.asarray(flow.movement_zone(st))
    np.testing.assert_array_equal(mz, np.asarray(flow.displaced_zone(st)))
    # a coarser tolerance gives a sub-zone that still holds the extraction zone
    big = np.asarray(flow.movement_zone(st, tolerance=2.0 * 2.0))
    iez = np.asarray(flow.extraction_zone(st))
    assert np.all(big <= mz) and np.all(iez <= big) and big.sum() < mz.sum()


def test_imz_size_of_a_hand_built_mask():
    m = np.zeros((9, 5, 10), bool)
    m[4, 2, 0:8] = True  # a stem
    m[2:7, 1:4, 3] = True  # widest at level 3: 5 cells in x, 3 in y
    wx, wy, h = flow.imz_size(jnp.asarray(m), 0.01)
    assert float(wx) == pytest.approx(0.05) and float(wy) == pytest.approx(0.03)
    assert float(h) == pytest.approx(0.08)
    assert float(flow.imz_size(jnp.asarray(m), 0.01, base_level=2)[2]) == (
        pytest.approx(0.06)
    )
    # the numpy helpers agree
    assert flow.zone_width(m, 0.01) == pytest.approx(float(wx))
    assert flow.zone_height(m, 0.01) == pytest.approx(float(h))
    z = flow.imz_size(jnp.zeros((3, 3, 3), bool), 0.01)
    assert all(float(v) == 0.0 for v in z)
