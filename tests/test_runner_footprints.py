"""Drawpoint footprints and drawbells of the scenario's ``[drawpoints]`` table: cell
sets worked out by hand on the bundled grid, the nearest-drawpoint split of a bell
(ties included), conservation of a run with footprints, every error (one line,
exit 2); and the cave DXF keys of ``[inputs]``."""

import csv
import hashlib
import json
import shutil

import jax
import numpy as np
import pytest

from jaxcave import _cli, flow, io, runner

BUNDLED = runner.bundled_scenario_path().parent
# The bundled grid: 10 x 6 x 14 cells of 2 m, centroid of cell (0, 0, 0) at
# (1001, 2001, 501); so cell i has its centroid at Easting 1001 + 2 i, cell j at
# Northing 2001 + 2 j. Drawpoints (file order): DP1 (1005, 2005) in cell (2, 2, 0),
# DP2 (1011, 2005) in (5, 2, 0), DP3 (1017, 2005) in (8, 2, 0): drawbell DB1;
# DP4 (1011, 2009) in (5, 4, 0): drawbell DB2.
DPS = [
    ("DP1", 1005.0, 2005.0, "DB1"),
    ("DP2", 1011.0, 2005.0, "DB1"),
    ("DP3", 1017.0, 2005.0, "DB1"),
    ("DP4", 1011.0, 2009.0, "DB2"),
]


def _scenario(tmp_path, drawpoints_table="", dps=DPS, bells=True, cave=None):
    d = tmp_path / "sc"
    if not d.exists():
        shutil.copytree(BUNDLED, d)
    with open(d / "dps.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["DPName", "Easting", "Northing", "Elevation"] + ["DBID"] * bells)
        for name, e, n, bell in dps:
            w.writerow([name, e, n, 501.0] + [bell] * bells)
    text = (d / "demo.toml").read_text().replace("drawpoints.csv", "dps.csv")
    text = text.replace('cave_surface = "cave_back.csv"', "")
    if cave is not None:
        (d / "cave.csv").write_text(cave)
        text = text.replace("[inputs]", '[inputs]\ncave_surface = "cave.csv"')
    text = (
        text.replace("figures = true", "figures = false")
        .replace("fields = true", "fields = false")
        .replace("replicates = 4", "replicates = 1")
    )
    p = d / "fp.toml"
    p.write_text(text + "\n[drawpoints]\n" + drawpoints_table)
    return p


def _cells(tmp_path, table, **kw):
    inputs = runner.build_inputs(runner.load_scenario(_scenario(tmp_path, table, **kw)))
    return {
        n: sorted(fp)
        for n, fp in zip(inputs.drawpoints.names, inputs.drawpoints.cells, strict=True)
    }, inputs


def _row(j, *iis):
    return sorted((i, j, 0) for i in iis)


def test_default_is_one_cell_per_drawpoint(tmp_path):
    cells, _ = _cells(tmp_path, "")
    assert cells == {
        "DP1": [(2, 2, 0)], "DP2": [(5, 2, 0)], "DP3": [(8, 2, 0)], "DP4": [(5, 4, 0)]
    }  # fmt: skip


def test_rectangle_footprints_by_hand(tmp_path):
    # 4 x 2 m around DP1 (1005, 2005): Easting [1003, 1007] holds the centroids
    # 1003, 1005, 1007 (edges included): i = 1, 2, 3; Northing [2004, 2006]: 2005,
    # j = 2. Likewise DP2: i = 4..6, DP3: i = 7..9, DP4: i = 4..6 on j = 4.
    cells, inputs = _cells(tmp_path, "footprint_m = [4.0, 2.0]")
    assert cells == {
        "DP1": _row(2, 1, 2, 3),
        "DP2": _row(2, 4, 5, 6),
        "DP3": _row(2, 7, 8, 9),
        "DP4": _row(4, 4, 5, 6),
    }
    # the cell containing the drawpoint comes first (the flow's reference cell)
    assert inputs.drawpoints.cells[1][0] == (5, 2, 0)
    # narrower than a cell: only the cell containing it
    cells, _ = _cells(tmp_path, "footprint_m = [0.5, 0.5]")
    assert cells["DP1"] == [(2, 2, 0)]
    # [3, 4] m: Easting [1003.5, 1006.5] -> 1005 only; Northing [2003, 2007] ->
    # 2003, 2005, 2007 (j = 1..3). DP4 moved to (1001, 2009): i = 0, j = 3..5.
    dps = [*DPS[:3], ("DP4", 1001.0, 2009.0, "DB2")]
    cells, _ = _cells(tmp_path, "footprint_m = [3.0, 4.0]", dps=dps)
    assert cells["DP1"] == [(2, 1, 0), (2, 2, 0), (2, 3, 0)]
    assert cells["DP4"] == [(0, 3, 0), (0, 4, 0), (0, 5, 0)]


def test_drawbell_split_to_the_nearest_drawpoint_with_ties_to_the_first(tmp_path):
    # DB1 without footprint_m: the box of DP1..DP3 is Easting [1005, 1017] on
    # Northing 2005: i = 2..8, j = 2. Nearest in plan: i = 3 (1007): DP1 at 2 m,
    # DP2 at 4 m -> DP1; i = 4 (1009) -> DP2; i = 6 (1013) -> DP2; i = 7 -> DP3.
    # DB2 has one drawpoint: its own cell.
    cells, _ = _cells(tmp_path, "drawbells = true")
    assert cells == {
        "DP1": _row(2, 2, 3),
        "DP2": _row(2, 4, 5, 6),
        "DP3": _row(2, 7, 8),
        "DP4": [(5, 4, 0)],
    }
    # DP2 moved to 1009 (cell 4): 1007 is 2 m from DP1 and DP2 -> DP1 (first in
    # file order); 1013 is 4 m from DP2 and DP3 -> DP2. Widened by footprint_m / 2
    # = (1, 1) m: Easting [1004, 1018] (still i = 2..8), Northing [2004, 2006].
    dps = [DPS[0], ("DP2", 1009.0, 2005.0, "DB1"), DPS[2], ("DP4", 1011.0, 2009.0, "")]
    cells, _ = _cells(tmp_path, "drawbells = true\nfootprint_m = [2.0, 2.0]", dps=dps)
    assert cells["DP1"] == _row(2, 2, 3)
    assert cells["DP2"] == _row(2, 4, 5, 6)
    assert cells["DP3"] == _row(2, 7, 8)
    # DP4 has no bell id: its own 2 x 2 m footprint, the cell containing it
    assert cells["DP4"] == [(5, 4, 0)]
    # a wider box: footprint 4 x 2 m -> Easting [1003, 1019] (i = 1..9), Northing
    # [2004, 2006] (j = 2); i = 1 goes to DP1, i = 9 to DP3; DP4 (bell DB2 alone):
    # the box of its one point widened by (2, 1) m: i = 4..6 on j = 4
    cells, _ = _cells(tmp_path, "drawbells = true\nfootprint_m = [4.0, 2.0]")
    assert cells == {
        "DP1": _row(2, 1, 2, 3),
        "DP2": _row(2, 4, 5, 6),
        "DP3": _row(2, 7, 8, 9),
        "DP4": _row(4, 4, 5, 6),
    }


def test_run_with_drawbells_conserves_tonnes_and_records_footprints(tmp_path):
    jax.config.update("jax_enable_x64", True)
    path = _scenario(tmp_path, "drawbells = true\nfootprint_m = [2.0, 2.0]")
    path.write_text(path.read_text().replace("figures = false", "figures = true"))
    out = tmp_path / "out"
    assert _cli.main(["run", str(path), "--out", str(out), "--no-progress"]) == 0
    with open(out / runner.REPORT, newline="") as f:
        rows = list(csv.DictReader(f))
    inputs = runner.build_inputs(runner.load_scenario(path))
    st, _ = flow.simulate(
        inputs.block_model, inputs.drawpoints, inputs.schedule, inputs.params,
        key=jax.random.key(0), progress=False,
    )  # fmt: skip
    log = flow.extraction_log(st)
    for d, name in enumerate(inputs.drawpoints.names):
        mine = [r for r in rows if r["drawpoint"] == name]
        rep = sum(float(r["tonnes"]) for r in mine)
        # report tonnes = the extraction log (cell by cell) of the same run
        sim = float(log["tonnes"][log["drawpoint"] == d].sum())
        assert rep == pytest.approx(sim, rel=1e-12)
        # drawn + still owed = scheduled
        sched = float(inputs.schedule[:, d].sum())
        assert rep + float(mine[-1]["owed_t"]) == pytest.approx(sched, rel=1e-12)
    s = json.loads((out / runner.SUMMARY).read_text())
    assert s["footprints"]["drawbells"] is True
    assert s["footprints"]["footprint_m"] == [2.0, 2.0]
    assert s["footprints"]["cells"]["DP2"] == [[5, 2, 0], [4, 2, 0], [6, 2, 0]]
    png = (out / "figures" / "drawpoint_layout.png").read_bytes()
    assert png[:4] == b"\x89PNG" and len(png) > 5000


CAVE_HOLE = "Easting,Northing,Cave_Back\n" + "".join(
    f"{1001 + 2 * i}.0,{2001 + 2 * j}.0,{500.0 if (i, j) == (1, 2) else 600.0}\n"
    for i in range(10)
    for j in range(6)
)


@pytest.mark.parametrize(
    "table, kw, match",
    [
        # DP1 and DP2 8 m wide: i = 0..4 and 3..7 share (3, 2, 0)
        ("footprint_m = [8.0, 2.0]", {},
         r"drawpoint 'DP2': cell \(3, 2, 0\) already belongs to drawpoint 'DP1'"),
        # DP1 moved to the west edge (1001): 6 m reaches the centroid 999, i = -1
        ("footprint_m = [6.0, 0.0]", {"dps": [("DP1", 1001.0, 2005.0, ""), *DPS[1:]]},
         r"drawpoint 'DP1': cell \(-1, 2, 0\) is outside the grid"),
        # a cave surface below level 0 at column (1, 2): that cell is solid rock
        ("footprint_m = [4.0, 2.0]", {"cave": CAVE_HOLE},
         r"drawpoint 'DP1': cell \(1, 2, 0\) is in solid rock"),
        ("drawbells = true", {"bells": False},
         r"dps.csv: field 'drawbell': .*no drawbell ids"),
        ("footprint_m = [4.0]", {}, r"field 'drawpoints.footprint_m'.*\[wx, wy\]"),
        ("footprint_m = [-1.0, 2.0]", {}, r"field 'drawpoints.footprint_m'"),
        ("drawbells = 1", {}, r"field 'drawpoints.drawbells'.*true or false"),
        ("footprint = [2.0, 2.0]", {}, r"field 'drawpoints.footprint': unknown key"),
    ],
)  # fmt: skip
def test_bad_footprints_are_one_line_errors_exit_2(tmp_path, capsys, table, kw, match):
    path = _scenario(tmp_path, table, **kw)
    with pytest.raises(ValueError, match=match):
        runner.build_inputs(runner.load_scenario(path))
    assert _cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "Traceback" not in err


def test_drawbell_on_two_levels_is_an_error(tmp_path):
    path = _scenario(tmp_path, "drawbells = true")
    text = (
        (path.parent / "dps.csv")
        .read_text()
        .replace("1017.0,2005.0,501.0", "1017.0,2005.0,503.0")
    )
    (path.parent / "dps.csv").write_text(text)  # fmt: skip
    with pytest.raises(ValueError, match=r"drawbell 'DB1' \(DP1, DP2, DP3\) lie on"):
        runner.build_inputs(runner.load_scenario(path))


def test_cave_dxf_keys(tmp_path, monkeypatch):
    path = _scenario(tmp_path, "")
    (path.parent / "cave.dxf").write_text("0\nEOF\n")
    base = path.read_text()
    both = base.replace("[inputs]", '[inputs]\ncave_dxf = "cave.dxf"\n'
                        'cave_surface = "cave_back.csv"')  # fmt: skip
    path.write_text(both)
    with pytest.raises(ValueError, match="either inputs.cave_surface or inputs.cave"):
        runner.load_scenario(path)
    path.write_text(base.replace("[inputs]", '[inputs]\ncave_dxf_layers = ["A"]'))
    with pytest.raises(ValueError, match="cave_dxf_layers.*needs inputs.cave_dxf"):
        runner.load_scenario(path)
    path.write_text(
        base.replace("[inputs]", '[inputs]\ncave_dxf = "cave.dxf"\n'
                     'cave_dxf_layers = ["CAVE_BACK"]')
    )  # fmt: skip
    sc = runner.load_scenario(path)
    assert sc.input_files()["cave_dxf"] == (path.parent / "cave.dxf").resolve()
    assert sc.cave_dxf_layers == ("CAVE_BACK",)
    # the wiring: the reader gets the file, the grid and the layers; its mask is
    # the model's cave (here a stand-in that caves the lowest 5 levels)
    calls = []

    def fake(p, table, *, layers=None):
        calls.append((p, layers))
        mask = np.zeros(table.shape, bool)
        mask[:, :, :5] = True
        return mask

    monkeypatch.setattr(io, "read_cave_dxf", fake)
    inputs = runner.build_inputs(sc)
    assert calls == [(sc.cave_dxf, ["CAVE_BACK"])]
    assert np.asarray(inputs.block_model.cave)[:, :, :5].all()
    assert not np.asarray(inputs.block_model.cave)[:, :, 5:].any()


def test_cave_dxf_with_the_io_reader(tmp_path):
    """A flat cave back in a DXF read through the scenario gives the mask worked out
    by hand; the run hashes the DXF."""
    import ezdxf

    doc = ezdxf.new()
    msp = doc.modelspace()
    # a flat cave back at 510 m over the whole plan (3DFACE, two triangles)
    x0, x1, y0, y1 = 999.0, 1021.0, 1999.0, 2013.0
    msp.add_3dface([(x0, y0, 510), (x1, y0, 510), (x1, y1, 510), (x0, y1, 510)])
    path = _scenario(tmp_path, "")
    doc.saveas(path.parent / "cave.dxf")
    path.write_text(
        path.read_text().replace("[inputs]", '[inputs]\ncave_dxf = "cave.dxf"')
    )
    sc = runner.load_scenario(path)
    inputs = runner.build_inputs(sc)
    # by hand: caved where the centroid (501 + 2 k m) lies below 510 m: k = 0..4
    expect = np.zeros(inputs.block_model.shape, bool)
    expect[:, :, :5] = True
    np.testing.assert_array_equal(np.asarray(inputs.block_model.cave), expect)
    out = tmp_path / "out"
    assert _cli.main(["run", str(path), "--out", str(out), "--no-progress"]) == 0
    s = json.loads((out / runner.SUMMARY).read_text())
    digest = hashlib.sha256((path.parent / "cave.dxf").read_bytes()).hexdigest()
    assert s["inputs"]["cave_dxf"]["sha256"] == digest
