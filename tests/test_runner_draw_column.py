"""The one draw column (jaxcave.runner._draw_column): tributary areas and tonnes
per metre of HOD against a hand computation on a hand-built layout (ties, the
edge rule's radius, a footprint cell kept by its drawpoint, a solid cell, a
denser cell, a diluent layer), and a draw-control run where the rule's HOD,
drawpoint_summary.csv's and the HOD map's are one number."""

import csv
import dataclasses
import json

import numpy as np
import pytest

from jaxcave import flow, runner
from jaxcave.runner._draw_column import draw_columns


def _model():
    """7 x 3 x 4 cells of 2 m, 2500 kg/m^3 (20 t a cell); cell (0, 0, 0) at 3000
    kg/m^3 (24 t); cell (6, 2, 0) solid; the top layer (k = 3) diluent (id 1)."""
    mat = np.zeros((7, 3, 4), int)
    mat[:, :, 3] = 1
    dens = np.full(mat.shape, 2500.0)
    dens[0, 0, 0] = 3000.0
    cave = np.ones(mat.shape, bool)
    cave[6, 2, 0] = False
    return flow.BlockModel(mat, dens, 0.1, cave=cave, cell_size=2.0)


def test_tributary_tonnes_by_hand():
    bm = _model()
    dps = flow.Drawpoints(["A", "B"], [(1, 1, 0), (5, 1, 0)])
    dc = draw_columns(bm, dps, diluent=(1,))
    # default radius: the spacing, 4 cells = 8 m; every cell lies within 2.24
    # cells of its drawpoint. Column i = 3 is 2 cells from A and from B: a tie,
    # to A (first in file order). A: i = 0..3 (12 plan cells), B: i = 4..6 (9).
    assert dc.radius_m == 8.0
    np.testing.assert_array_equal(dc.owner[:4], 0)
    np.testing.assert_array_equal(dc.owner[4:], 1)
    np.testing.assert_allclose(dc.area_m2, [48.0, 36.0])
    # level k = 0: A 11 x 20 + 24 = 244 t over 2 m; B 8 x 20 (one solid) = 160 t
    np.testing.assert_allclose(dc.tonnes_per_m, [122.0, 80.0], rtol=1e-14)
    # columns to the cave back (4 layers): A 12 x 4 x 20 + 4 = 964, B 36 x 20 - 20
    np.testing.assert_allclose(dc.column_t, [964.0, 700.0], rtol=1e-14)
    np.testing.assert_allclose(dc.ore_t, [724.0, 520.0], rtol=1e-14)
    np.testing.assert_allclose(dc.column_height_m, [964 / 122, 700 / 80])
    np.testing.assert_allclose(dc.ore_height_m, [724 / 122, 520 / 80])
    np.testing.assert_allclose(dc.cave_back_m, [8.0, 8.0])
    np.testing.assert_allclose(dc.hod_m([244.0, 40.0]), [2.0, 0.5])
    np.testing.assert_allclose(dc.hod_pct([482.0, 350.0]), [50.0, 50.0])


def test_edge_rule_radius_and_footprint_cells():
    bm = _model()
    # radius 3 m = 1.5 cells: the 3 x 3 cells around each drawpoint (diagonal
    # 1.41 cells), so A loses column i = 3, which is nobody's
    dps = flow.Drawpoints(["A", "B"], [(1, 1, 0), (5, 1, 0)])
    dc = draw_columns(bm, dps, radius_m=3.0)
    np.testing.assert_array_equal(dc.owner[3], -1)
    np.testing.assert_allclose(dc.tonnes_per_m, [(8 * 20 + 24) / 2, 80.0])
    # B's footprint reaches (3, 1, 0): that cell is B's, whatever the radius or
    # the tie says
    fp = flow.Drawpoints(["A", "B"], [(1, 1, 0), [(5, 1, 0), (4, 1, 0), (3, 1, 0)]])
    dc = draw_columns(bm, fp, radius_m=3.0)
    assert dc.owner[3, 1] == 1 and dc.owner[3, 0] == -1
    np.testing.assert_allclose(dc.tonnes_per_m, [92.0, 90.0])
    dc = draw_columns(bm, fp)  # default radius: the tie's cell (3, 1) goes to B
    np.testing.assert_allclose(dc.tonnes_per_m, [112.0, 90.0])
    # the column's vertical extent follows the cave given: a cave two layers high
    caved = np.asarray(bm.granular).copy()
    caved[:, :, 2:] = False
    dc = draw_columns(bm, dps, caved=caved)
    # layer 0 as above, layer 1: 12 and 9 cells of 20 t
    np.testing.assert_allclose(dc.column_t, [244.0 + 240.0, 160.0 + 180.0])
    np.testing.assert_allclose(dc.cave_back_m, [4.0, 4.0])
    with pytest.raises(ValueError, match="radius_m"):
        draw_columns(bm, dps, radius_m=0.0)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_rule_summary_and_map_give_one_hod(quiet_demo, tmp_path):
    """Uniform draw with a 3 m HOD limit: the drawpoints the rule closes close at
    3 m by its tonnes; the report's and the summary's HOD by tonnes drawn are the
    same number, within half a cell of the rule's; the map plots the summary's."""
    toml = quiet_demo
    toml.write_text(
        toml.read_text() + '\n[draw_control]\nstrategy = "uniform"\nhod_limit_m = 3.0\n'
    )
    sc = dataclasses.replace(runner.load_scenario(toml), replicates=1)
    inp = runner.build_inputs(sc)
    res = runner.simulate_scenario(inp, progress=False)
    out = runner.write_outputs(res, tmp_path / "out")
    rep = _rows(out / "draw_control_report.csv")
    names = list(inp.drawpoints.names)
    P, D = inp.schedule.shape
    get = {
        k: np.array([float(r[k]) for r in rep]).reshape(P, D)
        for k in ("hod_given_m", "hod_m")
    }
    closed = np.array([r["limit"] == "closed" for r in rep]).reshape(P, D).any(0)
    assert closed.any()
    np.testing.assert_allclose(get["hod_given_m"][-1, closed], 3.0, rtol=1e-12)
    summ = {r["drawpoint"]: r for r in _rows(out / "drawpoint_summary.csv")}
    hod_s = np.array([float(summ[n]["hod_m"]) for n in names])
    np.testing.assert_allclose(hod_s, get["hod_m"][-1], rtol=1e-12)
    tpm = np.array([float(summ[n]["tonnes_per_m"]) for n in names])
    js = json.loads((out / "draw_control.json").read_text())
    np.testing.assert_allclose(tpm, [js["tonnes_per_m"][n] for n in names], rtol=1e-14)
    cell_t = float(np.asarray(inp.block_model.cell_tonnes).max())
    assert np.all(np.abs(hod_s - get["hod_given_m"][-1]) <= 0.5 * cell_t / tpm + 1e-9)
    # the map: the summary's HOD per period, the same as the report's
    s = runner._report.drawpoint_summary(inp, res.states, res.history, (10, 90))
    np.testing.assert_allclose(s.per_replicate["hod_m_by_period"][0], get["hod_m"],
                               rtol=1e-12)  # fmt: skip
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig = runner._figures._hod_maps(plt, inp, s)
    last = fig.axes[len(np.unique(np.linspace(0, P - 1, min(P, 12)).round())) - 1]
    shown = {t.get_text().split("\n")[0]: t.get_text().split("\n")[1]
             for t in last.texts}  # fmt: skip
    plt.close(fig)
    assert shown == {n: f"{h:.1f} m" for n, h in zip(names, hod_s, strict=True)}
    # drawn vs scheduled: the schedule's tonnes, the rule's and those drawn, and
    # the totals against the schedule (not the rule's tonnes)
    fig, ax = plt.subplots()
    runner._figures._drawn_vs_scheduled(ax, inp, res.history, (10, 90))
    labels = ax.get_legend_handles_labels()[1]
    title = ax.get_title()
    plt.close(fig)
    assert labels == ["asked by the schedule", "given by the draw-control rule",
                      "drawn"]  # fmt: skip
    asked = inp.draw_control["requested_t"].sum()
    drawn = float(np.asarray(res.history.tonnes).sum())
    assert f"asked {asked:,.0f} t, drawn {drawn:,.0f} t" in title
    defn = json.loads((out / "summary.json").read_text())["drawpoint_summary"]
    # the bundled drawpoints' nearest neighbours are 6, 4, 6, 4 m apart: median 5 m
    assert defn["tributary_radius_m"] == 5.0
    assert defn["tributary_radius_from"].startswith("default")
