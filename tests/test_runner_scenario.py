"""Scenario files and the adapter from jaxcave.io records to jaxcave.flow inputs;
the output writers (CSV exactness, VTK layout read back byte by byte)."""

import csv
import re
import shutil
import struct

import numpy as np
import pytest

from jaxcave import io, runner

BUNDLED = runner.bundled_scenario_path().parent


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _minimal(**tables):
    base = {
        "inputs": 'block_model = "{d}/blocks.csv"\ndrawpoints = "{d}/drawpoints.csv"\n'
        'schedule = "{d}/schedule.csv"',
        "block_model": 'material = "Rock"\nd50 = 0.5',
        "flow": "n = 3.0",
        "dilution": 'diluent = ["waste"]',
    }
    base.update(tables)
    return "\n".join(f"[{k}]\n{v}\n" for k, v in base.items() if v is not None)


def test_defaults_and_paths_relative_to_the_scenario_file(tmp_path):
    data = tmp_path / "data"
    shutil.copytree(BUNDLED, data)
    sub = tmp_path / "scenarios"
    sub.mkdir()
    sc = runner.load_scenario(_write(sub, _minimal().format(d="../data")))
    assert sc.block_model == (data / "blocks.csv").resolve()
    assert sc.cave_surface is None and sc.coupling is None
    assert (sc.m, sc.threshold, sc.replicates, sc.seed) == (0.0, 1, 1, 0)
    assert sc.percentiles == (10.0, 50.0, 90.0) and sc.figures and sc.fields
    assert sc.name == "s" and sc.d50_column is None and sc.d50_m == 0.5

    inputs = runner.build_inputs(sc)
    bm = inputs.block_model
    # no cave surface: everything caved; d50 uniform; grades: every numeric column
    # that is not the material, density or a MassFlow property column (MeanDia)
    assert bool(np.all(np.asarray(bm.cave)))
    assert np.all(np.asarray(bm.d50) == 0.5)
    assert inputs.grade_names == ("CU_PCT",)


def test_adapter_against_the_csv_read_independently():
    sc = runner.load_scenario(runner.bundled_scenario_path())
    inputs = runner.build_inputs(sc)
    bm = inputs.block_model
    assert bm.shape == (10, 6, 14) and bm.cell_size == 2.0
    assert inputs.material_labels == ("ore", "waste")
    assert inputs.diluent_ids == (1,)
    # every block row of the CSV, located by its coordinates
    with open(BUNDLED / "blocks.csv") as f:
        rows = list(csv.DictReader(line for line in f if not line.startswith("#")))
    assert len(rows) == 10 * 6 * 14
    mat, dens = np.asarray(bm.material), np.asarray(bm.density)
    d50, cu = np.asarray(bm.d50), np.asarray(bm.attributes["CU_PCT"])
    for r in rows[::37]:
        i = round((float(r["Easting"]) - 1001) / 2)
        j = round((float(r["Northing"]) - 2001) / 2)
        k = round((float(r["Elevation"]) - 501) / 2)
        assert inputs.material_labels[mat[i, j, k]] == r["Rock"]
        assert dens[i, j, k] == pytest.approx(1000 * float(r["SolidsDen"]))
        assert d50[i, j, k] == float(r["MeanDia"])
        assert cu[i, j, k] == float(r["CU_PCT"])
    # cave mask: edge columns (cave back 515 m) caved below 515 m, i.e. k <= 6
    cave = np.asarray(bm.cave)
    assert cave[0, 0, :7].all() and not cave[0, 0, 7:].any() and cave[1].all()
    # drawpoints: DP4 at (1011, 2009, 501) m -> cell (5, 4, 0)
    assert inputs.drawpoints.cells[3] == ((5, 4, 0),)
    assert inputs.schedule.shape == (6, 4)
    assert inputs.schedule[:, 1].tolist() == [180.0] * 6


def test_numeric_material_ids_density_value_and_coupling_table(tmp_path):
    d = tmp_path / "d"
    shutil.copytree(BUNDLED, d)
    text = (d / "blocks.csv").read_text()
    text = (
        text.replace("SolidsDen,", "").replace(",ore,", ",0,").replace(",waste,", ",2,")
    )
    text = re.sub(r"^(\d+\.0,\d+\.0,\d+\.0),2\.[57],", r"\1,", text, flags=re.M)
    (d / "blocks.csv").write_text(text)
    body = _minimal(
        block_model='material = "Rock"\nd50 = "MeanDia"\ndensity_kg_m3 = 2600.0',
        dilution='diluent = ["2"]',
    ).format(d="d")
    sc = runner.load_scenario(_write(tmp_path, body + "\n[coupling]\nstress = true\n"))
    assert sc.coupling == {"stress": True}
    inputs = runner.build_inputs(sc)
    # integer ids are labels: dense ids in label order (no unused id 1 invented)
    assert inputs.material_labels == ("0", "2") and inputs.diluent_ids == (1,)
    assert np.all(np.asarray(inputs.block_model.density) == 2600.0)

    no_density = _minimal(
        block_model='material = "Rock"\nd50 = "MeanDia"', dilution='diluent = ["2"]'
    ).format(d="d")
    with pytest.raises(runner.ScenarioError, match="density_kg_m3.*no density"):
        runner.build_inputs(runner.load_scenario(_write(tmp_path, no_density)))


@pytest.mark.parametrize(
    "tables, match",
    [
        (
            {"flow": "n = 3.0\nm = true"},
            r"field 'flow.m': value True: expected a number",
        ),
        ({"flow": "n = 3.0\nthreshold = 19"}, r"'flow.threshold': value 19"),
        ({"run": "percentiles = [10, 150]"}, r"'run.percentiles'.*0\.\.100"),
        ({"run": "seed = -1"}, r"'run.seed': value -1"),
        ({"outputs": 'figures = "yes"'}, r"'outputs.figures': value 'yes'"),
        ({"dilution": "diluent = []"}, r"'dilution.diluent'.*at least one"),
        ({"block_model": 'material = "Rock"\nd50 = -0.1'}, r"'block_model.d50'"),
        ({"extras": "a = 1"}, r"field 'extras': unknown table"),
        ({"block_model": 'material = "Rock"\nd50 = "Rock"'}, r"d50 column holds text"),
        (
            {"block_model": 'material = "Rock"\nd50 = 0.5\ngrades = ["Au"]'},
            r"'block_model.grades': value 'Au': no such column",
        ),
    ],
)
def test_bad_fields_name_file_field_and_value(tmp_path, tables, match):
    shutil.copytree(BUNDLED, tmp_path / "d")
    p = _write(tmp_path, _minimal(**tables).format(d="d"))
    with pytest.raises(runner.ScenarioError, match=match) as e:
        runner.build_inputs(runner.load_scenario(p))
    assert "\n" not in str(e.value) and str(e.value).startswith(str(p))


def test_write_csv_reads_back_exactly(tmp_path):
    x = np.array([0.1 + 0.2, 1 / 3, np.nan, 64.80000000000001, -0.0])
    flags = [True, False, True, True, False]
    cols = {"name": list("abcde"), "x": x, "flag": flags}
    p = io.write_csv(tmp_path / "t.csv", cols, significant=None)
    with open(p, newline="") as f:
        rows = list(csv.DictReader(f))
    back = [float("nan") if r["x"] == "" else float(r["x"]) for r in rows]
    np.testing.assert_array_equal(back, x)  # bit-exact, NaN as an empty cell
    assert [r["flag"] for r in rows] == ["1", "0", "1", "1", "0"]
    # the default: 15 significant digits, float noise gone, within 5e-15 relative
    p = io.write_csv(tmp_path / "r.csv", cols)
    with open(p, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [r["x"] for r in rows] == ["0.3", "0.333333333333333", "", "64.8", "-0"]
    back = np.array([float("nan") if r["x"] == "" else float(r["x"]) for r in rows])
    np.testing.assert_allclose(back, x, rtol=5e-15, equal_nan=True)
    with pytest.raises(ValueError, match="unequal length"):
        io.write_csv(tmp_path / "u.csv", {"a": [1], "b": [1, 2]})


def test_vti_layout_x_fastest_and_corner_origin(tmp_path):
    pytest.importorskip("pyevtk")
    a = np.arange(2 * 3 * 4, dtype=np.float64).reshape(2, 3, 4)
    p = io.write_vti(tmp_path / "f", {"a": a, "m": a > 5}, origin_m=(10, 20, 30),
                     cell_size_m=2.0)  # fmt: skip
    raw = p.read_bytes()
    head = raw[: raw.index(b"<AppendedData")].decode()
    # VTK ImageData: the origin is the grid's corner (half a cell below the first
    # centroid), extents count points, and data run x fastest (VTK file format)
    assert 'WholeExtent="0 2 0 3 0 4"' in head
    assert re.search(r'Origin="9(\.0)? 19(\.0)? 29(\.0)? ?"', head)
    data = raw[raw.index(b"_", raw.index(b"<AppendedData")) + 1 :]
    (nbytes,) = struct.unpack("<Q", data[:8])
    assert nbytes == a.size * 8
    first = struct.unpack("<3d", data[8:32])
    assert first == (a[0, 0, 0], a[1, 0, 0], a[0, 1, 0])
    back = io.read_vti(p)
    assert back["origin_m"] == (10.0, 20.0, 30.0) and back["shape"] == (2, 3, 4)
    np.testing.assert_array_equal(back["cell_data"]["a"], a)
    np.testing.assert_array_equal(back["cell_data"]["m"], (a > 5).astype(np.uint8))
