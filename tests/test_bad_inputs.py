"""Inputs a careless user or a damaged disk produces, each refused before any
simulation with a message that names the field and the value: a block far from
the others (a box that cannot be held), a grade too large for a tonnage-weighted
mean, flow exponents beyond their documented bounds, a non-physical R50 model."""

import numpy as np
import pytest

from jaxcave import _cli, comminution, flow, io
from jaxcave.io import _block_model as B
from jaxcave.io._table import read_csv


def _blocks(tmp_path, extra=(), grade="1.2"):
    """A 3 x 3 x 3 model of 10 m blocks (centroids 0, 10, 20 m) plus ``extra``
    rows ``(x, y, z, grade)``."""
    lines = ["Easting,Northing,Elevation,SolidsDen,CU_PCT"]
    for i in range(3):
        for j in range(3):
            for k in range(3):
                lines.append(f"{10 * i},{10 * j},{10 * k},2.7,{grade}")
    lines += [f"{x},{y},{z},2.7,{g}" for x, y, z, g in extra]
    p = tmp_path / "bm.csv"
    p.write_text("\n".join(lines) + "\n")
    return p


def test_a_block_far_away_is_refused_before_allocating(tmp_path):
    # one block 2e9 m east: a box of 2e8 x 3 x 3 = 1.8e9 cells (14 GB per float64
    # attribute); refused naming the block's line and coordinates
    p = _blocks(tmp_path, extra=[(2_000_000_000, 10, 10, 1.0)])
    with pytest.raises(io.InputError) as e:
        io.read_block_model_csv(p)
    msg = str(e.value)
    assert e.value.line == 29  # header, 27 blocks, then the far one
    assert e.value.value == "2000000000, 10, 10", msg
    assert "200000001 x 3 x 3" in msg and "1.8e+09 cells" in msg
    assert f"{B.MAX_BOX_CELLS:.3g}" in msg and "Easting" in msg
    assert "\n" not in msg


def test_the_box_limit_is_inclusive(tmp_path):
    # a box of exactly MAX_BOX_CELLS passes the check, one more plane does not
    # (on the check itself: reading such a box would allocate 8 GB per array)
    idx = [np.array([0, 1]), np.array([0, 1, 2]), np.array([0])]
    table = read_csv(_blocks(tmp_path), what="block model")
    found = {"easting": 0, "northing": 1, "elevation": 2}
    axes = list(found)
    n = B.MAX_BOX_CELLS // 3
    B._check_box(table, found, axes, idx, (n, 3, 1), 10.0)  # 3 n <= MAX
    with pytest.raises(io.InputError, match="more than"):
        B._check_box(table, found, axes, idx, (n + 1, 3, 1), 10.0)


def test_a_grade_too_large_to_average_is_refused_at_read(tmp_path):
    # a grade of 1e308 made CU_PCT = inf in the report (tonnes x grade overflows)
    p = _blocks(tmp_path, extra=[(30, 0, 0, "1e308")])
    with pytest.raises(io.InputError) as e:
        io.read_block_model_csv(p)
    msg = str(e.value)
    assert e.value.column == "CU_PCT" and e.value.value == "1e308", msg
    assert e.value.line == 29 and f"{B.MAX_ATTRIBUTE_ABS:g}" in msg
    # negative ones too, and the limit itself is accepted
    p = _blocks(tmp_path, extra=[(30, 0, 0, "-2e20")])
    with pytest.raises(io.InputError, match="magnitude above"):
        io.read_block_model_csv(p)
    t = io.read_block_model_csv(_blocks(tmp_path, extra=[(30, 0, 0, "1e20")]))
    assert np.nanmax(t.attributes["CU_PCT"]) == 1e20


def test_a_grade_too_large_is_one_line_at_the_command_line(quiet_demo, capsys):
    blocks = quiet_demo.parent / "blocks.csv"
    lines = blocks.read_text().splitlines()
    lines[5] = ",".join(lines[5].split(",")[:-1] + ["1e308"])
    blocks.write_text("\n".join(lines) + "\n")
    rc = _cli.main(["check", str(quiet_demo)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "blocks.csv:6" in err and "CU_PCT" in err and "1e308" in err, err


@pytest.mark.parametrize(
    "kwargs, field, shown",
    [
        ({"n": 1e308}, "FlowParams.n", "1e+308"),
        ({"n": 100.5}, "FlowParams.n", "100.5"),
        ({"m": 1e3}, "FlowParams.m", "1000.0"),
    ],
)
def test_flow_exponents_beyond_their_bounds_are_refused(kwargs, field, shown):
    with pytest.raises(ValueError) as e:
        flow.FlowParams(**kwargs)
    msg = str(e.value)
    assert msg.startswith(f"{field}=") and shown in msg, msg
    top = flow._model.MAX_N if "n" in kwargs else flow._model.MAX_M
    assert f"[0, {top:g}]" in msg
    # the bounds themselves are accepted
    flow.FlowParams(n=flow._model.MAX_N, m=flow._model.MAX_M)


def test_flow_n_beyond_its_bound_is_one_line_at_the_command_line(quiet_demo, capsys):
    text = quiet_demo.read_text()
    quiet_demo.write_text(text.replace("n = 4.0 ", "n = 1e308 "))
    rc = _cli.main(["check", str(quiet_demo)])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and len(err.splitlines()) == 1, err
    assert "demo.toml" in err and "flow.n" in err, err
    assert "1e+308" in err and "<= 100" in err, err


@pytest.mark.parametrize(
    "alpha, beta, field, shown",
    [
        (-1.0, 1.0, "alpha", "-1.0"),
        (0.0, 1.0, "alpha", "0.0"),
        (float("nan"), 1.0, "alpha", "nan"),
        (1.0, -0.5, "beta", "-0.5"),
        (1.0, float("inf"), "beta", "inf"),
    ],
)
def test_non_physical_r50_models_are_refused(alpha, beta, field, shown):
    with pytest.raises(ValueError) as e:
        comminution.R50Model(alpha=alpha, beta=beta)
    msg = str(e.value)
    assert msg.startswith(f"R50Model.{field}={shown}"), msg


def test_a_valid_r50_model_loses_d50_with_travel():
    # the refused alpha = -1 grew d50 with travel; an accepted model shrinks it by
    # R50 d with R50 = alpha (sigma/UCS)^beta (hand-computed: 2 (0.5)^1 = 1 mm/m)
    m = comminution.R50Model(alpha=2.0, beta=1.0)
    d = float(m.d50(10.0, 3.0, 0.5e6, 1.0))
    assert d == pytest.approx(10.0 - 1.0 * 3.0, rel=1e-12)
