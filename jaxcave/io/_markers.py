"""Marker trials: installed markers and their recoveries at the drawpoints.

Two CSVs, as a mine's marker campaign records them (e.g. smart markers installed
in drill holes and detected at the drawpoints):

* installed markers, one row per marker: ``id, Easting, Northing, Elevation`` (m);
  the marker is the block containing the point;
* recoveries, one row per recovered marker: ``id, drawpoint, tonnes`` (the tonnes
  drawn from that drawpoint, since the start of the schedule, when the marker
  reported). Markers without a row were not recovered.

Every malformed input raises :class:`InputError` (one line: file, line, column,
value). Format: ``docs/formats.md``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._block_model import COORDINATE_ALIASES, BlockModelTable
from ._table import InputError, find_columns, parse_numbers, read_csv

__all__ = ["MarkerTable", "RecoveryTable", "read_markers_csv", "read_recoveries_csv"]

MARKER_ID_ALIASES = ("id", "marker", "marker_id", "markerid", "tag", "tag_id")
RECOVERY_ALIASES: dict[str, tuple[str, ...]] = {
    "id": MARKER_ID_ALIASES,
    "drawpoint": ("drawpoint", "dpname", "dp_name", "dp", "drawpoint_name"),
    "tonnes": (
        "tonnes",
        "tonnes_drawn",
        "tonnes_at_recovery",
        "cumulative_tonnes",
        "draw_t",
        "tons",
    ),
}


@dataclasses.dataclass(frozen=True)
class MarkerTable:
    """Installed markers.

    Attributes:
        path: the file.
        ids: marker ids as written.
        xyz: ``(K, 3)`` Easting, Northing, Elevation (m).
        cells: ``(K, 3)`` index ``(i, j, k)`` of the block holding each marker.
        cell_ids: ``(K,)`` flow cell id ``(i * ny + j) * nz + k`` (the marker of
            the block's parcel in :mod:`jaxcave.flow`).
    """

    path: Path
    ids: tuple[str, ...]
    xyz: np.ndarray
    cells: np.ndarray
    cell_ids: np.ndarray


@dataclasses.dataclass(frozen=True)
class RecoveryTable:
    """Recovered markers, aligned with a :class:`MarkerTable`.

    Attributes:
        path: the file.
        recovered: ``(K,)`` bool per installed marker.
        drawpoint: ``(K,)`` drawpoint index (-1 not recovered).
        tonnes: ``(K,)`` tonnes drawn from that drawpoint at recovery (NaN not
            recovered).
    """

    path: Path
    recovered: np.ndarray
    drawpoint: np.ndarray
    tonnes: np.ndarray


def read_markers_csv(
    path: str | Path, block_model: BlockModelTable, *, decimal: str | None = None
) -> MarkerTable:
    """Installed markers from a CSV (``id, Easting, Northing, Elevation``).

    Raises:
        InputError: missing columns, bad numbers, empty or duplicate ids, a point
            outside the block model.
    """
    table = read_csv(path, what="installed markers", decimal=decimal)
    if not table.lines:
        raise InputError(table.path, "the markers file has no rows")
    roles = {"id": MARKER_ID_ALIASES, **COORDINATE_ALIASES}
    found = find_columns(table, roles, required=tuple(roles))
    xyz = np.stack([parse_numbers(table, found[a]) for a in COORDINATE_ALIASES], -1)
    ids, seen = [], {}
    for row, cells in enumerate(table.rows):
        mid = cells[found["id"]]
        if not mid:
            raise table.error(row, found["id"], "empty marker id", mid)
        if mid in seen:
            raise table.error(
                row,
                found["id"],
                f"duplicate marker id (also on line {table.lines[seen[mid]]})",
                mid,
            )
        seen[mid] = row
        ids.append(mid)
    cells = np.zeros((len(ids), 3), np.int64)
    for row in range(len(ids)):
        try:
            cells[row] = block_model.cell_index(*xyz[row])
        except ValueError as e:
            raise table.error(row, found["easting"], str(e), ids[row]) from None
    _, ny, nz = block_model.shape
    cid = (cells[:, 0] * ny + cells[:, 1]) * nz + cells[:, 2]
    return MarkerTable(table.path, tuple(ids), xyz, cells, cid)


def read_recoveries_csv(
    path: str | Path,
    markers: MarkerTable,
    drawpoint_names: Sequence[str],
    *,
    decimal: str | None = None,
) -> RecoveryTable:
    """Marker recoveries from a CSV (``id, drawpoint, tonnes``), aligned with the
    installed markers.

    Raises:
        InputError: missing columns, an id not installed, a duplicate recovery,
            an unknown drawpoint, tonnes not finite or negative.
    """
    table = read_csv(path, what="marker recoveries", decimal=decimal)
    found = find_columns(table, RECOVERY_ALIASES, required=tuple(RECOVERY_ALIASES))
    K = len(markers.ids)
    index = {m: q for q, m in enumerate(markers.ids)}
    names = {n: d for d, n in enumerate(drawpoint_names)}
    rec = np.zeros(K, bool)
    dp = np.full(K, -1, np.int64)
    t = np.full(K, np.nan)
    line_of = {}
    tonnes = parse_numbers(table, found["tonnes"]) if table.lines else np.zeros(0)
    for row, cells in enumerate(table.rows):
        mid = cells[found["id"]]
        if mid not in index:
            raise table.error(
                row,
                found["id"],
                f"not an installed marker ({Path(markers.path).name})",
                mid,
            )
        q = index[mid]
        if rec[q]:
            raise table.error(
                row,
                found["id"],
                f"marker recovered twice (also on line {table.lines[line_of[q]]})",
                mid,
            )
        name = cells[found["drawpoint"]]
        if name not in names:
            shown = ", ".join(list(names)[:6]) + (", ..." if len(names) > 6 else "")
            raise table.error(
                row, found["drawpoint"], f"unknown drawpoint (known: {shown})", name
            )
        v = tonnes[row]
        if not np.isfinite(v) or v < 0:
            raise table.error(
                row,
                found["tonnes"],
                "expected tonnes drawn >= 0",
                cells[found["tonnes"]],
            )
        rec[q], dp[q], t[q], line_of[q] = True, names[name], v, row
    return RecoveryTable(table.path, rec, dp, t)
