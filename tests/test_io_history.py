"""The drawpoint history reader: values aligned with the schedule's periods and the
drawpoints, empty measurements left out, decimal commas as the other readers, and
every malformed file a one-line error naming file, line, column and value."""

import numpy as np
import pytest

from jaxcave import io
from jaxcave.io import InputError

DPS = ["DP1", "DP2"]
PERIODS = ["1", "2", "3"]


def _read(tmp_path, text, **kw):
    p = tmp_path / "history.csv"
    p.write_text(text)
    return io.read_history_csv(p, DPS, PERIODS, grade_names=("CU_PCT",), **kw)


def test_reads_and_aligns(tmp_path):
    h = _read(
        tmp_path,
        "# production records\nDrawpoint,Period,Tonnes,Dilution_pct,Cu_pct\n"
        "DP2,1,120,5.5,1.25\nDP1,3.0,80,,0.75\nDP1,1,100,0,\n",
    )
    assert h.periods == ("1", "2", "3") and h.drawpoints == ("DP1", "DP2")
    np.testing.assert_array_equal(
        h.tonnes, [[100, 120], [np.nan, np.nan], [80, np.nan]]
    )
    np.testing.assert_array_equal(
        h.dilution_pct, [[0, 5.5], [np.nan, np.nan], [np.nan, np.nan]]
    )
    np.testing.assert_array_equal(
        h.grades["CU_PCT"], [[np.nan, 1.25], [np.nan, np.nan], [0.75, np.nan]]
    )
    assert list(h.statistics()) == ["dilution_pct", "CU_PCT"]


def test_decimal_commas_in_a_semicolon_file(tmp_path):
    h = _read(tmp_path, "drawpoint;period;tonnes;dilution_pct\nDP1;2;1200,5;12,25\n")
    assert h.tonnes[1, 0] == 1200.5 and h.dilution_pct[1, 0] == 12.25
    assert h.grades == {}
    with pytest.raises(InputError, match="decimal comma"):
        _read(tmp_path, "drawpoint;period;tonnes;dilution_pct\nDP1;2;12,5;1\n",
              decimal=".")  # fmt: skip


HEAD = "drawpoint,period,tonnes,dilution_pct\n"


@pytest.mark.parametrize(
    ("text", "line", "column", "value", "msg"),
    [
        (HEAD + "DP9,1,10,1\n", 2, "drawpoint", "DP9", "unknown drawpoint"),
        (HEAD + "DP1,7,10,1\n", 2, "period", "7", "not a period of the schedule"),
        (HEAD + "DP1,1,10,1\nDP1,1,10,2\n", 3, "period", "1", "duplicate row"),
        (HEAD + "DP1,1,-10,1\n", 2, "tonnes", "-10.0", "negative tonnes"),
        (HEAD + "DP1,1,,1\n", 2, "tonnes", "", "value is missing"),
        (HEAD + "DP1,1,10,120\n", 2, "dilution_pct", "120.0", "outside 0-100 %"),
        (HEAD + "DP1,1,10,abc\n", 2, "dilution_pct", "abc", "not a number"),
        (
            "drawpoint,period,tonnes,CU_PCT\nDP1,1,10,-1\n",
            2,
            "CU_PCT",
            "-1.0",
            "negative grade",
        ),
    ],
)
def test_bad_rows_are_one_line_errors(tmp_path, text, line, column, value, msg):
    with pytest.raises(InputError, match=msg) as e:
        _read(tmp_path, text)
    err = e.value
    assert (err.line, err.column, str(err.value)) == (line, column, value)
    assert "\n" not in str(err) and "history.csv" in str(err)


@pytest.mark.parametrize(
    ("text", "msg"),
    [
        ("drawpoint,tonnes,dilution_pct\nDP1,10,1\n", r"missing column\(s\): period"),
        ("drawpoint,period,tonnes\nDP1,1,10\n", "no measured column"),
        (HEAD + "DP1,1,10,\n", "no measured value"),
        (HEAD, "no rows"),
    ],
)
def test_bad_files_are_one_line_errors(tmp_path, text, msg):
    with pytest.raises(InputError, match=msg) as e:
        _read(tmp_path, text)
    assert "\n" not in str(e.value) and "history.csv" in str(e.value)
