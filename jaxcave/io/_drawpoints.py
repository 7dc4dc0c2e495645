"""Drawpoints CSV: ``DPName, Easting, Northing, Elevation[, Drawbell]``.

This is the layout of MassFlow's ``drawpoint import`` file (``DPName, Easting,
Northing, Elevation, DBID, DBType``) and of a PCBC drawpoint export; extra columns
(``DBType``) are ignored. With a block model, each drawpoint gets the index of the
cell that contains it.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._block_model import COORDINATE_ALIASES, GRID_TOL, BlockModelTable
from ._table import InputError, find_columns, parse_numbers, read_csv

DRAWPOINT_ALIASES: dict[str, tuple[str, ...]] = {
    "name": ("dpname", "dp_name", "drawpoint", "drawpoint_name", "name", "dp", "dpid"),
    **COORDINATE_ALIASES,
    "drawbell": ("drawbell", "dbid", "drawbell_id", "db", "bell"),
}


@dataclasses.dataclass(frozen=True)
class DrawpointRecord:
    """One drawpoint as read from CSV.

    Attributes:
        name: unique drawpoint name (``DPName``).
        easting_m, northing_m, elevation_m: its coordinates in m.
        drawbell: drawbell id as written (MassFlow ``DBID``), or None.
        cell: ``(i, j, k)`` of the block-model cell containing it, when read with a
            block model; else None.
    """

    name: str
    easting_m: float
    northing_m: float
    elevation_m: float
    drawbell: str | None = None
    cell: tuple[int, int, int] | None = None


def read_drawpoints_csv(
    path: str | Path,
    block_model: BlockModelTable | None = None,
    *,
    max_offset_cells: float | None = None,
    decimal: str | None = None,
) -> list[DrawpointRecord]:
    """Read a drawpoints CSV (MassFlow / PCBC layout) into records.

    Columns are matched by name, case-insensitively: ``DPName`` (or ``Name``,
    ``Drawpoint``...), ``Easting``/``Northing``/``Elevation`` (same aliases as the
    block model), optional ``Drawbell``/``DBID``.

    Args:
        path: the CSV file.
        block_model: if given, each drawpoint must lie inside its grid and the
            record carries the index of the cell containing it (a cell spans its
            centroid +- half a cell).
        max_offset_cells: with a block model, also require each coordinate to lie
            within this many cells of its cell's centroid (e.g. ``0.01`` for files
            whose drawpoints are written at block centroids). Default: anywhere in
            the cell.
        decimal: the decimal separator, as in :func:`read_block_model_csv`.

    Returns:
        The drawpoints in file order.

    Raises:
        InputError: missing columns, bad numbers, empty or duplicate names, a
            drawpoint outside the grid or off its centroid.
    """
    table = read_csv(path, what="drawpoints", decimal=decimal)
    if not table.lines:
        raise InputError(table.path, "the drawpoints file has no drawpoints")
    found = find_columns(
        table, DRAWPOINT_ALIASES, required=("name", *COORDINATE_ALIASES)
    )
    axes = tuple(COORDINATE_ALIASES)
    xyz = np.stack([parse_numbers(table, found[a]) for a in axes], axis=-1)
    names = table.cells(found["name"])
    seen: dict[str, int] = {}
    for row, name in enumerate(names):
        if name == "":
            raise table.error(row, found["name"], "empty drawpoint name", name)
        if name in seen:
            raise table.error(
                row,
                found["name"],
                f"duplicate drawpoint name (also on line {table.lines[seen[name]]})",
                name,
            )
        seen[name] = row
    cells = _locate(table, found, axes, xyz, block_model, max_offset_cells)
    bells = table.cells(found["drawbell"]) if "drawbell" in found else None
    return [
        DrawpointRecord(
            name=names[row],
            easting_m=float(xyz[row, 0]),
            northing_m=float(xyz[row, 1]),
            elevation_m=float(xyz[row, 2]),
            drawbell=(bells[row] or None) if bells is not None else None,
            cell=cells[row],
        )
        for row in range(len(names))
    ]


def _locate(
    table, found, axes: Sequence[str], xyz, block_model, max_offset
) -> list[tuple[int, int, int] | None]:
    if block_model is None:
        return [None] * xyz.shape[0]
    u = block_model.fractional_index(xyz[:, 0], xyz[:, 1], xyz[:, 2])
    n = np.asarray(block_model.shape)
    outside = (u < -0.5 - GRID_TOL) | (u > n - 0.5 + GRID_TOL)
    index = np.clip(np.floor(u + 0.5), 0, n - 1).astype(np.int64)
    offset = np.abs(u - index)
    off = np.zeros_like(outside) if max_offset is None else offset > max_offset
    h = block_model.cell_size_m
    centroids = block_model.centroids()
    for row in range(xyz.shape[0]):
        name = table.rows[row][found["name"]]
        for a, axis in enumerate(axes):
            c = centroids[a]
            if outside[row, a]:
                raise table.error(
                    row,
                    found[axis],
                    f"drawpoint {name!r} is outside the block model: {axis} spans "
                    f"{c[0] - 0.5 * h:g} to {c[-1] + 0.5 * h:g} m",
                    table.rows[row][found[axis]],
                )
            if off[row, a]:
                raise table.error(
                    row,
                    found[axis],
                    f"drawpoint {name!r} is off the grid: {offset[row, a]:.3g} cells "
                    f"from the nearest centroid {c[index[row, a]]:g}, more than "
                    f"max_offset_cells={max_offset:g}",
                    table.rows[row][found[axis]],
                )
    return [tuple(int(v) for v in ijk) for ijk in index]
