"""Cave shapes per period: a list of surface CSVs / DXFs, or one CSV with a period
column; each read with the single-shape readers (same masks), one-line errors."""

import types

import numpy as np
import pytest

from jaxcave import io
from jaxcave.io import BlockModelTable, InputError


def _grid():
    empty = types.MappingProxyType({})
    return BlockModelTable(
        origin_m=(1.0, 1.0, 1.0), cell_size_m=2.0, shape=(4, 3, 6), attributes=empty,
        codes=empty,
    )  # fmt: skip


def _rows(elev, period=None):
    out = []
    for j in range(3):
        for i in range(4):
            p = "" if period is None else f"{period},"
            out.append(f"{p}{1 + 2 * i},{1 + 2 * j},{elev(i, j)}")
    return out


def test_list_of_csv_and_dxf_shapes_equals_the_single_readers(tmp_path):
    ezdxf = pytest.importorskip("ezdxf")
    bm = _grid()
    a = tmp_path / "p1.csv"
    a.write_text("Easting,Northing,Cave_Back\n" + "\n".join(_rows(lambda i, j: 4.5)))
    doc = ezdxf.new("R2000")
    msp = doc.modelspace()
    # a flat cave back at 8.5 m over the whole plan (two triangles)
    msp.add_3dface([(-5, -5, 8.5), (20, -5, 8.5), (20, 20, 8.5)])
    msp.add_3dface([(-5, -5, 8.5), (20, 20, 8.5), (-5, 20, 8.5)])
    b = tmp_path / "p2.DXF"
    doc.saveas(b)
    shapes = io.read_cave_shapes([a, b], bm)
    assert shapes.shape == (2, 4, 3, 6)
    np.testing.assert_array_equal(shapes[0], io.read_cave_surface_csv(a, bm))
    np.testing.assert_array_equal(shapes[1], io.read_cave_dxf(b, bm))
    assert shapes[0, :, :, :2].all() and not shapes[0, :, :, 2:].any()
    assert shapes[1, :, :, :4].all() and not shapes[1, :, :, 4:].any()


def test_one_csv_with_a_period_column(tmp_path):
    bm = _grid()
    p = tmp_path / "by_period.csv"
    p.write_text(
        "Period,Easting,Northing,Elevation\n"
        + "\n".join(_rows(lambda i, j: 4.5, period="1.0"))
        + "\n"
        + "\n".join(_rows(lambda i, j: 6.5 + 2 * i, period="3"))
        + "\n"
    )
    got = io.read_cave_surface_periods_csv(p, bm, ["1", "2", "3"])
    assert sorted(got) == [0, 2]
    assert got[0][:, :, :2].all() and not got[0][:, :, 2:].any()
    # column i caved below 6.5 + 2 i: centroids 1, 3, 5 (+ i cells)
    for i in range(4):
        np.testing.assert_array_equal(got[2][i, 0], np.arange(6) < 3 + i)


@pytest.mark.parametrize(
    "body, msg",
    [
        (
            _rows(lambda i, j: 4.5, period=7),
            "by_period.csv:2: column 'Period': value '7': not a period",
        ),
        (_rows(lambda i, j: 4.5, period=1)[:-1], "missing plan cell(s) in period '1'"),
        (
            _rows(lambda i, j: 4.5, period=1) + ["1,1,1,9"],
            "duplicate plan cell in period '1' (also on line 2)",
        ),
        (["1,1,1,x"], "Elevation"),
    ],
)
def test_malformed_period_surfaces_are_one_line_errors(tmp_path, body, msg):
    p = tmp_path / "by_period.csv"
    p.write_text("Period,Easting,Northing,Elevation\n" + "\n".join(body) + "\n")
    with pytest.raises(InputError) as e:
        io.read_cave_surface_periods_csv(p, _grid(), ["1", "2"])
    assert msg in str(e.value) and "\n" not in str(e.value)


def test_missing_period_column_and_empty_list(tmp_path):
    p = tmp_path / "s.csv"
    p.write_text("Easting,Northing,Elevation\n1,1,4\n")
    with pytest.raises(InputError, match="missing column"):
        io.read_cave_surface_periods_csv(p, _grid(), ["1"])
    with pytest.raises(InputError, match="at least one cave shape"):
        io.read_cave_shapes([], _grid())
