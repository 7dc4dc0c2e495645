"""Block model CSV reader: round trips on generated files, the MassFlow layout, and a
corpus of broken files whose errors must name the file, line, column and value."""

from pathlib import Path

import numpy as np
import pytest

from jaxcave.io import GRID_TOL, InputError, read_block_model_csv

DATA = Path(__file__).parent / "data" / "io"


def _write_blocks(path, header, columns, order, delimiter=","):
    """Write rows ``order`` of the per-block column lists ``columns``."""
    with open(path, "w") as f:
        f.write(delimiter.join(header) + "\n")
        for r in order:
            f.write(delimiter.join(c[r] for c in columns) + "\n")


@pytest.mark.parametrize(
    "shape, origin, h, names, delimiter",
    [
        ((4, 3, 5), (1225.0, -1658.0, 205.0), 10.0, ("Easting", "Northing", "RL"), ","),
        ((2, 5, 3), (0.5, 100.5, -33.0), 2.0, ("x", "Y", "zc"), ";"),
        ((1, 4, 2), (-7.25, 3.0, 1000.0), 0.5, ("XC", "North", "Elev"), "\t"),
    ],
)
def test_round_trip_random_order(tmp_path, shape, origin, h, names, delimiter):
    rng = np.random.default_rng(sum(shape))
    idx = np.indices(shape).reshape(3, -1).T
    n = idx.shape[0]
    cu = rng.random(shape)
    dens = rng.uniform(2.0, 3.0, shape)
    rock = rng.choice(["ORE", "WASTE", "CAP"], size=shape)
    coords = [[repr(origin[a] + int(k[a]) * h) for k in idx] for a in range(3)]
    cols = coords + [
        [repr(float(dens[tuple(k)])) for k in idx],
        [str(rock[tuple(k)]) for k in idx],
        [repr(float(cu[tuple(k)])) for k in idx],
    ]
    path = tmp_path / "bm.csv"
    header = [*names, "SolidsDen", "Rock", "Cu"]
    _write_blocks(path, header, cols, rng.permutation(n), delimiter)

    bm = read_block_model_csv(path)
    assert bm.shape == shape
    assert bm.origin_m == origin  # exact: the smallest written coordinates
    assert bm.cell_size_m == pytest.approx(h, rel=1e-12)
    assert set(bm.attributes) == {"density_kg_m3", "Rock", "Cu"}
    # repr() round-trips float64 exactly, so the arrays are equal bit for bit.
    np.testing.assert_array_equal(bm.attributes["Cu"], cu)
    np.testing.assert_array_equal(bm.attributes["density_kg_m3"], dens * 1000.0)
    labels = sorted(set(rock.ravel()))
    assert dict(bm.codes["Rock"]) == {s: i for i, s in enumerate(labels)}
    np.testing.assert_array_equal(np.asarray(labels)[bm.attributes["Rock"]], rock)
    assert bm.attributes["Rock"].dtype == np.int32
    with pytest.raises(ValueError):
        bm.attributes["Cu"][0, 0, 0] = 1.0  # read-only record


def test_massflow_mine_block_file():
    """Values transcribed by hand from tests/data/io/bm_massflow_good.csv."""
    bm = read_block_model_csv(DATA / "bm_massflow_good.csv")
    assert bm.shape == (3, 2, 2)
    assert bm.origin_m == (1225.0, -1658.0, 205.0)
    assert bm.cell_size_m == 10.0
    assert list(bm.attributes) == [
        "CavePeriod", "BlockID", "density_kg_m3", "InSituPor", "MaxPor", "FricAng",
        "UCS", "Rock", "CU_PCT", "AU_GT",
    ]  # fmt: skip
    i, j, k = np.indices(bm.shape)
    block_id = 1 + i + 3 * j + 6 * k  # rows are written E fastest, then N, then Z
    np.testing.assert_array_equal(bm.attributes["BlockID"], block_id)
    np.testing.assert_allclose(bm.attributes["CU_PCT"], 0.01 * block_id, rtol=1e-12)
    np.testing.assert_array_equal(
        bm.attributes["density_kg_m3"], np.where(k == 0, 2600.0, 2700.0)
    )
    assert dict(bm.codes["Rock"]) == {"ORE": 0, "WASTE": 1}
    np.testing.assert_array_equal(bm.attributes["Rock"], k)


def test_cell_index_matches_nearest_centroid():
    bm = read_block_model_csv(DATA / "bm_massflow_good.csv")
    rng = np.random.default_rng(0)
    xs, ys, zs = bm.centroids()
    h = bm.cell_size_m
    pts = rng.uniform(
        [xs[0] - h / 2, ys[0] - h / 2, zs[0] - h / 2],
        [xs[-1] + h / 2, ys[-1] + h / 2, zs[-1] + h / 2],
        size=(200, 3),
    )
    ijk = bm.cell_index(pts[:, 0], pts[:, 1], pts[:, 2])
    # Independent reference: the nearest centroid along each axis.
    for a, c in enumerate((xs, ys, zs)):
        np.testing.assert_array_equal(
            ijk[:, a], np.argmin(np.abs(pts[:, a, None] - c[None, :]), axis=1)
        )
    assert tuple(bm.cell_index(1225.0, -1648.0, 215.0)) == (0, 1, 1)
    with pytest.raises(ValueError, match="outside the grid"):
        bm.cell_index(1225.0, -1658.0, 199.0)


def test_options(tmp_path):
    path = tmp_path / "bm.csv"
    path.write_text(
        "# a comment line\nXCOORD,NORTH,ELEVATION,Dens_kgm3,zone\n"
        "0,0,0,2500,1\n2,0,0,2600,2\n0,2,0,2700,1\n2,2,0,2800,3\n"
    )
    bm = read_block_model_csv(
        path,
        columns={"easting": "xcoord", "density_kg_m3": "Dens_kgm3"},
        text_columns=("zone",),
    )
    assert bm.shape == (2, 2, 1)
    np.testing.assert_array_equal(
        bm.attributes["density_kg_m3"], [[[2500.0], [2700.0]], [[2600.0], [2800.0]]]
    )
    assert dict(bm.codes["zone"]) == {"1": 0, "2": 1, "3": 2}
    # A given cell size is checked: at 1 m the 2 m grid has missing blocks
    # (refused with full=True) and blocks 2 cells apart (refused always).
    cols = {"easting": "xcoord", "density_kg_m3": "Dens_kgm3"}
    assert read_block_model_csv(path, columns=cols, cell_size=2.0).cell_size_m == 2.0
    with pytest.raises(InputError, match="missing block"):
        read_block_model_csv(path, columns=cols, cell_size=1.0, full=True)
    with pytest.raises(InputError, match="cell_size=1 m is too small") as e:
        read_block_model_csv(path, columns=cols, cell_size=1.0)
    assert e.value.column == "XCOORD" and e.value.value == "1 m"
    with pytest.raises(ValueError, match="unknown key"):
        read_block_model_csv(path, columns={"east": "XCOORD"})
    with pytest.raises(InputError, match="no column 'Xc'"):
        read_block_model_csv(path, columns={"easting": "Xc"})


def test_grid_tolerance(tmp_path):
    """Coordinates within GRID_TOL cells of the grid are accepted, beyond are not."""
    path = tmp_path / "bm.csv"
    for shift, ok in ((0.5 * GRID_TOL, True), (2 * GRID_TOL, False)):
        e = [0.0, 1.0, 2.0, 3.0 + shift]
        rows = "".join(f"{x!r},0,0,{i}\n" for i, x in enumerate(e))
        path.write_text("Easting,Northing,Elevation,a\n" + rows)
        if ok:
            assert read_block_model_csv(path, cell_size=1.0).shape == (4, 1, 1)
        else:
            with pytest.raises(InputError, match="off the grid"):
                read_block_model_csv(path, cell_size=1.0)


# (file, line, column, value, problem): line None where no line applies.
CORPUS = [
    ("bm_missing_column.csv", 1, None, None, r"missing column\(s\): northing"),
    ("bm_text_in_numeric.csv", 5, "CU_PCT", "abc", "not a number"),
    ("bm_text_in_ucs.csv", 3, "UCS", "high", "not a number"),
    ("bm_nan_density.csv", 8, "SolidsDen", "nan", "finite"),
    ("bm_negative_density.csv", 4, "SolidsDen", "-2.6", "density must be > 0"),
    ("bm_density_in_kg.csv", 2, "SolidsDen", "2600", "kg/m\\^3"),
    (
        "bm_duplicate_block.csv",
        11,
        "Easting/Northing/Elevation",
        "1235, -1648, 205",
        "duplicate block: the same cell as line 6",
    ),
    (
        "bm_missing_block.csv",
        None,
        "Easting/Northing/Elevation",
        "1235, -1658, 215",
        r"missing block\(s\): 1 of the 12 .* cell \(1, 0, 1\)",
    ),
    ("bm_off_grid.csv", 6, "Easting", "1230", "off the grid"),
    ("bm_unequal_spacing.csv", 1, "Elevation", "5 m", "unequal spacing"),
    ("bm_short_row.csv", 7, None, None, "11 fields, expected 13"),
    ("bm_ambiguous_columns.csv", 1, "Easting", None, "both 'X' and 'Easting'"),
]


@pytest.mark.parametrize("slow", [False, True], ids=["fast", "reference"])
@pytest.mark.parametrize("name, line, column, value, problem", CORPUS)
def test_broken_block_models(name, line, column, value, problem, slow):
    with pytest.raises(InputError, match=problem) as info:
        read_block_model_csv(DATA / name, _slow=slow, full=True)
    err = info.value
    assert isinstance(err, ValueError)
    message = str(err)
    assert "\n" not in message
    assert (err.line, err.column, err.value) == (line, column, value)
    where = f"{DATA / name}:{line}:" if line else f"{DATA / name}:"
    assert message.startswith(where)
    if column is not None:
        assert repr(column) in message
    if value is not None:
        assert repr(value) in message


def test_unreadable_and_empty(tmp_path):
    with pytest.raises(InputError, match="cannot read"):
        read_block_model_csv(tmp_path / "nope.csv")
    (tmp_path / "e.csv").write_text("# only a comment\n")
    with pytest.raises(InputError, match="empty"):
        read_block_model_csv(tmp_path / "e.csv")
    (tmp_path / "h.csv").write_text("Easting,Northing,Elevation\n")
    with pytest.raises(InputError, match="no blocks"):
        read_block_model_csv(tmp_path / "h.csv")
    (tmp_path / "one.csv").write_text("Easting,Northing,Elevation\n1,2,3\n")
    with pytest.raises(InputError, match="pass cell_size"):
        read_block_model_csv(tmp_path / "one.csv")
    assert read_block_model_csv(tmp_path / "one.csv", cell_size=2.0).shape == (1, 1, 1)


def _assert_same_table(a, b):
    assert (a.origin_m, a.cell_size_m, a.shape, a.path) == (
        b.origin_m,
        b.cell_size_m,
        b.shape,
        b.path,
    )
    assert list(a.attributes) == list(b.attributes)
    for name in a.attributes:
        assert a.attributes[name].dtype == b.attributes[name].dtype, name
        np.testing.assert_array_equal(a.attributes[name], b.attributes[name])
    assert {k: dict(v) for k, v in a.codes.items()} == {
        k: dict(v) for k, v in b.codes.items()
    }


@pytest.mark.parametrize("variant", ["plain", "spaces", "comment", "quoted"])
def test_fast_path_equals_reference(tmp_path, variant):
    """The fast path (one np.loadtxt pass) and the per-cell reference path give
    identical tables: floats bit for bit, the same text codes and column order."""
    rng = np.random.default_rng(7)
    shape, origin, h = (7, 5, 4), (512.3, -88.125, 1010.0), 2.5
    idx = rng.permutation(np.indices(shape).reshape(3, -1).T)
    n = idx.shape[0]
    fmt = [repr, lambda v: f"{v:.6e}", lambda v: f"{v:.3f}"]
    columns = [[repr(origin[a] + int(k[a]) * h) for k in idx] for a in range(3)]
    columns += [
        [fmt[i % 3](float(v)) for i, v in enumerate(rng.uniform(2.0, 3.0, n))],
        list(rng.choice(["ORE", "WASTE", "CAP", "Ore2"], n)),
        [repr(float(v)) for v in rng.normal(size=n) * 10.0 ** rng.integers(-9, 9, n)],
        [str(v) for v in rng.integers(100, 103, n)],  # numeric labels: text_columns
        [str(v) for v in rng.integers(-5, 5, n)],
    ]
    header = ["X", "Y", "Z", "SolidsDen", "Rock", "Cu", "Zone", "Period"]
    if variant == "spaces":
        columns = [[f"  {c} " for c in col] for col in columns]
    if variant == "quoted":
        columns[4] = [f'"{c}"' for c in columns[4]]
    text = ",".join(header) + "\n"
    text += "".join(",".join(row) + "\n" for row in zip(*columns, strict=True))
    if variant == "comment":
        text = "# exported block model\n" + text
    path = tmp_path / "bm.csv"
    path.write_text(text)
    fast = read_block_model_csv(path, text_columns=("zone",))
    reference = read_block_model_csv(path, text_columns=("zone",), _slow=True)
    _assert_same_table(fast, reference)
    assert set(fast.codes) == {"Rock", "Zone"}
    # And both equal the values written (an independent check of the pair).
    cu = np.empty(shape)
    cu[tuple(idx.T)] = [float(c) for c in columns[5]]
    np.testing.assert_array_equal(fast.attributes["Cu"], cu)


def test_sparse_by_default_full_on_request():
    """A block absent from the box is kept absent (sparse exports); full=True
    refuses it (the corpus above)."""
    bm = read_block_model_csv(DATA / "bm_missing_block.csv")
    assert bm.shape == (3, 2, 2) and bm.n_absent == 1
    assert not bm.present[1, 0, 1] and int(bm.present.sum()) == 11
    assert np.isnan(bm.attributes["CU_PCT"][1, 0, 1])
    assert bm.attributes["Rock"][1, 0, 1] == -1
    full = read_block_model_csv(DATA / "bm_massflow_good.csv")
    assert full.present is None and full.n_absent == 0
