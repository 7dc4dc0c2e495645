"""Delimiter detection for every reader: tab, semicolon and whitespace versions of
the good corpus files give the same records as the comma files; an ambiguous
header and decimal commas are reported."""

from pathlib import Path

import numpy as np
import pytest

from jaxcave.io import (
    InputError,
    read_block_model_csv,
    read_cave_surface_csv,
    read_drawpoints_csv,
    read_schedule_csv,
)

DATA = Path(__file__).parent / "data" / "io"
DELIMITERS = {"tab": "\t", "semicolon": ";", "whitespace": "  "}


def _convert(tmp_path, name, delimiter):
    text = (DATA / name).read_text()
    assert '"' not in text  # a plain replace is a faithful conversion
    path = tmp_path / name
    path.write_text(text.replace(",", delimiter))
    return path


def _same_block_model(a, b):
    assert (a.origin_m, a.cell_size_m, a.shape) == (b.origin_m, b.cell_size_m, b.shape)
    assert list(a.attributes) == list(b.attributes)
    for k in a.attributes:
        np.testing.assert_array_equal(a.attributes[k], b.attributes[k])
    assert {k: dict(v) for k, v in a.codes.items()} == {
        k: dict(v) for k, v in b.codes.items()
    }


@pytest.mark.parametrize("kind", list(DELIMITERS))
def test_every_reader_reads_other_delimiters(tmp_path, kind):
    d = DELIMITERS[kind]
    bm = read_block_model_csv(DATA / "bm_massflow_good.csv")
    _same_block_model(
        read_block_model_csv(_convert(tmp_path, "bm_massflow_good.csv", d)), bm
    )
    dps = read_drawpoints_csv(DATA / "dp_massflow_good.csv", bm)
    assert read_drawpoints_csv(_convert(tmp_path, "dp_massflow_good.csv", d), bm) == dps
    names = [p.name for p in dps]
    for name in ("sched_long_good.csv", "sched_wide_good.csv"):
        a = read_schedule_csv(DATA / name, names)
        b = read_schedule_csv(_convert(tmp_path, name, d), names)
        assert (a.periods, a.drawpoints) == (b.periods, b.drawpoints)
        np.testing.assert_array_equal(a.tonnes, b.tonnes)
        np.testing.assert_array_equal(a.days, b.days)
    np.testing.assert_array_equal(
        read_cave_surface_csv(_convert(tmp_path, "surf_good.csv", d), bm),
        read_cave_surface_csv(DATA / "surf_good.csv", bm),
    )


def test_errors_keep_their_place_with_other_delimiters(tmp_path):
    """A broken file converted to semicolons reports the same line/column/value."""
    for name in ("bm_duplicate_block.csv", "bm_text_in_numeric.csv"):
        with pytest.raises(InputError) as comma:
            read_block_model_csv(DATA / name)
        with pytest.raises(InputError) as semi:
            read_block_model_csv(_convert(tmp_path, name, ";"))
        assert (comma.value.line, comma.value.column, comma.value.value) == (
            semi.value.line,
            semi.value.column,
            semi.value.value,
        )
        assert comma.value.problem == semi.value.problem


def test_mixed_header_resolved_by_first_row(tmp_path):
    path = tmp_path / "bm.csv"
    path.write_text(
        "Easting;Northing;Elevation;Cu,pct\n0;0;0;0.5\n1;0;0;0.25\n", encoding="utf-8"
    )
    bm = read_block_model_csv(path)
    np.testing.assert_array_equal(bm.attributes["Cu,pct"][:, 0, 0], [0.5, 0.25])


def test_ambiguous_header(tmp_path):
    path = tmp_path / "bm.csv"
    path.write_text("Easting,Northing;Elevation\n0,0;0\n1,0;0\n")
    with pytest.raises(InputError, match="ambiguous delimiter: .*1 commas, 1 semic"):
        read_block_model_csv(path)
    with pytest.raises(InputError) as info:
        read_block_model_csv(path)
    assert info.value.line == 1 and str(info.value).startswith(f"{path}:1:")


def test_decimal_comma_hint(tmp_path):
    """A tab file with decimal commas is an error, not a text column (a semicolon
    file reads them: tests/test_io_decimal_comma.py)."""
    path = tmp_path / "bm.csv"
    path.write_text("Easting\tNorthing\tElevation\tCu\n0\t0\t0\t0,5\n1\t0\t0\t0,25\n")
    with pytest.raises(InputError, match=r"not a number \(a decimal comma\?") as info:
        read_block_model_csv(path)
    assert (info.value.line, info.value.column, info.value.value) == (2, "Cu", "0,5")
