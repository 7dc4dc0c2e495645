"""A drawpoint grade / dilution history: what each drawpoint produced, per period.

One CSV, one row per (drawpoint, period) sampled, as a mine's production records
give it: ``drawpoint, period, tonnes`` and at least one measured quantity, the
dilution (``dilution_pct``: % of the tonnes that is diluent) and/or grade columns
named as the block model's grades (``CU_PCT``...). An empty measurement cell means
not sampled (left out of a fit); tonnes are required on every row. Periods are the
schedule's labels; drawpoints the drawpoint file's names.

Every malformed input raises :class:`InputError` (one line: file, line, column,
value); decimal commas as every reader (:func:`jaxcave.io._table.read_csv`). Format:
``docs/formats.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._table import InputError, find_columns, parse_number, read_csv

__all__ = ["HistoryTable", "read_history_csv"]

HISTORY_ALIASES: dict[str, tuple[str, ...]] = {
    "drawpoint": ("drawpoint", "dpname", "dp_name", "dp", "drawpoint_name"),
    "period": ("period", "month", "period_label"),
    "tonnes": ("tonnes", "tonnes_drawn", "draw_t", "tons", "tonnes_t"),
    "dilution_pct": ("dilution_pct", "dilution", "dilution_percent", "dil_pct"),
}


@dataclasses.dataclass(frozen=True)
class HistoryTable:
    """A drawpoint history aligned with the schedule's periods and drawpoints.

    Attributes:
        path: the file.
        periods: the period labels (the schedule's, in its order).
        drawpoints: the drawpoint names.
        tonnes: ``(P, D)`` tonnes drawn per period and drawpoint (NaN: no row).
        dilution_pct: ``(P, D)`` measured dilution in % (NaN: not sampled), or
            None when the file has no dilution column.
        grades: grade name (as the block model spells it) -> ``(P, D)`` measured
            grade (NaN: not sampled).
    """

    path: Path
    periods: tuple[str, ...]
    drawpoints: tuple[str, ...]
    tonnes: np.ndarray
    dilution_pct: np.ndarray | None
    grades: dict

    def statistics(self) -> dict[str, np.ndarray]:
        """``{"dilution_pct": (P, D), grade: (P, D), ...}`` of the measured ones."""
        out = {} if self.dilution_pct is None else {"dilution_pct": self.dilution_pct}
        return {**out, **self.grades}


def read_history_csv(
    path: str | Path,
    drawpoint_names: Sequence[str],
    periods: Sequence[str],
    *,
    grade_names: Sequence[str] = (),
    decimal: str | None = None,
) -> HistoryTable:
    """A drawpoint history from a CSV (module docstring).

    Args:
        path: the file.
        drawpoint_names: the drawpoints' names (the drawpoint file's).
        periods: the schedule's period labels (a row's period must be one).
        grade_names: grade columns looked for (case-insensitive header match).
        decimal: the decimal separator (as :func:`jaxcave.io._table.read_csv`).

    Raises:
        InputError: missing columns, no measured column, an unknown drawpoint or
            period, a duplicate (drawpoint, period), tonnes missing or negative,
            dilution outside [0, 100] %, a negative grade, a bad number.
    """
    table = read_csv(path, what="drawpoint history", decimal=decimal)
    if not table.lines:
        raise InputError(table.path, "the history file has no rows")
    grades = {g.lower(): g for g in grade_names}
    roles = {**HISTORY_ALIASES, **{g: (g.lower(),) for g in grade_names}}
    found = find_columns(table, roles, required=("drawpoint", "period", "tonnes"))
    measured = [r for r in found if r == "dilution_pct" or r in grade_names]
    if not measured:
        want = ", ".join(("dilution_pct", *grade_names))
        raise InputError(
            table.path,
            f"no measured column: expected one of {want}; the header has "
            f"{', '.join(table.header)}",
            line=table.header_line,
        )
    names = {n: d for d, n in enumerate(drawpoint_names)}
    plabels = {str(p): q for q, p in enumerate(periods)}
    P, D = len(periods), len(drawpoint_names)
    tonnes = np.full((P, D), np.nan)
    values = {r: np.full((P, D), np.nan) for r in measured}
    line_of: dict[tuple[int, int], int] = {}
    for row, cells in enumerate(table.rows):
        dp = cells[found["drawpoint"]]
        if dp not in names:
            raise table.error(
                row,
                found["drawpoint"],
                f"unknown drawpoint (the drawpoints are {', '.join(drawpoint_names)})",
                dp,
            )
        per = cells[found["period"]]
        if per not in plabels:
            # "3.0" for period "3": a spreadsheet's export of an integer label
            try:
                f = float(per)
                alt = str(int(f)) if f == int(f) else per
            except (ValueError, OverflowError):
                alt = per
            if alt not in plabels:
                shown = ", ".join(list(plabels)[:6]) + (" ..." if P > 6 else "")
                raise table.error(
                    row,
                    found["period"],
                    f"not a period of the schedule (its periods: {shown})",
                    per,
                )
            per = alt
        q, d = plabels[per], names[dp]
        if (q, d) in line_of:
            raise table.error(
                row,
                found["period"],
                f"duplicate row for drawpoint {dp!r}, period {per!r} (also on line "
                f"{line_of[(q, d)]})",
                per,
            )
        line_of[(q, d)] = table.lines[row]
        t = parse_number(table, row, found["tonnes"], cells[found["tonnes"]])
        if t < 0:
            raise table.error(row, found["tonnes"], "negative tonnes", t)
        tonnes[q, d] = t
        for r in measured:
            text = cells[found[r]]
            if text == "":
                continue  # not sampled
            v = parse_number(table, row, found[r], text)
            if r == "dilution_pct" and not 0.0 <= v <= 100.0:
                raise table.error(
                    row, found[r], "dilution outside 0-100 % (expected a percentage)", v
                )
            if r != "dilution_pct" and v < 0:
                raise table.error(row, found[r], "negative grade", v)
            values[r][q, d] = v
    if not any(np.isfinite(v).any() for v in values.values()):
        raise InputError(table.path, "no measured value in any row")
    return HistoryTable(
        path=table.path,
        periods=tuple(str(p) for p in periods),
        drawpoints=tuple(drawpoint_names),
        tonnes=tonnes,
        dilution_pct=values.pop("dilution_pct", None),
        grades={grades[r.lower()]: v for r, v in values.items()},
    )
