"""Draw schedule CSV: tonnes per drawpoint per period, long or MassFlow wide form.

Long form, one row per (period, drawpoint)::

    period,drawpoint,tonnes[,days]
    1,DP1,2000
    1,DP2,1500

MassFlow's wide form (``massflow drawpoint import-drawperiod``): the first row is a
header cell (usually ``DPName``) followed by the number of days of each period, then
one row per drawpoint with its name and the tonnes of each period::

    DPName,120,120,120
    DP31S,6179.85,6179.85,6179.85
"""

from __future__ import annotations

import csv
import dataclasses
from collections.abc import Sequence
from pathlib import Path
from typing import Literal

import numpy as np

from ._table import InputError, Table, find_columns, is_number, parse_number, read_csv

LONG_ALIASES: dict[str, tuple[str, ...]] = {
    "period": ("period", "period_id", "per", "month", "week", "year", "quarter"),
    "drawpoint": ("drawpoint", "dpname", "dp_name", "dp", "drawpoint_name", "name"),
    "tonnes": ("tonnes", "tons", "tonnage", "t", "mass_t", "tonnes_drawn", "draw_t"),
    "days": ("days", "duration_days", "days_in_period", "period_days"),
}
# First cell of MassFlow's days row ("usually DPName" in its manual).
WIDE_HEADER_WORDS = ("dpname", "dp_name", "drawpoint", "drawpoints", "name", "dp")


@dataclasses.dataclass(frozen=True, eq=False)
class DrawScheduleTable:
    """A draw schedule read from CSV (host-side record).

    Attributes:
        periods: period labels, in schedule order (``"1"``, ``"2"``... for the wide
            form).
        drawpoints: drawpoint names, the columns of ``tonnes``.
        tonnes: ``(n_periods, n_drawpoints)`` tonnes drawn (float64, >= 0);
            a (period, drawpoint) pair absent from a long-form file is 0.
        days: ``(n_periods,)`` days per period, or None when the file has none.
        path: the file it was read from.
        form: ``"long"`` or ``"wide"``, the form it was read in.
    """

    periods: tuple[str, ...]
    drawpoints: tuple[str, ...]
    tonnes: np.ndarray
    days: np.ndarray | None = None
    path: str = ""
    form: str = "long"


def read_schedule_csv(
    path: str | Path,
    drawpoint_names: Sequence[str] | None = None,
    *,
    form: Literal["auto", "long", "wide"] = "auto",
    decimal: str | None = None,
) -> DrawScheduleTable:
    """Read a draw schedule in long (``period, drawpoint, tonnes``) or wide form.

    ``form="auto"`` picks the long form when the header has period, drawpoint and
    tonnes columns (aliases in ``docs/formats.md``), else MassFlow's wide form.

    Args:
        path: the CSV file.
        drawpoint_names: the known drawpoints (e.g. from ``read_drawpoints_csv``).
            If given, a name not in it is an error and the columns of ``tonnes``
            are exactly these names in this order (0 t where not scheduled).
        form: ``"auto"``, ``"long"`` or ``"wide"``.
        decimal: the decimal separator, as in :func:`read_block_model_csv`.

    Returns:
        A :class:`DrawScheduleTable`.

    Raises:
        InputError: missing columns or days row, non-numeric, negative or
            non-finite tonnes, unknown drawpoints, duplicate (period, drawpoint).
    """
    if form not in ("auto", "long", "wide"):
        raise ValueError(f"form={form!r}: expected 'auto', 'long' or 'wide'")
    known = None
    if drawpoint_names is not None:
        known = tuple(str(n) for n in drawpoint_names)
        if len(set(known)) != len(known):
            raise ValueError("drawpoint_names: names must be unique")
    table = read_csv(path, what="schedule", decimal=decimal)
    if form == "auto":
        lowered = {h.lower() for h in table.header}
        hits = [
            r
            for r in ("period", "drawpoint", "tonnes")
            if lowered & set(LONG_ALIASES[r])
        ]
        # Two of three long-form columns: a long form with a misspelt column,
        # reported as such rather than as a broken wide form.
        form = "long" if len(hits) >= 2 else "wide"
    if form == "long":
        return _read_long(table, known)
    return dataclasses.replace(_read_wide(table, known), form="wide")


def write_schedule_csv(
    path: str | Path,
    periods: Sequence[str],
    drawpoints: Sequence[str],
    tonnes,
    days=None,
    *,
    form: Literal["long", "wide"] = "long",
) -> Path:
    """Write a draw schedule that :func:`read_schedule_csv` reads back bit for bit
    (floats written with ``repr``).

    Args:
        path: the output CSV.
        periods: period labels (the long form's ``period`` column).
        drawpoints: drawpoint names, the columns of ``tonnes``.
        tonnes: ``(n_periods, n_drawpoints)`` tonnes, finite and >= 0.
        days: ``(n_periods,)`` days per period or None (required by the wide form,
            whose header cells are the days of each period).
        form: ``"long"`` (``period,drawpoint,tonnes[,days]``) or ``"wide"``
            (MassFlow's ``DPName,days...`` with one row per drawpoint).
    """
    t = np.asarray(tonnes, float)
    P, D = len(periods), len(drawpoints)
    if t.shape != (P, D):
        raise ValueError(
            f"tonnes: shape {t.shape}; expected (periods, drawpoints) = {(P, D)}"
        )
    if not np.all(np.isfinite(t) & (t >= 0)):
        raise ValueError("tonnes: expected finite values >= 0")
    if form not in ("long", "wide"):
        raise ValueError(f"form={form!r}: expected 'long' or 'wide'")
    if form == "wide" and days is None:
        raise ValueError("form='wide': needs the days of each period (days=)")
    d = None if days is None else np.asarray(days, float)
    path = Path(path)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        if form == "wide":
            w.writerow(["DPName", *(repr(float(x)) for x in d)])
            for j, name in enumerate(drawpoints):
                w.writerow([name, *(repr(float(t[p, j])) for p in range(P))])
            return path
        w.writerow(["period", "drawpoint", "tonnes"] + ([] if d is None else ["days"]))
        for p, label in enumerate(periods):
            for j, name in enumerate(drawpoints):
                row = [label, name, repr(float(t[p, j]))]
                w.writerow(row + ([] if d is None else [repr(float(d[p]))]))
    return path


def _check_tonnes(
    table: Table, row: int, column: int, text: str, label: str | None = None
) -> float:
    value = parse_number(table, row, column, text, label=label)
    if value < 0:
        raise table.error(row, column, "negative tonnes", text, label=label)
    return value


def _wide_label(column: int) -> str:
    """Name of a wide-form column, whose header cell is a number of days."""
    return (
        "DPName (column 1)" if column == 0 else f"period {column} (column {column + 1})"
    )


def _check_known(
    table: Table, row: int, column: int, name: str, known, label: str | None = None
) -> None:
    if name == "":
        raise table.error(row, column, "empty drawpoint name", name, label=label)
    if known is not None and name not in known:
        shown = ", ".join(known[:5]) + (", ..." if len(known) > 5 else "")
        raise table.error(
            row,
            column,
            f"unknown drawpoint (the drawpoints are {shown})",
            name,
            label=label,
        )


def _read_long(table: Table, known) -> DrawScheduleTable:
    col = find_columns(table, LONG_ALIASES, required=("period", "drawpoint", "tonnes"))
    if not table.lines:
        raise InputError(table.path, "the schedule has no rows")
    entries: dict[tuple[str, str], int] = {}
    tonnes: dict[tuple[str, str], float] = {}
    days: dict[str, tuple[float, int]] = {}
    names: dict[str, None] = {}
    for row, cells in enumerate(table.rows):
        period, name = cells[col["period"]], cells[col["drawpoint"]]
        if period == "":
            raise table.error(row, col["period"], "empty period label", period)
        _check_known(table, row, col["drawpoint"], name, known)
        if (period, name) in entries:
            raise table.error(
                row,
                col["drawpoint"],
                f"duplicate row for period {period!r} and drawpoint {name!r} "
                f"(also on line {table.lines[entries[period, name]]})",
                name,
            )
        entries[period, name] = row
        tonnes[period, name] = _check_tonnes(
            table, row, col["tonnes"], cells[col["tonnes"]]
        )
        names.setdefault(name)
        if "days" in col:
            d = _days(table, row, col["days"], cells[col["days"]])
            if period in days and days[period][0] != d:
                raise table.error(
                    row,
                    col["days"],
                    f"period {period!r} has {days[period][0]:g} days on line "
                    f"{table.lines[days[period][1]]}",
                    cells[col["days"]],
                )
            days.setdefault(period, (d, row))
    periods = list(dict.fromkeys(p for p, _ in entries))
    if all(is_number(p) for p in periods):
        periods.sort(key=float)  # numeric labels in numeric order
    drawpoints = known if known is not None else tuple(names)
    p_index = {p: i for i, p in enumerate(periods)}
    d_index = {d: i for i, d in enumerate(drawpoints)}
    grid = np.zeros((len(periods), len(drawpoints)), np.float64)
    for (p, d), t in tonnes.items():
        grid[p_index[p], d_index[d]] = t
    return DrawScheduleTable(
        periods=tuple(periods),
        drawpoints=tuple(drawpoints),
        tonnes=grid,
        days=np.array([days[p][0] for p in periods]) if days else None,
        path=table.path,
    )


def _days(table: Table, row: int | None, column: int, text: str) -> float:
    if row is None:  # the wide form's days row is the header line
        try:
            value = float(text)
        except ValueError:
            value = float("nan")
        if not (value > 0 and np.isfinite(value)):
            raise table.error(
                None,
                column,
                "expected a number of days > 0 in the days row",
                text,
                label=_wide_label(column),
            )
        return value
    value = parse_number(table, row, column, text)
    if not value > 0:
        raise table.error(row, column, "days per period must be > 0", text)
    return value


def _read_wide(table: Table, known) -> DrawScheduleTable:
    first = table.header[0]
    if first.lower() not in WIDE_HEADER_WORDS:
        is_name = (
            " is a drawpoint name," if known is not None and first in known else ""
        )
        raise InputError(
            table.path,
            "expected MassFlow's days row 'DPName, days, days, ...' as the first "
            f"line, but its first cell{is_name} is not a header word "
            f"({', '.join(WIDE_HEADER_WORDS)}): is the days-per-period row missing? "
            "(A long-form file needs period, drawpoint and tonnes columns.)",
            line=table.header_line,
            column=_wide_label(0),
            value=first,
        )
    if len(table.header) < 2:
        raise InputError(
            table.path, "the days row has no periods", line=table.header_line
        )
    days = np.array(
        [_days(table, None, j, t) for j, t in enumerate(table.header) if j > 0]
    )
    if not table.lines:
        raise InputError(table.path, "the schedule has no drawpoint rows")
    n_periods = days.size
    rows: dict[str, int] = {}
    values = np.zeros((len(table.lines), n_periods), np.float64)
    for row, cells in enumerate(table.rows):
        name = cells[0]
        _check_known(table, row, 0, name, known, label=_wide_label(0))
        if name in rows:
            raise table.error(
                row,
                0,
                f"duplicate drawpoint row (also on line {table.lines[rows[name]]})",
                name,
                label=_wide_label(0),
            )
        rows[name] = row
        for j in range(1, n_periods + 1):
            values[row, j - 1] = _check_tonnes(table, row, j, cells[j], _wide_label(j))
    drawpoints = known if known is not None else tuple(rows)
    grid = np.zeros((n_periods, len(drawpoints)), np.float64)
    for i, name in enumerate(drawpoints):
        if name in rows:
            grid[:, i] = values[rows[name]]
    return DrawScheduleTable(
        periods=tuple(str(p) for p in range(1, n_periods + 1)),
        drawpoints=tuple(drawpoints),
        tonnes=grid,
        days=days,
        path=table.path,
    )
