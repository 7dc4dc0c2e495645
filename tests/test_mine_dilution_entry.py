"""experiments/mine_dilution_entry.py: the schedules made to reach Table 1's
isolations give that isolation by the thesis's own UI (Eq. 2.8, computed by
``jaxcave.planning``), every drawpoint draws the scenario's tonnes, and Table 1's
scatter is the hand-computed residual standard deviation of its four sectors."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from jaxcave import planning
from jaxcave.scenarios import el_salvador_scenario

PATH = Path(__file__).resolve().parents[1] / "experiments" / "mine_dilution_entry.py"


@pytest.fixture(scope="module")
def exp():
    spec = importlib.util.spec_from_file_location("mine_dilution_entry", PATH)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.fixture(scope="module")
def sc():
    return el_salvador_scenario(0.25)


@pytest.mark.parametrize("kind", ["isolated_57", "isolated_34", "isolated_57_blocks"])
def test_isolated_schedules_reach_their_isolation(exp, sc, kind):
    sched = exp.make_schedule(sc, kind)
    # every drawpoint draws the scenario's tonnes (1.5 x its ore column)
    np.testing.assert_allclose(sched.sum(0), sc.schedule.sum(0), rtol=1e-12)
    ui, _, _ = planning.uniformity_index(sched, exp._neighbours(sc))
    iso = float(planning.isolated_tonnage_pct(sched, ui, exp.ISOLATED_UI))
    # the planned tonnes: isolated in the checkerboard periods only, exactly
    share = float(kind.split("_")[1])
    assert iso == pytest.approx(share, abs=1e-9)
    # a checkerboard period: each drawing drawpoint has its side neighbours idle
    P = sched.shape[0]
    cb = [p for p in range(P) if (sched[p] == 0).any()]
    assert len(cb) % 2 == 0 and 0 < len(cb) < P
    a, b = exp._grid_index(sc.drawpoints.cells)
    for p in cb:
        on = sched[p] > 0
        assert len(set(((a + b) % 2)[on])) == 1  # one colour draws


def test_blocks_hold_one_colour_first(exp, sc):
    alt = exp.make_schedule(sc, "isolated_57")
    blk = exp.make_schedule(sc, "isolated_57_blocks")
    a, b = exp._grid_index(sc.drawpoints.cells)
    colour = (a + b) % 2

    def first_colours(s):
        return [int(colour[s[p] > 0][0]) for p in range(len(s)) if (s[p] == 0).any()]

    ca, cb = first_colours(alt), first_colours(blk)
    k = len(ca)
    assert ca == [q % 2 for q in range(k)]
    assert cb == [0] * (k // 2) + [1] * (k // 2)


def test_other_schedules_and_bad_names(exp, sc):
    np.testing.assert_array_equal(exp.make_schedule(sc, "scenario"), sc.schedule)
    u = exp.make_schedule(sc, "uniform")
    assert np.all(u == u[0]) and u.sum() == pytest.approx(sc.schedule.sum())
    for bad in ("isolated_0", "isolated_57_x", "random"):
        with pytest.raises(ValueError, match="schedule"):
            exp.make_schedule(sc, bad)


def test_table1_scatter_by_hand(exp):
    # the four sectors (isolation %, DE %) of thesis Table 1, fitted by hand:
    # x = 34, 57, 19, 34 (mean 36), y = 57, 41, 62, 54 (mean 53.5)
    x = np.array([34.0, 57.0, 19.0, 34.0])
    y = np.array([57.0, 41.0, 62.0, 54.0])
    sxy = ((x - 36) * (y - 53.5)).sum()  # -411
    sxx = ((x - 36) ** 2).sum()  # 731
    b = sxy / sxx
    res = y - (53.5 - b * 36) - b * x
    assert exp.table1_scatter() == pytest.approx(np.sqrt((res**2).sum() / 2), 1e-12)
    assert 1.9 < exp.table1_scatter() < 2.0  # 1.95 points


def test_coarsen_keeps_the_draw_fraction(exp, sc):
    c = exp.coarsen(sc, 4.0)
    bm = c.block_model
    assert bm.cell_size == 4.0 and bm.shape == (18, 26, 50)
    # the ore column by hand: the 4 x 5 coarse cells of the spacing area from the
    # level to the first shale cell (levels 0-12 of 4 m: fine levels 0-24 are
    # ore, the shale starts at fine level 25 -> coarse level 13)
    assert c.ore_top_k == 13
    t_cell = 4.0**3 * 2.7
    np.testing.assert_allclose(c.column_tonnes, 4 * 5 * 13 * t_cell, rtol=1e-12)
    # 1.5 x the ore column drawn, as in the fine scenario
    np.testing.assert_allclose(
        c.schedule.sum(0) / c.column_tonnes,
        sc.schedule.sum(0) / sc.column_tonnes,
        rtol=1e-12,
    )
    mat = np.asarray(bm.material)
    assert (mat[:, :, :13] == 0).all() and (mat[:, :, 13:] == exp.SHALE).all()
    with pytest.raises(ValueError, match="cell_m"):
        exp.coarsen(sc, 3.0)
