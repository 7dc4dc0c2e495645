"""Decimal commas: read in semicolon files (and by ``decimal=","``), refused in
comma files; a European export of the demo runs to the same tonnes and metal."""

import re

import numpy as np
import pytest

from jaxcave import io, runner
from jaxcave.io import InputError
from jaxcave.io._table import read_csv


def _european(path, delimiter=";"):
    """Rewrite a comma-separated CSV with ``delimiter`` and decimal commas."""
    out = []
    for line in path.read_text().splitlines():
        if line.startswith("#") or not line.strip():
            out.append(line)
            continue
        cells = line.split(",")
        cells = [re.sub(r"^(-?\d+)\.(\d+)$", r"\1,\2", c) for c in cells]
        out.append(delimiter.join(cells))
    path.write_text("\n".join(out) + "\n")


def test_semicolon_file_reads_decimal_commas(tmp_path):
    p = tmp_path / "bm.csv"
    p.write_text("E;N;Z;Cu;Rock\n0;0;0;0,5;ore,x\n1;0;0;-1,5e2; ,25 \n")
    t = read_csv(p, what="block model")
    assert t.numeric(3).tolist() == [0.5, -150.0]
    assert t.cells(4) == ["ore,x", ".25"]  # text left as written


def test_block_model_same_values_as_dot_decimal(tmp_path):
    dot = tmp_path / "dot.csv"
    dot.write_text("X,Y,Z,Cu,Density\n0.5,0,0,0.125,2.7\n1.5,0,0,1.75,2.65\n")
    com = tmp_path / "com.csv"
    com.write_text("X;Y;Z;Cu;Density\n0,5;0;0;0,125;2,7\n1,5;0;0;1,75;2,65\n")
    a, b = io.read_block_model_csv(dot), io.read_block_model_csv(com)
    assert a.origin_m == b.origin_m and a.shape == b.shape
    for k in a.attributes:
        np.testing.assert_array_equal(a.attributes[k], b.attributes[k])


def test_comma_file_and_decimal_point_refuse_as_today(tmp_path):
    p = tmp_path / "bm.csv"
    p.write_text("Easting;Northing;Elevation;Cu\n0;0;0;0,5\n1;0;0;0,25\n")
    with pytest.raises(InputError, match=r"not a number \(a decimal comma\?") as e:
        io.read_block_model_csv(p, decimal=".")
    assert (e.value.line, e.value.column, e.value.value) == (2, "Cu", "0,5")
    # a tab file: a comma could be anything, so only decimal="," reads it
    p.write_text("Easting\tNorthing\tElevation\tCu\n0\t0\t0\t0,5\n1\t0\t0\t0,25\n")
    with pytest.raises(InputError, match=r"not a number \(a decimal comma\?"):
        io.read_block_model_csv(p)
    got = io.read_block_model_csv(p, decimal=",")
    assert got.attributes["Cu"].ravel().tolist() == [0.5, 0.25]
    p.write_text('Easting,Northing,Elevation,Cu\n0,0,0,"0,5"\n1,0,0,"0,25"\n')
    with pytest.raises(InputError, match=r"not a number \(a decimal comma\?"):
        io.read_block_model_csv(p)
    with pytest.raises(InputError, match="cannot be read from a comma-separated"):
        io.read_block_model_csv(p, decimal=",")
    with pytest.raises(ValueError, match="decimal="):
        io.read_block_model_csv(p, decimal=";")


def _run(toml):
    inp = runner.build_inputs(runner.load_scenario(toml))
    res = runner.simulate_scenario(inp, replicates=1, progress=False)
    return inp, res


@pytest.mark.parametrize("delimiter", [";", "\t"])
def test_european_demo_runs_to_the_same_tonnes_and_metal(quiet_demo, delimiter):
    """The demo's four inputs with decimal commas give the same tonnes and metal
    (tonnes x CU_PCT) per period and drawpoint as the dot-decimal inputs."""
    inp0, res0 = _run(quiet_demo)
    sc = quiet_demo.parent
    for name in ("blocks.csv", "drawpoints.csv", "schedule.csv", "cave_back.csv"):
        _european(sc / name, delimiter)
    assert "," in (sc / "blocks.csv").read_text().splitlines()[2]
    if delimiter == "\t":  # a tab file needs [inputs] decimal
        with pytest.raises(InputError, match=r"decimal comma"):
            runner.build_inputs(runner.load_scenario(quiet_demo))
        text = quiet_demo.read_text().replace("[inputs]", '[inputs]\ndecimal = ","')
        quiet_demo.write_text(text)
    inp1, res1 = _run(quiet_demo)
    np.testing.assert_array_equal(inp0.schedule, inp1.schedule)
    t0 = np.asarray(res0.history.tonnes)
    t1 = np.asarray(res1.history.tonnes)
    assert t0.sum() > 0
    np.testing.assert_array_equal(t0, t1)
    names = tuple(inp0.block_model.attributes)
    g = names.index("CU_PCT")
    metal0 = t0 * np.asarray(res0.history.attributes)[..., g]
    metal1 = t1 * np.asarray(res1.history.attributes)[..., g]
    np.testing.assert_array_equal(metal0, metal1)
    # the in-situ tonnes and metal of the block model too
    for k in ("density_kg_m3", "CU_PCT"):
        np.testing.assert_array_equal(
            inp0.table.attributes[k], inp1.table.attributes[k]
        )


def test_scenario_decimal_key_checked(quiet_demo):
    text = quiet_demo.read_text().replace("[inputs]", '[inputs]\ndecimal = ";"')
    quiet_demo.write_text(text)
    with pytest.raises(runner.ScenarioError, match="inputs.decimal"):
        runner.load_scenario(quiet_demo)
