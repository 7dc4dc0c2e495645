"""Cave shapes per period: one surface CSV or DXF per period, or one CSV with a
period column (as planning packages export cave-back surveys).

Each shape is read with the single-shape readers (:func:`read_cave_surface_csv`,
:func:`read_cave_dxf`), so the same rules and errors apply; the result is one boolean
``(nx, ny, nz)`` mask per period. Format: ``docs/formats.md``.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._block_model import BlockModelTable
from ._cave_dxf import read_cave_dxf
from ._cave_surface import SURFACE_ALIASES, _surface_mask, read_cave_surface_csv
from ._table import InputError, find_columns, parse_numbers, read_csv

__all__ = ["read_cave_shapes", "read_cave_surface_periods_csv", "PERIOD_ALIASES"]

PERIOD_ALIASES = ("period", "period_id", "per", "month", "week", "year", "quarter")


def read_cave_shapes(
    paths: Sequence[str | Path],
    block_model: BlockModelTable,
    *,
    layers: Sequence[str] | None = None,
    missing: float | None = None,
    decimal: str | None = None,
) -> np.ndarray:
    """One cave shape per file, in period order: ``(S, nx, ny, nz)`` booleans.

    Args:
        paths: a surface CSV (``Easting, Northing, Elevation``) or a DXF (by the
            ``.dxf`` suffix, case-insensitive) per period.
        block_model: gives the grid.
        layers: DXF layers to read (every DXF of the list); default all.
        missing: surface CSVs: elevation of plan cells absent from a file (e.g.
            ``-numpy.inf``: not caved); default None: an error.
        decimal: surface CSVs: the decimal separator (:func:`read_block_model_csv`).

    Raises:
        InputError: from the readers (naming the file), or an empty list.
    """
    paths = [Path(p) for p in paths]
    if not paths:
        raise InputError("<cave shapes>", "expected at least one cave shape file")
    out = []
    for p in paths:
        if p.suffix.lower() == ".dxf":
            m = read_cave_dxf(p, block_model, layers=layers)
        else:
            m = read_cave_surface_csv(p, block_model, missing=missing, decimal=decimal)
        out.append(np.asarray(m, bool))
    return np.stack(out)


def _same_label(a: str, b: str) -> bool:
    if a == b:
        return True
    try:
        return float(a) == float(b)
    except ValueError:
        return False


def read_cave_surface_periods_csv(
    path: str | Path,
    block_model: BlockModelTable,
    periods: Sequence[str],
    *,
    missing: float | None = None,
    decimal: str | None = None,
) -> dict[int, np.ndarray]:
    """Cave-back surfaces of several periods from one CSV with a period column.

    Columns: ``Period, Easting, Northing, Elevation`` (aliases as the schedule's
    period and the surface CSV's columns). Each period's rows are one surface
    (:func:`read_cave_surface_csv` rules: every plan cell once, unless
    ``missing``). Period labels match the schedule's as text, or as numbers
    (``1`` = ``1.0``).

    Args:
        path: the CSV.
        block_model: gives the grid.
        periods: the schedule's period labels, in order.
        missing: elevation of plan cells a period leaves out (default: an error).
        decimal: the decimal separator, as in :func:`read_block_model_csv`.

    Returns:
        ``{schedule period index: (nx, ny, nz) mask}`` for the periods in the file.

    Raises:
        InputError: missing columns, a period not in the schedule (line, column,
            value), and every error of the surface reader (naming the period).
    """
    table = read_csv(path, what="cave surfaces by period", decimal=decimal)
    if not table.lines:
        raise InputError(table.path, "the cave surfaces file has no rows")
    aliases = {"period": PERIOD_ALIASES, **SURFACE_ALIASES}
    found = find_columns(table, aliases, required=tuple(aliases))
    e, n, z = (parse_numbers(table, found[a]) for a in SURFACE_ALIASES)
    labels = [str(p).strip() for p in periods]
    rows_of: dict[int, list[int]] = {}
    for row, cells in enumerate(table.rows):
        text = cells[found["period"]]
        idx = next((q for q, lab in enumerate(labels) if _same_label(text, lab)), None)
        if idx is None:
            shown = ", ".join(labels[:6]) + (", ..." if len(labels) > 6 else "")
            raise table.error(
                row,
                found["period"],
                f"not a period of the draw schedule (periods: {shown})",
                text,
            )
        rows_of.setdefault(idx, []).append(row)
    return {
        q: _surface_mask(
            table,
            found,
            e,
            n,
            z,
            np.asarray(rows),
            block_model,
            missing,
            what=f" in period {labels[q]!r}",
        )
        for q, rows in sorted(rows_of.items())
    }
