"""Cave shape from a surface: the elevation of the cave back on the plan grid.

The CSV has one row per plan cell of the block model (``Easting, Northing,
Elevation``, the elevation of the cave back above that column of blocks). A cell
is caved when its centroid lies strictly below the surface there.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ._block_model import COORDINATE_ALIASES, GRID_TOL, BlockModelTable
from ._table import InputError, find_columns, parse_numbers, read_csv

SURFACE_ALIASES: dict[str, tuple[str, ...]] = {
    "easting": COORDINATE_ALIASES["easting"],
    "northing": COORDINATE_ALIASES["northing"],
    "elevation": (
        *COORDINATE_ALIASES["elevation"],
        "cave_back",
        "caveback",
        "surface",
        "surface_elevation",
    ),
}


def read_cave_surface_csv(
    path: str | Path,
    block_model: BlockModelTable,
    *,
    missing: float | None = None,
    decimal: str | None = None,
) -> np.ndarray:
    """Cave mask from a CSV of cave-back elevations on the block model's plan grid.

    Args:
        path: CSV with ``Easting, Northing, Elevation`` (m) per plan cell; the
            plan coordinates must be block-model centroids (within ``GRID_TOL``
            cells).
        block_model: gives the grid (origin, cell size, shape).
        missing: cave-back elevation (m) for plan cells absent from the file, e.g.
            ``-numpy.inf`` for "not caved". Default None: a missing plan cell is
            an error.
        decimal: the decimal separator, as in :func:`read_block_model_csv`.

    Returns:
        Boolean ``(nx, ny, nz)`` array: ``True`` where the cell centroid's elevation
        is below the surface of its column.

    Raises:
        InputError: missing columns, bad numbers, plan coordinates off the grid or
            outside it, duplicate or (with ``missing=None``) missing plan cells.
    """
    table = read_csv(path, what="cave surface", decimal=decimal)
    if not table.lines:
        raise InputError(table.path, "the cave surface has no rows")
    found = find_columns(table, SURFACE_ALIASES, required=tuple(SURFACE_ALIASES))
    e, n, z = (parse_numbers(table, found[a]) for a in SURFACE_ALIASES)
    return _surface_mask(table, found, e, n, z, np.arange(len(table.lines)),
                         block_model, missing)  # fmt: skip


def _surface_mask(table, found, e, n, z, rows, block_model, missing, what=""):
    """The mask of the surface given by the table rows ``rows`` (indices)."""
    e, n, z = e[rows], n[rows], z[rows]
    u = block_model.fractional_index(e, n, np.zeros_like(e))[:, :2]
    k = np.round(u)
    nx, ny, nz = block_model.shape
    for a, axis in enumerate(("easting", "northing")):
        size = block_model.shape[a]
        for row in np.flatnonzero(np.abs(u[:, a] - k[:, a]) > GRID_TOL):
            row = rows[row]
            raise table.error(
                int(row),
                found[axis],
                "not on the block model's plan grid (centroid "
                f"{block_model.origin_m[a]:g} + k * {block_model.cell_size_m:g} m)",
                table.rows[int(row)][found[axis]],
            )
        for row in np.flatnonzero((k[:, a] < 0) | (k[:, a] >= size)):
            row = rows[row]
            raise table.error(
                int(row),
                found[axis],
                f"outside the block model ({size} cells along {axis})",
                table.rows[int(row)][found[axis]],
            )
    i, j = k[:, 0].astype(np.int64), k[:, 1].astype(np.int64)
    surface = np.full((nx, ny), np.nan)
    first_line = np.full((nx, ny), -1)
    for r, row in enumerate(rows):
        if first_line[i[r], j[r]] >= 0:
            raise table.error(
                int(row),
                found["easting"],
                "duplicate plan cell" + what + " (also on line "
                f"{table.lines[first_line[i[r], j[r]]]})",
                f"{table.rows[row][found['easting']]}, "
                f"{table.rows[row][found['northing']]}",
            )
        first_line[i[r], j[r]] = row
        surface[i[r], j[r]] = z[r]
    absent = np.isnan(surface)
    if np.any(absent):
        if missing is None:
            ai, aj = (int(v) for v in np.argwhere(absent)[0])
            xs, ys, _ = block_model.centroids()
            raise InputError(
                table.path,
                f"missing plan cell(s){what}: {int(absent.sum())} of the {nx} x "
                f"{ny} plan cells have no elevation, the first at cell "
                f"{(ai, aj)}; pass missing= to fill them",
                column="/".join(
                    table.header[found[a]] for a in ("easting", "northing")
                ),
                value=f"{xs[ai]:g}, {ys[aj]:g}",
            )
        surface[absent] = missing
    zc = block_model.centroids()[2]
    return zc[None, None, :] < surface[:, :, None]
