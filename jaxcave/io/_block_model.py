"""Block model CSV: one row per block centroid, on a regular grid of cubic cells.

The grid (origin, cell size, shape) is inferred from the coordinates and checked:
every coordinate must be ``origin + k * cell_size`` within ``GRID_TOL`` cells, the
spacing must be the same along Easting, Northing and Elevation (jaxcave's cells are
cubic), and every block of the box must be there exactly once.
"""

from __future__ import annotations

import collections
import dataclasses
import types
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from ._table import (
    InputError,
    Table,
    find_columns,
    is_number,
    parse_numbers,
    read_csv,
)

# A coordinate is on the grid if it is within 1 % of a cell of origin + k * cell
# size: far above the rounding of exported centroids (2 decimals on a 2 m cell is
# 0.25 %), far below any real misplacement (half a cell).
GRID_TOL = 0.01

COORDINATE_ALIASES: dict[str, tuple[str, ...]] = {
    "easting": ("easting", "x", "xc", "east", "xcentre", "xcenter", "x_centre"),
    "northing": ("northing", "y", "yc", "north", "ycentre", "ycenter", "y_centre"),
    "elevation": ("elevation", "z", "zc", "elev", "rl", "zcentre", "zcenter"),
}
# Density in t/m^3 (MassFlow's SolidsDen, specific gravity) or kg/m^3; both are
# stored as the attribute ``density_kg_m3`` (the flow model's unit).
DENSITY_ALIASES: dict[str, tuple[str, ...]] = {
    "density": ("solidsden", "density", "dens", "sg", "density_t_m3"),
    "density_kg_m3": ("density_kg_m3",),
}
# MassFlow's mandatory block columns are numbers by definition, so a text cell in
# one of them is always an error (never a text code column).
MASSFLOW_NUMERIC = frozenset(
    name.lower()
    for name in (
        "CavePeriod CavePeriodDyn CavePerioDyn BlockID InSituPor MaxPor FricAng "
        "FricAngle MeanDia MeanDiaDyn PriFragA PriFragB TenStrA TenStrB UCS PercK1 "
        "PercK2 PercVMR"
    ).split()
)
_MAX_DENSITY_T_M3 = 25.0  # above any rock (native metals top out near 22 t/m^3)
# below any rock or broken rock (pumice is about 0.25 t/m^3 in bulk): a smaller
# value is a unit mistake, and tiny cell tonnes would make a cell of every gram
_MIN_DENSITY_T_M3 = 0.1
DENSITY_RANGE_KG_M3 = (_MIN_DENSITY_T_M3 * 1000.0, _MAX_DENSITY_T_M3 * 1000.0)


@dataclasses.dataclass(frozen=True, eq=False)
class BlockModelTable:
    """A block model read from CSV (host-side record, NumPy arrays).

    Axes: ``x`` = Easting, ``y`` = Northing, ``z`` = Elevation (up); arrays are
    indexed ``[i, j, k]`` and cell ``(i, j, k)`` has its centroid at
    ``origin_m + (i, j, k) * cell_size_m``.

    Attributes:
        origin_m: ``(x0, y0, z0)``, the centroid of block ``(0, 0, 0)`` in m.
        cell_size_m: edge of the cubic cells in m.
        shape: ``(nx, ny, nz)``.
        attributes: every non-coordinate column as an ``(nx, ny, nz)`` array
            (read-only): numbers as float64, text as int32 codes. Density columns
            become ``density_kg_m3``; others keep their header name.
        codes: for each text column, label -> integer code (labels sorted).
        path: the file it was read from.
    """

    origin_m: tuple[float, float, float]
    cell_size_m: float
    shape: tuple[int, int, int]
    attributes: Mapping[str, np.ndarray]
    codes: Mapping[str, Mapping[str, int]]
    path: str = ""

    def centroids(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centroid coordinates (m) along each axis: ``(nx,)``, ``(ny,)``, ``(nz,)``."""
        return tuple(
            o + self.cell_size_m * np.arange(n, dtype=np.float64)
            for o, n in zip(self.origin_m, self.shape, strict=True)
        )

    def fractional_index(self, easting, northing, elevation) -> np.ndarray:
        """``(point - origin) / cell_size`` per axis, shape ``(..., 3)``."""
        p = np.stack(np.broadcast_arrays(easting, northing, elevation), axis=-1)
        return (np.asarray(p, np.float64) - np.asarray(self.origin_m)) / (
            self.cell_size_m
        )

    def cell_index(self, easting, northing, elevation) -> np.ndarray:
        """Index ``(i, j, k)`` of the cell containing each point, shape ``(..., 3)``.

        A cell spans its centroid +- half a cell; a point on a face between two
        cells goes to the upper one; points on the outer faces of the grid (within
        ``GRID_TOL`` cells) belong to the grid.

        Raises:
            ValueError: a point lies outside the grid.
        """
        u = self.fractional_index(easting, northing, elevation)
        n = np.asarray(self.shape)
        inside = (u >= -0.5 - GRID_TOL) & (u <= n - 0.5 + GRID_TOL)
        if not np.all(inside):
            flat_u = u.reshape(-1, 3)
            bad = int(np.flatnonzero(~np.all(inside.reshape(-1, 3), axis=-1))[0])
            point = np.asarray(self.origin_m) + flat_u[bad] * self.cell_size_m
            raise ValueError(
                f"point {tuple(round(float(v), 6) for v in point)} (E, N, Elev) is "
                f"outside the grid: {self.shape} cells of {self.cell_size_m:g} m "
                f"from centroid {self.origin_m}"
            )
        return np.clip(np.floor(u + 0.5), 0, n - 1).astype(np.int64)


def _infer_spacing(values: np.ndarray) -> float | None:
    """The most common gap between sorted distinct coordinates (None if one value).

    Only values that carry at least half the median number of blocks per value
    count, and the mode is used rather than the minimum, so that a stray block
    (half a cell off) is reported as off the grid instead of halving the cell size.
    """
    scale = max(1.0, float(np.max(np.abs(values))))
    # Distinct up to float noise in exported coordinates.
    u, counts = np.unique(np.round(values / (1e-9 * scale)), return_counts=True)
    u = u * (1e-9 * scale)
    u = u[counts >= 0.5 * np.median(counts)]
    if u.size < 2:
        return None
    keys, n = np.unique(np.round(np.diff(u), 6), return_counts=True)
    return float(keys[np.argmax(n)])  # ties go to the smaller gap


def _grid_axis(table: Table, column: int, values: np.ndarray, h: float):
    """Integer index of each coordinate along one axis, and the axis origin."""
    c0 = float(np.min(values))
    r = np.mod(values - c0 + 0.5 * h, h) - 0.5 * h
    phase = float(np.median(r))
    o = c0 + phase if abs(phase) > GRID_TOL * h else c0
    k = np.round((values - o) / h)
    resid = np.abs(values - o - k * h)
    off = np.flatnonzero(resid > GRID_TOL * h)
    if off.size:
        row = int(off[0])
        raise table.error(
            row,
            column,
            f"off the grid: not origin {o:g} + k * cell size {h:g} m within "
            f"{GRID_TOL:g} cells (nearest grid value {o + k[row] * h:g})",
            table.rows[row][column],
        )
    k = k.astype(np.int64)
    kmin = int(k.min())
    return k - kmin, o + kmin * h


def _text_column(table: Table, column: int):
    cells = table.cells(column)
    if "" in cells:
        row = cells.index("")
        raise table.error(row, column, "value is missing", cells[row])
    labels = sorted(set(cells))
    lookup = {label: code for code, label in enumerate(labels)}
    codes = np.fromiter(map(lookup.__getitem__, cells), np.int32, count=len(cells))
    return codes, lookup


def _mostly_text(cells: list[str], *, slow: bool) -> bool:
    """More than half of the cells are not numbers (each label checked once).

    A column whose only non-numbers are numbers with a decimal comma (``0,5``) is
    numeric, so that it is reported rather than read as text codes.
    """
    if slow:  # the reference: every cell converted
        text = [t for t in cells if not is_number(t)]
        labels, n_text = set(text), len(text)
    else:
        counts = collections.Counter(cells)
        labels = [label for label in counts if not is_number(label)]
        n_text = sum(counts[label] for label in labels)
    if all(is_number(label.replace(",", ".")) for label in labels):
        return False  # decimal commas (or no text): reported by parse_numbers
    return 2 * n_text > len(cells)


def read_block_model_csv(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    cell_size: float | None = None,
    text_columns: Sequence[str] = (),
    _slow: bool = False,
) -> BlockModelTable:
    """Read a block model CSV (centroids on a regular grid) into arrays.

    Coordinates are matched case-insensitively by name (``Easting``/``X``/``XC``/
    ``East``, ``Northing``/``Y``/..., ``Elevation``/``Z``/``ZC``/``Elev``/``RL``).
    MassFlow's mine-block CSV reads as it is: ``SolidsDen`` (t/m^3) becomes
    ``density_kg_m3``, the other columns keep their names. See ``docs/formats.md``.

    Args:
        path: the CSV file (comma, tab or semicolon separated; ``#`` lines skipped).
        columns: choose columns by exact header name (case-insensitive) instead of
            the aliases: keys ``"easting"``, ``"northing"``, ``"elevation"``,
            ``"density"`` (t/m^3) or ``"density_kg_m3"``.
        cell_size: cell edge in m; default: inferred from the coordinate spacing.
        text_columns: columns to read as text codes even where their labels look
            like numbers. Otherwise a column is text when most of its cells are not
            numbers (then a text cell in a numeric column is an error).
        _slow: private: the reference per-cell path (same results and messages,
            about 5x slower), kept for ``benchmarks/io.py`` and the tests.

    Returns:
        A :class:`BlockModelTable`.

    Raises:
        InputError: naming the file, line, column and value of the first problem.
    """
    known = set(COORDINATE_ALIASES) | set(DENSITY_ALIASES)
    for key in columns or {}:
        if key not in known:
            raise ValueError(f"columns: unknown key {key!r}; expected one of {known}")
    table = read_csv(path, what="block model", slow=_slow)
    if not table.lines:
        raise InputError(table.path, "the block model has no blocks", line=None)
    roles = {**COORDINATE_ALIASES, **DENSITY_ALIASES}
    found = find_columns(
        table, roles, required=tuple(COORDINATE_ALIASES), override=columns
    )
    if "density" in found and "density_kg_m3" in found:
        raise table.error(None, found["density_kg_m3"], "two density columns; keep one")
    if cell_size is not None and not (np.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell_size={cell_size!r}: expected a length > 0 in m")

    axes = list(COORDINATE_ALIASES)
    coords = [parse_numbers(table, found[a], slow=_slow) for a in axes]
    h = cell_size
    if h is None:
        spacing = {a: _infer_spacing(c) for a, c in zip(axes, coords, strict=True)}
        given = {a: s for a, s in spacing.items() if s is not None}
        if not given:
            raise InputError(
                table.path,
                "a single block: the cell size cannot be inferred; pass cell_size",
            )
        h = next(iter(given.values()))  # Easting's, unless it has one value
        spacings = ", ".join(f"{b} {v:g} m" for b, v in given.items())
        for a, s in given.items():
            if abs(s - h) > GRID_TOL * h:
                raise table.error(
                    None,
                    found[a],
                    f"unequal spacing ({spacings}); jaxcave needs cubic cells "
                    "(resample the model, or pass cell_size to check against one)",
                    f"{s:g} m",
                )
    index, origin = [], []
    for a, c in zip(axes, coords, strict=True):
        k, o = _grid_axis(table, found[a], c, h)
        index.append(k)
        origin.append(o)
    shape = tuple(int(k.max()) + 1 for k in index)
    if cell_size is None:
        # Refine the size on the longest axis (exact for exactly written spacings).
        a = int(np.argmax(shape))
        if shape[a] > 1:
            h = float((coords[a].max() - coords[a].min()) / (shape[a] - 1))
    _check_coverage(table, found, axes, index, shape, origin, h)

    flat = np.ravel_multi_index(tuple(index), shape)
    attributes: dict[str, np.ndarray] = {}
    codes: dict[str, dict[str, int]] = {}
    coordinate_columns = {found[a] for a in axes}
    forced_text = {t.lower() for t in text_columns}
    for j, name in enumerate(table.header):
        if j in coordinate_columns:
            continue
        if j == found.get("density") or j == found.get("density_kg_m3"):
            values = _density(table, j, in_t_m3=j == found.get("density"), slow=_slow)
            name = "density_kg_m3"
        elif name.lower() in forced_text:
            values, lookup = _text_column(table, j)
            codes[name] = types.MappingProxyType(lookup)
        else:
            # All cells numbers: a numeric column (one conversion serves both).
            values = None if _slow else table.numeric(j)
            if values is None and (
                name.lower() not in MASSFLOW_NUMERIC
                and _mostly_text(table.cells(j), slow=_slow)
            ):
                values, lookup = _text_column(table, j)
                codes[name] = types.MappingProxyType(lookup)
            elif values is None or not np.all(np.isfinite(values)):
                values = parse_numbers(table, j, slow=_slow)
        grid = np.empty(int(np.prod(shape)), values.dtype)
        grid[flat] = values
        grid = grid.reshape(shape)
        grid.flags.writeable = False
        attributes[name] = grid
    return BlockModelTable(
        origin_m=tuple(float(o) for o in origin),
        cell_size_m=float(h),
        shape=shape,
        attributes=types.MappingProxyType(attributes),
        codes=types.MappingProxyType(codes),
        path=table.path,
    )


def _density(table: Table, column: int, *, in_t_m3: bool, slow: bool) -> np.ndarray:
    values = parse_numbers(table, column, slow=slow)
    unit = "t/m^3" if in_t_m3 else "kg/m^3"
    top = _MAX_DENSITY_T_M3 * (1.0 if in_t_m3 else 1000.0)
    bottom = _MIN_DENSITY_T_M3 * (1.0 if in_t_m3 else 1000.0)
    for row in np.flatnonzero(~((values >= bottom) & (values <= top))):
        hint = (
            "; a value in kg/m^3? name the column density_kg_m3"
            if in_t_m3 and values[row] > top
            else ""
        )
        v = values[row]
        what = (
            f"density must be > 0 and <= {top:g} {unit}{hint}"
            if not 0 < v <= top
            else f"density must be >= {bottom:g} {unit} (below any rock: a unit "
            "mistake?)"
        )
        raise table.error(int(row), column, what, table.rows[int(row)][column])
    return values * 1000.0 if in_t_m3 else values


def _check_coverage(table, found, axes, index, shape, origin, h) -> None:
    """Every block of the box exactly once: duplicates, then missing blocks."""
    flat = np.ravel_multi_index(tuple(index), shape)
    order = np.argsort(flat, kind="stable")
    sflat = flat[order]
    same = np.flatnonzero(sflat[1:] == sflat[:-1])
    if same.size:
        later = order[same + 1]
        pick = int(np.argmin(later))
        row, first = int(later[pick]), int(order[same[pick]])
        xyz = ", ".join(table.rows[row][found[a]] for a in axes)
        raise InputError(
            table.path,
            f"duplicate block: the same cell as line {table.lines[first]}",
            line=table.lines[row],
            column="/".join(table.header[found[a]] for a in axes),
            value=xyz,
        )
    total = int(np.prod(shape))
    if sflat.size < total:
        gaps = np.flatnonzero(sflat != np.arange(sflat.size))
        first_missing = int(gaps[0]) if gaps.size else int(sflat.size)
        ijk = np.unravel_index(first_missing, shape)
        xyz = ", ".join(f"{o + int(k) * h:g}" for o, k in zip(origin, ijk, strict=True))
        raise InputError(
            table.path,
            f"missing block(s): {total - sflat.size} of the {total} blocks of the "
            f"{shape[0]} x {shape[1]} x {shape[2]} grid (cell {h:g} m) are absent, "
            f"the first at cell {tuple(int(k) for k in ijk)}; the grid must be full",
            column="/".join(table.header[found[a]] for a in axes),
            value=xyz,
        )
