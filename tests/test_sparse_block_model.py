"""Sparse block models: a MassFlow-style export with sub-blocks and -99 assays
(``tests/data/sparse``) read, aggregated and run end to end with ``jaxcave run``;
the numbers checked against an aggregation of the CSV rows written here with the
``csv`` module; the absent-block rules, turned models, drawpoint levels and the
malformed-input corpus."""

import csv
import json
import math
from pathlib import Path

import numpy as np
import pytest

from jaxcave import _cli, io, runner

SPARSE = Path(__file__).parent / "data" / "sparse"
H = 4.0
ORIGIN = (1002.0, 2002.0, 402.0)


def _rows():
    with open(SPARSE / "sparse_blocks.csv", newline="") as f:
        return list(csv.DictReader(f))


def _cell_of(r):
    """The 4 m parent cell of a row: the floor of its lower corner over 4 m."""
    return tuple(
        int(math.floor((float(r[c]) - float(r[s]) / 2 - (o - H / 2)) / H + 1e-9))
        for c, s, o in zip(
            ("Easting", "Northing", "Elevation"),
            ("XINC", "YINC", "ZINC"),
            ORIGIN,
            strict=True,
        )
    )


def _independent_cells():
    """Per parent cell, from the CSV rows: tonnes, and per grade the known tonnes
    and grade x tonnes (-99 and empty are unknown)."""
    cells = {}
    for r in _rows():
        v = float(r["XINC"]) * float(r["YINC"]) * float(r["ZINC"])
        t = v * float(r["SolidsDen"])  # t
        c = cells.setdefault(_cell_of(r), {"t": 0.0, "rows": 0, "by_rock": {}})
        c["t"] += t
        c["rows"] += 1
        c["by_rock"][r["Rock"]] = c["by_rock"].get(r["Rock"], 0.0) + t
        for g in ("CU_PCT", "AU_GT"):
            known = r[g] not in ("", "-99", "-999")
            c.setdefault(g, [0.0, 0.0])
            if known:
                c[g][0] += t
                c[g][1] += t * float(r[g])
    return cells


def test_reader_aggregates_sub_blocks_and_keeps_absent_blocks():
    bm = io.read_block_model_csv(SPARSE / "sparse_blocks.csv")
    cells = _independent_cells()
    assert bm.shape == (6, 4, 8) and bm.cell_size_m == H
    assert bm.origin_m == ORIGIN
    assert bm.n_rows == 182 and bm.n_subblocked == 1
    assert int(bm.present.sum()) == len(cells) == 175 and bm.n_absent == 17
    assert dict(bm.missing) == {"CU_PCT": 4, "AU_GT": 2}
    dens = bm.attributes["density_kg_m3"]
    rock = np.asarray(list(bm.codes["Rock"]))
    for ijk, c in cells.items():
        assert bm.present[ijk]
        # tonnes kept: density x the whole cell's volume = the rows' tonnes
        assert dens[ijk] * H**3 / 1000.0 == pytest.approx(c["t"], rel=1e-12)
        by_rock = c["by_rock"]
        assert rock[bm.attributes["Rock"][ijk]] == max(by_rock, key=by_rock.get)
        for g in ("CU_PCT", "AU_GT"):
            kt, gt = c[g]
            if kt == 0:
                assert np.isnan(bm.attributes[g][ijk]), (g, ijk)
            else:
                assert bm.attributes[g][ijk] == pytest.approx(gt / kt, rel=1e-12)
    # the sub-blocked cell: 7 of its 8 sub-blocks have a CU assay
    assert cells[(2, 1, 6)]["rows"] == 8
    assert bm.coverage[2, 1, 6] == pytest.approx(1.0)
    assert bm.coverage[1, 2, 7] == pytest.approx(0.5)  # half a cell at the surface
    assert not bm.present[5, 0, 7] and not bm.present[0, 3, 2]
    assert np.isnan(bm.attributes["CU_PCT"][0, 3, 2])
    assert bm.attributes["Rock"][0, 3, 2] == -1


def test_rules_fill_absent_blocks():
    sc = runner.load_scenario(SPARSE / "sparse.toml")
    inp = runner.build_inputs(sc)
    bm = inp.block_model
    air, cave = np.asarray(bm.air), np.asarray(bm.cave)
    assert air[5, 0, 7] and air[4, 3, 6] and not air[4, 3, 5]  # above the top
    assert not cave[0, 3, 2] and not air[0, 3, 2]  # a hole below: solid rock
    assert inp.sparse.counts["absent_above"] == 16
    assert inp.sparse.counts["absent_below"] == 1
    assert inp.sparse.counts["partly_covered_cells"] == 1
    # in-situ tonnes of the flowable cells = the rows' tonnes
    total = sum(c["t"] for c in _independent_cells().values())
    gran = np.asarray(bm.granular)
    assert float(np.asarray(bm.cell_tonnes)[gran].sum()) == pytest.approx(
        total, rel=1e-12
    )
    assert set(inp.grade_gaps) == {"CU_PCT", "AU_GT"}

    import dataclasses

    ore = dataclasses.replace(sc, absent_below="ORE")
    inp2 = runner.build_inputs(ore)
    ore_id = inp2.material_labels.index("ORE")
    assert int(inp2.block_model.material[0, 3, 2]) == ore_id
    assert bool(inp2.block_model.granular[0, 3, 2])
    assert float(inp2.block_model.density[0, 3, 2]) == pytest.approx(2700.0)
    up = runner.build_inputs(dataclasses.replace(sc, absent_below="air"))
    assert bool(up.block_model.air[0, 3, 2])


@pytest.fixture(scope="module")
def sparse_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("sparse") / "out"
    code = _cli.main(["run", str(SPARSE / "sparse.toml"), "--out", str(out)])
    assert code == 0
    return out


def test_sparse_export_runs_end_to_end(sparse_run):
    out = sparse_run
    for f in ("drawpoint_report.csv", "drawpoint_summary.csv", "summary.json",
              "fields/blocks.nc", "figures/hod_map.png",
              "figures/dilution_entry_map.png", "figures/grade_tonnage.png",
              "figures/drawn_vs_scheduled.png"):  # fmt: skip
        assert (out / f).is_file(), f
    s = json.loads((out / "summary.json").read_text())
    assert s["block_model_read"]["missing_values"] == {"CU_PCT": 4, "AU_GT": 2}
    assert any("sparse block model: 17 of the 192 cells" in n for n in s["notes"])


def test_grades_leave_missing_assays_out(sparse_run):
    """The summary's grades = the tonnage-weighted grades of the cells drawn (from
    an independent run of the same key's extraction log and the CSV rows), with
    unknown assays left out and their tonnes counted."""
    from jaxcave import flow

    sc = runner.load_scenario(SPARSE / "sparse.toml")
    res = runner.simulate_scenario(runner.build_inputs(sc), progress=False)

    log = flow.extraction_log(flow.replicate(res.states, 0))
    cells = _independent_cells()
    with open(sparse_run / "drawpoint_summary.csv", newline="") as f:
        rows = {r["drawpoint"]: r for r in csv.DictReader(f)}
    ny, nz = 4, 8
    for d, name in enumerate(res.inputs.drawpoints.names):
        sel = log["drawpoint"] == d
        assert float(rows[name]["tonnes"]) == pytest.approx(
            log["tonnes"][sel].sum(), rel=1e-12
        )
        for g in ("CU_PCT", "AU_GT"):
            num = den = unknown = 0.0
            for m, t in zip(log["marker"][sel], log["tonnes"][sel], strict=True):
                i, rem = divmod(int(m), ny * nz)
                c = cells[(i, *divmod(rem, nz))]
                kt, gt = c[g]
                frac = kt / c["t"]  # the cell's known share of its tonnes
                den += t * frac
                num += t * frac * (gt / kt if kt else 0.0)
                unknown += t * (1 - frac)
            assert float(rows[name][g]) == pytest.approx(num / den, rel=1e-10)
            assert float(rows[name][f"{g}_unknown_t"]) == pytest.approx(
                unknown, rel=1e-9, abs=1e-6
            )


def test_netcdf_fields_of_a_sparse_run(sparse_run, tmp_path):
    xr = pytest.importorskip("xarray")
    ds = xr.open_dataset(sparse_run / "fields" / "blocks.nc")
    assert "CU_PCT" in ds and ds["CU_PCT"].attrs.get("long_name")
    # NaN where the block is absent or its assay missing
    cu = ds["CU_PCT"].transpose("easting", "northing", "elevation").values
    assert np.isnan(cu[0, 3, 2]) and np.isnan(cu[5, 0, 7])
    for name in ds.data_vars:
        assert ds[name].attrs.get("long_name"), name
    mat = ds["material"].attrs
    assert mat["flag_meanings"] == "CAP ORE"
    np.testing.assert_array_equal(mat["flag_values"], [0, 1])
    assert ds["CU_PCT"].attrs["units"] == "percent"
    ds.close()
    from test_io_netcdf import cf_check_errors

    assert cf_check_errors(sparse_run / "fields" / "blocks.nc", tmp_path) == {}


def _write(path, text):
    path.write_text(text)
    return path


def test_turned_model_reads_in_its_own_frame(tmp_path):
    """A model whose y axis has bearing 30 deg: world coordinates of a regular
    local grid turned by 30 deg read back to the local grid, and a drawpoint in
    world coordinates lands in the right cell."""
    b = 30.0
    t = np.deg2rad(b)
    lines = ["Easting,Northing,Elevation,Cu"]
    local = {}
    for i in range(3):
        for j in range(2):
            for k in range(2):
                u, v, z = 100.0 + 2 * i, 50.0 + 2 * j, 10.0 + 2 * k
                # inverse of to_model_frame: world = R(-b) (u, v)
                e = u * np.cos(t) + v * np.sin(t)
                n = -u * np.sin(t) + v * np.cos(t)
                lines.append(f"{float(e)!r},{float(n)!r},{z},{i + 10 * j + 100 * k}")
                local[(i, j, k)] = (e, n, z)
    p = _write(tmp_path / "bm.csv", "\n".join(lines) + "\n")
    with pytest.raises(io.InputError, match="unequal spacing|off the grid"):
        io.read_block_model_csv(p)  # not a grid in world axes
    bm = io.read_block_model_csv(p, bearing_deg=b)
    assert bm.shape == (3, 2, 2) and bm.cell_size_m == pytest.approx(2.0)
    assert bm.origin_m == pytest.approx((100.0, 50.0, 10.0))
    for ijk, (e, n, z) in local.items():
        assert bm.attributes["Cu"][ijk] == ijk[0] + 10 * ijk[1] + 100 * ijk[2]
        assert tuple(bm.cell_index(e, n, z)) == ijk


def test_drawpoints_on_two_levels_are_stated(tmp_path):
    import shutil

    d = tmp_path / "sc"
    shutil.copytree(SPARSE, d)
    _write(
        d / "sparse_drawpoints.csv",
        "DPName,Easting,Northing,Elevation\nDPA,1006,2006,402\n"
        "DPB,1018,2006,402\nDPC,1010,2014,410\n",
    )
    inp = runner.build_inputs(runner.load_scenario(d / "sparse.toml"))
    notes = runner._report.input_notes(inp)
    assert any(
        "drawpoints on 2 levels (402 m: DPA, DPB; 410 m: DPC)" in n for n in notes
    )


# malformed sub-block files: (rows after the header, line, column, value, problem)
HEADER = "Easting,Northing,Elevation,XINC,YINC,ZINC,SolidsDen,Cu\n"
BROKEN = [
    (
        "2,2,2,4,4,4,2.7,1\n4,1,1,2,2,2,2.7,1\n",
        3, "Easting", "4", "crosses a flow cell boundary",
    ),
    (
        "2,2,2,4,4,4,2.7,1\n1,1,1,2,2,2,2.7,1\n",
        3, "Easting/Northing/Elevation", "1, 1, 1", "overlapping sub-blocks",
    ),
    ("2,2,2,4,4,0,2.7,1\n", 2, "ZINC", "0", "block size must be > 0"),
    ("2,2,2,4,4,2,2.7,1\n", 1, "ZINC", "2 m", "not cubic"),
    ("2,2,2,4,4,4,2.7,inf\n", 2, "Cu", "inf", "finite"),
    ("2,2,2,4,4,4,2.7,high\n6,2,2,4,4,4,2.7,1\n6,6,2,4,4,4,2.7,1\n",
     2, "Cu", "high", "not a number"),
]  # fmt: skip


@pytest.mark.parametrize("body, line, column, value, problem", BROKEN)
def test_malformed_sub_block_files(tmp_path, body, line, column, value, problem):
    p = _write(tmp_path / "bm.csv", HEADER + body)
    with pytest.raises(io.InputError, match=problem) as e:
        io.read_block_model_csv(p)
    err = e.value
    assert (err.line, err.column, err.value) == (line, column, value)
    assert str(err).startswith(f"{p}:{line}:") and "\n" not in str(err)


def test_one_size_column_is_refused(tmp_path):
    p = _write(tmp_path / "bm.csv", "X,Y,Z,XINC,Cu\n0,0,0,2,1\n2,0,0,2,1\n")
    with pytest.raises(io.InputError, match="not for size_y, size_z") as e:
        io.read_block_model_csv(p)
    assert e.value.line == 1 and e.value.column == "XINC"


def test_missing_values_are_configurable(tmp_path):
    p = _write(tmp_path / "bm.csv", "X,Y,Z,Cu\n0,0,0,-99\n2,0,0,\n4,0,0,nan\n6,0,0,1\n")
    bm = io.read_block_model_csv(p)
    assert dict(bm.missing) == {"Cu": 3}
    np.testing.assert_array_equal(np.isnan(bm.attributes["Cu"][:, 0, 0]),
                                  [True, True, True, False])  # fmt: skip
    bm = io.read_block_model_csv(p, missing_values=())
    assert bm.attributes["Cu"][0, 0, 0] == -99.0 and dict(bm.missing) == {"Cu": 2}


@pytest.mark.parametrize(
    "key, value, problem",
    [
        ("absent_below", '"granite"', "expected 'air', 'rock' or a material"),
        ("absent_above", "true", "expected 'air', 'rock' or a material label"),
        ("missing_values", '"-99"', "expected a list of finite numbers"),
        ("bearing_deg", '"north"', "expected a number"),
    ],
)
def test_scenario_rule_errors(tmp_path, key, value, problem):
    import shutil

    d = tmp_path / "sc"
    shutil.copytree(SPARSE, d)
    toml = (
        (d / "sparse.toml")
        .read_text()
        .replace('material = "Rock"', f'material = "Rock"\n{key} = {value}')
    )
    _write(d / "sparse.toml", toml)
    with pytest.raises(ValueError, match=problem) as e:
        runner.build_inputs(runner.load_scenario(d / "sparse.toml"))
    assert f"block_model.{key}" in str(e.value) and "\n" not in str(e.value)


@pytest.mark.slow  # a second run (about 30 s on 2 cores); the reader is tested above
def test_turned_export_runs_like_the_unturned_one(sparse_run, tmp_path):
    """The sparse fixture with every coordinate turned to a bearing of 30 deg (the
    model's axes no longer Easting/Northing) gives the same report with the same key:
    the model is the same in its own frame."""
    import shutil

    b = np.deg2rad(30.0)

    def world(u, v):  # inverse of BlockModelTable.to_model_frame
        return u * np.cos(b) + v * np.sin(b), -u * np.sin(b) + v * np.cos(b)

    d = tmp_path / "sc"
    shutil.copytree(SPARSE, d)
    for name in ("sparse_blocks.csv", "sparse_drawpoints.csv"):
        with open(SPARSE / name, newline="") as f:
            rows = list(csv.reader(f))
        c = 1 if name == "sparse_drawpoints.csv" else 0  # the Easting column
        for r in rows[1:]:
            e, n = world(float(r[c]), float(r[c + 1]))
            r[c], r[c + 1] = repr(float(e)), repr(float(n))
        with open(d / name, "w", newline="") as f:
            csv.writer(f).writerows(rows)
    toml = (d / "sparse.toml").read_text()
    (d / "sparse.toml").write_text(
        toml.replace('material = "Rock"', 'material = "Rock"\nbearing_deg = 30.0')
    )
    out = tmp_path / "out"
    assert _cli.main(["run", str(d / "sparse.toml"), "--out", str(out), "-q"]) == 0
    with open(sparse_run / "drawpoint_report.csv", newline="") as f:
        ref = list(csv.DictReader(f))
    with open(out / "drawpoint_report.csv", newline="") as f:
        got = list(csv.DictReader(f))
    assert len(got) == len(ref)
    for a, r in zip(got, ref, strict=True):
        for k, v in r.items():
            if v == "" or k in ("period", "drawpoint"):
                assert a[k] == v, k
            else:
                assert float(a[k]) == pytest.approx(float(v), rel=1e-9, abs=1e-9), k
    s = json.loads((out / "summary.json").read_text())
    assert any("bearing 30 deg" in n for n in s["notes"])


def test_column_width_is_refused_and_tributary_radius_must_be_positive(tmp_path):
    # the draw column is the tributary area now (runner._draw_column), so the
    # old square column's width is refused with a pointer to the edge rule
    import shutil

    d = tmp_path / "sc"
    shutil.copytree(SPARSE, d)
    toml = (d / "sparse.toml").read_text()
    (d / "sparse.toml").write_text(
        toml.replace('diluent = ["CAP"]', 'diluent = ["CAP"]\ncolumn_width_m = 12')
    )
    with pytest.raises(ValueError, match=r"'dilution.column_width_m'.*no longer") as e:
        runner.load_scenario(d / "sparse.toml")
    assert str(e.value).startswith(str(d / "sparse.toml"))
    assert "tributary_radius_m" in str(e.value) and "\n" not in str(e.value)
    (d / "sparse.toml").write_text(toml + "\n[drawpoints]\ntributary_radius_m = -4\n")
    with pytest.raises(ValueError, match=r"'drawpoints.tributary_radius_m'.*> 0") as e:
        runner.load_scenario(d / "sparse.toml")
    assert "-4" in str(e.value)
