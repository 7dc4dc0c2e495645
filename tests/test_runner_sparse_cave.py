"""A sparse export under topography with a growing cave (issue 23): the sparse
fixture of ``tests/data/sparse`` (4 m blocks, sub-blocks, -99 assays, a hole
filled as solid rock, air above the topography), drawbells, a MassFlow wide
schedule and ``[cave] surfaces``: one CSV with three surveyed cave backs per period.

Checked against what the inputs say independently of the run: the cells caved per
period are the present blocks between two surveyed backs (counted from the block
model as read), the cave-back elevations are the surveyed ones, the draw column of
each period reaches the period's cave back, no cap rock (the diluent, above the
second back) reports before it caves, and so the run without ``[cave]`` (every
block caved from the start) has the lower HOD (a taller column) and the earlier
dilution entry.
"""

import csv
import shutil
from pathlib import Path

import numpy as np
import pytest

from jaxcave import flow, io, runner
from jaxcave.runner import _report

SPARSE = Path(__file__).parent / "data" / "sparse"
BACKS = (412.0, 420.0, 428.0)  # surveyed cave back of periods 1-3 (m)
FLOOR = 400.0  # bottom face of the drawpoint level (cells centred at 402 m)


def sparse_cave_scenario(tmp_path, cave=True, extra=""):
    """The sparse fixture with a wide schedule, drawbells and (``cave``) a
    ``[cave]`` table of three surveyed backs; returns the scenario path."""
    d = tmp_path / ("cave" if cave else "static")
    shutil.copytree(SPARSE, d)
    (d / "wide.csv").write_text(
        "DPName,30,30,30\nDPA,1500,1500,1500\nDPB,1500,1500,1500\nDPC,1500,1500,1500\n"
    )
    rows = ["Period,Easting,Northing,Cave_Back"]
    for p, z in enumerate(BACKS):
        rows += [
            f"{p + 1},{1002 + 4 * i},{2002 + 4 * j},{z}"
            for i in range(6)
            for j in range(4)
        ]
    (d / "backs.csv").write_text("\n".join(rows) + "\n")
    text = (d / "sparse.toml").read_text()
    text = text.replace("sparse_schedule.csv", "wide.csv")
    text = text.replace("[flow]", "[drawpoints]\ndrawbells = true\n\n[flow]")
    text = text.replace("figures = true", "figures = false")
    text = text.replace("fields = true", "fields = false")
    if cave:
        text += '\n[cave]\nsurfaces = "backs.csv"\nswell = 1.15\n' + extra
    (d / "sc.toml").write_text(text)
    return d / "sc.toml"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("sparse_cave")
    out = {}
    for cave in (True, False):
        sc = runner.load_scenario(sparse_cave_scenario(tmp, cave))
        res = runner.simulate_scenario(runner.build_inputs(sc), progress=False)
        o = runner.write_outputs(res, tmp / f"out_{cave}")
        out[cave] = (res, o)
    return out


def _present():
    return np.asarray(io.read_block_model_csv(SPARSE / "sparse_blocks.csv").present)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def test_blocks_above_the_first_back_stay_in_situ(runs):
    res, _ = runs[True]
    bm = res.inputs.block_model
    present = _present()
    zc = 402.0 + 4.0 * np.arange(8)
    below = zc[None, None, :] < BACKS[0]
    # caved at the start: the present blocks under the first back (the hole at
    # (0, 3, 2) is absent, filled as solid rock, and never caves)
    np.testing.assert_array_equal(np.asarray(bm.granular), present & below)
    assert not bool(bm.cave[0, 3, 2])
    # air above the topography, solid rock between the back and the topography
    assert bool(bm.air[5, 0, 7]) and not bool(bm.cave[5, 0, 5])


def test_the_cave_grows_period_by_period(runs):
    import json

    res, out = runs[True]
    present = _present()
    zc = 402.0 + 4.0 * np.arange(8)
    edges = (-np.inf, *BACKS)
    want = [0] + [
        int((present & (zc > edges[p]) & (zc < edges[p + 1])).sum()) for p in (1, 2)
    ]  # the first period's cells are the start
    cave = json.loads((out / "summary.json").read_text())["cave"]
    assert cave["caved_cells_per_period"] == want == [0, 48, 40]
    assert cave["parcels_conserved"] is True
    # the cave back of every drawpoint is the surveyed one (the plan columns
    # whose cave broke through the topography have none)
    for r in _rows(out / "cave_report.csv"):
        assert float(r["cave_back_elevation_m"]) == BACKS[int(r["period"]) - 1]
    # the draw column of each period reaches its cave back
    summ = _report.drawpoint_summary(
        res.inputs,
        res.states,
        res.history,
        (),
        caved_period=res.cave["caved_periods"],
    )
    back = summ.per_replicate["cave_back_m_by_period"][0]
    np.testing.assert_array_equal(back, np.array(BACKS)[:, None] - FLOOR + 0 * back)
    # the column height (column_t / tonnes per metre) grows with the cave; it is at
    # most the cave back (absent and topography-cut cells of the tributary area
    # make it lower where they lie below the back)
    h = summ.per_replicate["column_height_m_by_period"][0]
    assert np.all(np.diff(h, axis=0) > 0) and np.all(h <= back + 1e-9)
    col = summ.per_replicate["column_t_by_period"][0]
    assert np.all(np.diff(col, axis=0) > 0)
    rows = {r["drawpoint"]: r for r in _rows(out / "drawpoint_summary.csv")}
    for d, name in enumerate(res.inputs.drawpoints.names):
        assert float(rows[name]["cave_back_m"]) == BACKS[-1] - FLOOR
        assert float(rows[name]["column_height_m"]) == pytest.approx(h[-1, d])
        assert float(rows[name]["column_t"]) == pytest.approx(col[-1, d], rel=1e-12)
        t = float(rows[name]["tonnes"])
        assert float(rows[name]["hod_pct"]) == pytest.approx(
            100 * t / col[-1, d], rel=1e-12
        )


def test_hod_and_dilution_entry_follow_the_cave(runs):
    """The cap rock (the diluent, levels 422 m and up) lies above the second
    back: it cannot report before the third period, so the dilution entry comes
    later than in the static run, where it reports in the second; the final
    column (to 428 m) is shorter than the static one (to the topography), so the
    same tonnes are a larger HOD."""
    (cres, cout), (sres, sout) = runs[True], runs[False]
    cap = cres.inputs.material_labels.index("CAP")
    log = flow.extraction_log(flow.replicate(cres.states, 0))
    first_cap = log["period"][log["material"] == cap].min()
    assert first_cap == 2  # the third period: the cap caved before its draw
    slog = flow.extraction_log(flow.replicate(sres.states, 0))
    assert slog["period"][slog["material"] == cap].min() < first_cap
    c = {r["drawpoint"]: r for r in _rows(cout / "drawpoint_summary.csv")}
    s = {r["drawpoint"]: r for r in _rows(sout / "drawpoint_summary.csv")}
    for name in cres.inputs.drawpoints.names:
        ce, se = (
            float(c[name]["dilution_entry_pct"]),
            float(s[name]["dilution_entry_pct"]),
        )
        assert 0 <= se < ce <= 100, name
        assert float(c[name]["hod_pct"]) > float(s[name]["hod_pct"]), name
        assert float(c[name]["column_height_m"]) < float(s[name]["column_height_m"])
        assert float(c[name]["dilution_pct"]) < float(s[name]["dilution_pct"])


def test_dilution_entry_is_of_the_ore_column_of_its_period(runs):
    """[cave] run: the dilution entry divides the tonnes drawn before the first
    cap cell (from the extraction log) by the ore column (the column's non-cap
    tonnes) of the period in which the cap first reported, and
    dilution_entry_column_pct the same tonnes by that period's whole column."""
    res, _ = runs[True]
    summ = _report.drawpoint_summary(
        res.inputs, res.states, res.history, (),
        caved_period=res.cave["caved_periods"],
    )  # fmt: skip
    pr = summ.per_replicate
    cap = res.inputs.material_labels.index("CAP")
    log = flow.extraction_log(flow.replicate(res.states, 0))
    bm = res.inputs.block_model
    tonnes, mat = np.asarray(bm.cell_tonnes), np.asarray(bm.material)
    caved = np.asarray(res.cave["caved_periods"])[0]
    for d in range(len(res.inputs.drawpoints)):
        mine = log["drawpoint"] == d
        is_cap = log["material"][mine] == cap
        assert is_cap.any()
        first = int(np.argmax(is_cap))
        before = log["tonnes"][mine][:first].sum()
        p = int(log["period"][mine][first])
        # the ore column of period p by hand: caved by then, in d's area, not cap
        own = summ.draw_columns.owner == d
        k0 = int(summ.draw_columns.level[d])
        sel = own[:, :, None] & (caved >= 0) & (caved <= p)
        sel[:, :, :k0] = False
        ore = tonnes[sel & (mat != cap)].sum()
        assert pr["ore_t_by_period"][0, p, d] == pytest.approx(ore, rel=1e-12)
        assert pr["dilution_entry_pct"][0, d] == pytest.approx(
            100 * before / ore, rel=1e-12
        )
        assert pr["dilution_entry_column_pct"][0, d] == pytest.approx(
            100 * before / pr["column_t_by_period"][0, p, d], rel=1e-12
        )
        assert pr["dilution_entry_column_pct"][0, d] < pr["dilution_entry_pct"][0, d]
