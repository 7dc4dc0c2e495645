"""Block model CSV: one row per block (or sub-block) centroid, on a grid of cubic cells.

The grid (origin, cell size, shape) is inferred from the coordinates and checked:
every coordinate must be ``origin + k * cell_size`` within ``GRID_TOL`` cells, the
spacing must be the same along Easting, Northing and Elevation (jaxcave's cells are
cubic), and no block may appear twice.

Real exports (MassFlow, PCBC, GEMS) are *sparse*: only the blocks that exist are
written. Absent blocks are kept as absent (``BlockModelTable.present``); what they
become in a flow model (air above a plan column's highest block, a scenario rule
below it) is the runner's choice, not the reader's. Missing values (empty cells,
``NaN`` and the sentinels ``-99`` and ``-999``) in attribute columns are read as NaN
and counted per column (``BlockModelTable.missing``). With block-size columns
(``XINC``/``YINC``/``ZINC``, ``DX``/``DY``/``DZ``, ...) sub-blocks are aggregated
to the parent (flow) cells: tonnes summed, attributes tonnage-weighted over the
sub-blocks that have a value, the material of most tonnes. A model whose axes are
turned (``bearing_deg``) is read in its own frame.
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
    parse_number,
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
# Block sizes of sub-blocked exports (Datamine XINC, Vulcan/GEMS DX, ...), in m.
SIZE_ALIASES: dict[str, tuple[str, ...]] = {
    "size_x": ("xinc", "dx", "xsize", "size_x", "x_size", "xlen"),
    "size_y": ("yinc", "dy", "ysize", "size_y", "y_size", "ylen"),
    "size_z": ("zinc", "dz", "zsize", "size_z", "z_size", "zlen"),
}
# The most cells a block model's bounding box may hold: 2^30 (about 1.07e9), i.e.
# 8.6 GB for each float64 attribute of the box. The full El Salvador grid of the
# thesis is 145 x 205 x 400 = 1.2e7 cells; a box far larger is almost always one
# block with a wrong coordinate (a missing decimal point, another datum), and the
# arrays would not fit in memory anyway. Checked before any box-sized allocation.
MAX_BOX_CELLS = 2**30
# The largest magnitude of a numeric attribute (grade, UCS, price, id ...): no
# block property comes near 1e20, and below it the flow's tonnage-weighted sums
# (tonnes x value over every cell drawn; under 1e15 t in any model) stay below
# 1e35, finite in float32 (3.4e38) as in float64. A larger value is a damaged or
# mistyped cell, and would make report cells inf.
MAX_ATTRIBUTE_ABS = 1e20
# The absent-value sentinels of planning packages (MassFlow and GEMS write -99,
# Datamine and Vulcan exports often -999); empty cells and NaN are missing too.
MISSING_VALUES = (-99.0, -999.0)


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
        present: ``(nx, ny, nz)`` mask of the cells the file has a block (or a
            sub-block) in; absent cells hold NaN (numbers) and -1 (text codes).
            None: every cell is present.
        missing: numeric column -> number of rows (blocks or sub-blocks) whose
            value was missing (empty, NaN, or one of the ``missing_values``
            sentinels); those rows are left out of the cell's tonnage-weighted
            value, and a cell with no value at all holds NaN.
        n_rows: data rows read.
        n_subblocked: cells made of more than one row (sub-blocks), 0 for a
            model without block-size columns.
        coverage: sub-block models: fraction of each cell's volume covered by
            its sub-blocks (0 where absent); None otherwise (whole blocks).
        bearing_deg: bearing (degrees clockwise from grid north) of the model's
            y axis; 0 for a model whose axes are Easting and Northing. The
            coordinates of the arrays (``origin_m``, :meth:`centroids`) are in the
            model frame (see :meth:`to_model_frame`).
        resampled: the blocks did not fit cubic cells of the stated
            ``cell_size`` (non-cubic blocks, sub-blocks across cells) and were
            split into the cells they overlap, by volume (``docs/formats.md``).
    """

    origin_m: tuple[float, float, float]
    cell_size_m: float
    shape: tuple[int, int, int]
    attributes: Mapping[str, np.ndarray]
    codes: Mapping[str, Mapping[str, int]]
    path: str = ""
    present: np.ndarray | None = None
    missing: Mapping[str, int] = dataclasses.field(default_factory=dict)
    n_rows: int = 0
    n_subblocked: int = 0
    coverage: np.ndarray | None = None
    bearing_deg: float = 0.0
    resampled: bool = False

    @property
    def n_absent(self) -> int:
        """Cells of the box the file has no block in."""
        if self.present is None:
            return 0
        return int(self.present.size - self.present.sum())

    def to_model_frame(self, easting, northing):
        """World ``(Easting, Northing)`` in m to model-frame ``(x, y)`` in m.

        The model's y axis has bearing ``bearing_deg`` and its x axis
        ``bearing_deg + 90``; both frames share the world origin (0, 0), so an
        unrotated model's frame is the world's.
        """
        return _rotate(easting, northing, self.bearing_deg)

    def centroids(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Centroid coordinates (m) along each axis: ``(nx,)``, ``(ny,)``, ``(nz,)``."""
        return tuple(
            o + self.cell_size_m * np.arange(n, dtype=np.float64)
            for o, n in zip(self.origin_m, self.shape, strict=True)
        )

    def fractional_index(self, easting, northing, elevation) -> np.ndarray:
        """``(point - origin) / cell_size`` per axis, shape ``(..., 3)``; the point in
        world coordinates (turned into the model frame first)."""
        x, y = self.to_model_frame(easting, northing)
        p = np.stack(np.broadcast_arrays(x, y, elevation), axis=-1)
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


def _rotate(easting, northing, bearing_deg: float):
    if bearing_deg == 0.0:
        return np.asarray(easting, np.float64), np.asarray(northing, np.float64)
    t = np.deg2rad(bearing_deg)
    e, n = np.asarray(easting, np.float64), np.asarray(northing, np.float64)
    return e * np.cos(t) - n * np.sin(t), e * np.sin(t) + n * np.cos(t)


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


def _grid_axis(
    table: Table, column: int, values: np.ndarray, h: float, rows=None, note=""
):
    """Integer index of each coordinate along one axis, and the axis origin.

    ``rows``: the data-row index of each value (default: all rows in order), for
    the error message; ``note`` is appended to it (the model frame of a turned
    model)."""
    c0 = float(np.min(values))
    r = np.mod(values - c0 + 0.5 * h, h) - 0.5 * h
    phase = float(np.median(r))
    o = c0 + phase if abs(phase) > GRID_TOL * h else c0
    k = np.round((values - o) / h)
    resid = np.abs(values - o - k * h)
    off = np.flatnonzero(resid > GRID_TOL * h)
    if off.size:
        i = int(off[0])
        row = i if rows is None else int(rows[i])
        raise table.error(
            row,
            column,
            f"off the grid: not origin {o:g} + k * cell size {h:g} m within "
            f"{GRID_TOL:g} cells (nearest grid value {o + k[i] * h:g}){note}",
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
    # empty cells are missing values, neither text nor numbers
    if slow:  # the reference: every cell converted
        text = [t for t in cells if t != "" and not is_number(t)]
        labels, n_text = set(text), len(text)
        n_filled = sum(t != "" for t in cells)
    else:
        counts = collections.Counter(cells)
        labels = [lab for lab in counts if lab != "" and not is_number(lab)]
        n_text = sum(counts[label] for label in labels)
        n_filled = len(cells) - counts.get("", 0)
    if all(is_number(label.replace(",", ".")) for label in labels):
        return False  # decimal commas (or no text): reported by parse_numbers
    return 2 * n_text > n_filled


def read_block_model_csv(
    path: str | Path,
    *,
    columns: Mapping[str, str] | None = None,
    cell_size: float | None = None,
    text_columns: Sequence[str] = (),
    missing_values: Sequence[float] = MISSING_VALUES,
    full: bool = False,
    bearing_deg: float = 0.0,
    decimal: str | None = None,
    _slow: bool = False,
) -> BlockModelTable:
    """Read a block model CSV (block or sub-block centroids) into arrays.

    Coordinates are matched case-insensitively by name (``Easting``/``X``/``XC``/
    ``East``, ``Northing``/``Y``/..., ``Elevation``/``Z``/``ZC``/``Elev``/``RL``).
    MassFlow's mine-block CSV reads as it is: ``SolidsDen`` (t/m^3) becomes
    ``density_kg_m3``, the other columns keep their names. Sparse files (only the
    blocks that exist) read as they are: absent cells are marked in ``present``.
    With block-size columns (``XINC``, ``DX``, ``XSize``, ... for each axis, m)
    every row is a sub-block of a flow cell of the largest block size; the cell
    gets the summed tonnes (its density is tonnes / cell volume, so in-situ tonnes
    are kept exactly), tonnage-weighted attributes and the text label of most
    tonnes. See ``docs/formats.md``.

    Args:
        path: the CSV file (comma, tab or semicolon separated; ``#`` lines skipped).
        columns: choose columns by exact header name (case-insensitive) instead of
            the aliases: keys ``"easting"``, ``"northing"``, ``"elevation"``,
            ``"density"`` (t/m^3), ``"density_kg_m3"``, ``"size_x"``, ``"size_y"``,
            ``"size_z"``.
        cell_size: cell edge in m; default: inferred from the coordinate spacing
            (or the largest block size of a sub-blocked model).
        text_columns: columns to read as text codes even where their labels look
            like numbers. Otherwise a column is text when most of its cells are not
            numbers (then a text cell in a numeric column is an error).
        missing_values: numbers that mean "no value" in attribute columns (default
            -99 and -999); empty cells and NaN always do. Density and coordinates
            never take missing values.
        full: require every block of the box (a dense model): an absent block is
            then an error naming the first one.
        bearing_deg: bearing (degrees clockwise from grid north) of the model's y
            axis, for a model whose axes are turned from Easting/Northing; the
            file's world coordinates are turned into the model frame
            (:meth:`BlockModelTable.to_model_frame`) before gridding.
        decimal: the decimal separator (``docs/formats.md``): None reads
            decimal commas in semicolon-separated files only; ``","`` in any
            file not separated by commas; ``"."`` never.
        _slow: private: the reference per-cell path (same results and messages,
            about 5x slower), kept for ``benchmarks/io.py`` and the tests.

    Returns:
        A :class:`BlockModelTable`.

    Raises:
        InputError: naming the file, line, column and value of the first problem.
    """
    known = set(COORDINATE_ALIASES) | set(DENSITY_ALIASES) | set(SIZE_ALIASES)
    for key in columns or {}:
        if key not in known:
            raise ValueError(f"columns: unknown key {key!r}; expected one of {known}")
    if not (np.isfinite(bearing_deg)):
        raise ValueError(f"bearing_deg={bearing_deg!r}: expected a finite angle")
    sentinels = np.asarray([float(v) for v in missing_values], np.float64)
    table = read_csv(path, what="block model", slow=_slow, decimal=decimal)
    if not table.lines:
        raise InputError(table.path, "the block model has no blocks", line=None)
    roles = {**COORDINATE_ALIASES, **DENSITY_ALIASES, **SIZE_ALIASES}
    found = find_columns(
        table, roles, required=tuple(COORDINATE_ALIASES), override=columns
    )
    if "density" in found and "density_kg_m3" in found:
        raise table.error(None, found["density_kg_m3"], "two density columns; keep one")
    sizes_given = [r for r in SIZE_ALIASES if r in found]
    if sizes_given and len(sizes_given) != 3:
        lacking = [r for r in SIZE_ALIASES if r not in found]
        raise table.error(
            None,
            found[sizes_given[0]],
            f"block sizes given for {', '.join(sizes_given)} but not for "
            f"{', '.join(lacking)}; give a size column for every axis",
        )
    if cell_size is not None and not (np.isfinite(cell_size) and cell_size > 0):
        raise ValueError(f"cell_size={cell_size!r}: expected a length > 0 in m")

    axes = list(COORDINATE_ALIASES)
    coords = [parse_numbers(table, found[a], slow=_slow) for a in axes]
    note = ""
    if bearing_deg != 0.0:
        coords[0], coords[1] = _rotate(coords[0], coords[1], bearing_deg)
        note = f" (in the model frame at bearing {bearing_deg:g} deg)"
    piece_row = None  # resampled: the row of each piece (a row's part in a cell)
    grid = None
    if sizes_given:
        sizes = [_sizes(table, found[r], slow=_slow) for r in SIZE_ALIASES]
        grid = _sub_block_grid(
            table, found, axes, coords, sizes, cell_size, fits=cell_size is None
        )
    else:
        sizes = None
        spacing = _unequal_spacing(coords) if cell_size is not None else None
        if spacing is not None:  # blocks of a x b x c m onto cubic cells
            sizes = _block_sizes(table, found, axes, coords, spacing, note)
        else:
            grid = _block_grid(table, found, axes, coords, cell_size, note, full)
    if grid is None:  # blocks that do not fit the cells: split by volume
        index, origin, h, piece_row, volume = _resample(coords, sizes, cell_size)
    else:
        index, origin, h = grid
    shape = tuple(int(k.max()) + 1 for k in index)
    _check_box(table, found, axes, index, shape, h, piece_row)
    flat = np.ravel_multi_index(tuple(index), shape)
    n_cells = int(np.prod(shape))
    if sizes is None:
        _check_duplicates(table, found, axes, flat)
        volume = np.full(flat.size, h**3)
    elif piece_row is None:
        volume = sizes[0] * sizes[1] * sizes[2]

    def expand(row_values):
        return row_values if piece_row is None else row_values[piece_row]

    counts = np.bincount(flat, minlength=n_cells)
    present = counts > 0
    single = bool(np.all(counts <= 1))
    if full and not present.all():
        _missing_blocks(table, found, axes, present, shape, origin, h)

    # weights of the tonnage-weighted aggregation: tonnes, or volume without density
    density_col = found.get("density", found.get("density_kg_m3"))
    rho = None
    if density_col is not None:
        rho = _density(table, density_col, in_t_m3="density" in found, slow=_slow)
        rho = expand(rho)
    weight = volume * (1.0 if rho is None else rho)
    covered = np.bincount(flat, weights=volume, minlength=n_cells) / h**3
    if sizes is not None:
        _check_overlap(table, found, axes, flat, covered, h, piece_row)

    attributes: dict[str, np.ndarray] = {}
    codes: dict[str, dict[str, int]] = {}
    missing: dict[str, int] = {}
    skip = {found[a] for a in axes} | {found[r] for r in sizes_given}
    forced_text = {t.lower() for t in text_columns}
    for j, name in enumerate(table.header):
        if j in skip:
            continue
        if j == density_col:
            if sizes is None:
                grid = np.full(n_cells, np.nan)
                grid[flat] = rho  # whole blocks: the density as written
            else:
                # tonnes / cell volume: the cell keeps its sub-blocks' tonnes
                t = np.bincount(flat, weights=volume * rho, minlength=n_cells)
                grid = np.where(present, t / h**3, np.nan)
            attributes["density_kg_m3"] = _freeze(grid, shape)
            continue
        if name.lower() in forced_text:
            values, lookup = _text_column(table, j)
        else:
            values = None if _slow else table.numeric(j)
            lookup = None
            if values is None and (
                name.lower() not in MASSFLOW_NUMERIC
                and _mostly_text(table.cells(j), slow=_slow)
            ):
                values, lookup = _text_column(table, j)
            elif values is None or not np.all(np.isfinite(values)):
                values = _numbers_or_missing(table, j, slow=_slow)
        values = expand(values)
        if lookup is not None:
            codes[name] = types.MappingProxyType(lookup)
            if single:
                grid = np.full(n_cells, -1, np.int32)
                grid[flat] = values  # one row per cell: its label
            else:
                grid = _majority(flat, values, weight, n_cells, len(lookup))
        else:
            absent = ~np.isfinite(values)
            if sentinels.size:
                absent |= np.isin(values, sentinels)
            if absent.any():
                # rows (blocks), not the pieces of a resampled block
                missing[name] = int(
                    absent.sum()
                    if piece_row is None
                    else absent[_first_piece(piece_row)].sum()
                )
                values = np.where(absent, np.nan, values)
            _check_magnitude(table, j, values, piece_row)
            grid = _weighted_mean(flat, values, weight, n_cells, counts)
        attributes[name] = _freeze(grid, shape)
    if not present.all() or sizes is not None:
        present_grid = _freeze(present, shape)
    else:
        present_grid = None
    return BlockModelTable(
        origin_m=tuple(float(o) for o in origin),
        cell_size_m=float(h),
        shape=shape,
        attributes=types.MappingProxyType(attributes),
        codes=types.MappingProxyType(codes),
        path=table.path,
        present=present_grid,
        missing=types.MappingProxyType(missing),
        n_rows=len(table.lines),
        n_subblocked=0 if sizes is None else int((counts > 1).sum()),
        coverage=None if sizes is None else _freeze(covered, shape),
        bearing_deg=float(bearing_deg),
        resampled=piece_row is not None,
    )


def _check_magnitude(table, column: int, values: np.ndarray, piece_row=None) -> None:
    """Refuse a numeric attribute beyond :data:`MAX_ATTRIBUTE_ABS` (NaN: missing;
    ``piece_row``: the row of each value of a resampled model)."""
    with np.errstate(invalid="ignore"):
        big = np.flatnonzero(np.abs(values) > MAX_ATTRIBUTE_ABS)
    if big.size:
        row = int(big[0] if piece_row is None else piece_row[big[0]])
        raise table.error(
            row,
            column,
            f"magnitude above {MAX_ATTRIBUTE_ABS:g}: no block attribute is that "
            "large (a damaged or mistyped cell?), and tonnage-weighted means of it "
            "would overflow",
            table.rows[row][column],
        )


def _check_box(table, found, axes, index, shape, h, piece_row=None) -> None:
    """Refuse a bounding box of more than :data:`MAX_BOX_CELLS` cells, naming the
    block farthest from the others (before anything box-sized is allocated;
    ``piece_row``: the row of each index of a resampled model)."""
    total = 1
    for n in shape:
        total *= int(n)  # Python ints: no overflow however far the block is
    if total <= MAX_BOX_CELLS:
        return
    # the block farthest (in cells) from the median block along the longest axis
    a = int(np.argmax(shape))
    k = index[a]
    row = int(np.argmax(np.abs(k - np.median(k))))
    if piece_row is not None:
        row = int(piece_row[row])
    xyz = ", ".join(table.rows[row][found[b]] for b in axes)
    extent = " x ".join(str(int(n)) for n in shape)
    raise InputError(
        table.path,
        f"the blocks span a box of {extent} = {total:.3g} cells of {h:g} m, more "
        f"than the {MAX_BOX_CELLS:.3g} jaxcave can hold; the block farthest from "
        f"the others along {table.header[found[axes[a]]]} is this one (a wrong "
        "coordinate?)",
        line=table.lines[row],
        column="/".join(table.header[found[b]] for b in axes),
        value=xyz,
    )


def _first_piece(piece_row: np.ndarray) -> np.ndarray:
    """The first piece of each row (pieces are in row order)."""
    return np.flatnonzero(np.r_[True, piece_row[1:] != piece_row[:-1]])


def _unequal_spacing(coords) -> list[float] | None:
    """The spacing per axis where it differs between axes (else None)."""
    spacing = [_infer_spacing(c) for c in coords]
    given = [s for s in spacing if s is not None]
    if not given or all(abs(s - given[0]) <= GRID_TOL * given[0] for s in given):
        return None
    return spacing


def _block_sizes(table, found, axes, coords, spacing, note):
    """Whole blocks of unequal spacing: each axis's spacing is its block size
    (every coordinate on its own axis's grid)."""
    sizes = []
    for a, c, s in zip(axes, coords, spacing, strict=True):
        if s is None:
            raise table.error(
                None,
                found[a],
                "one block along this axis and unequal spacing along the others: "
                "its block size is unknown; give block-size columns (XINC, YINC, "
                "ZINC)",
            )
        _grid_axis(table, found[a], c, s, note=note)
        sizes.append(np.full(c.shape, s))
    return sizes


def _resample(coords, sizes, h: float):
    """Blocks of any size on cubic cells of ``h`` m: each block split into the
    cells it overlaps, the volume of each part by the overlap.

    The grid's corner is the model's lowest corner on each axis. A block face
    within ``GRID_TOL`` cells of a cell face is taken to be on it (exported
    coordinates are rounded). The parts of a block are fractions of its volume
    that sum to 1 (to round-off), so the tonnes and metal of every block are kept.

    Returns:
        ``(index, origin, h, piece_row, piece_volume)``: the cell of each part per
        axis, the centroid of cell (0, 0, 0), the cell size, the row each part is
        of (in row order), and its volume in m^3.
    """
    n = coords[0].size
    cells, fracs, origin = [], [], []
    for c, s in zip(coords, sizes, strict=True):
        lo, hi = c - s / 2, c + s / 2
        corner = float(lo.min())
        ulo, uhi = (lo - corner) / h, (hi - corner) / h
        for u in (ulo, uhi):
            r = np.round(u)
            u[np.abs(u - r) <= GRID_TOL] = r[np.abs(u - r) <= GRID_TOL]
        k0 = np.floor(ulo).astype(np.int64)
        k1 = np.maximum(np.ceil(uhi).astype(np.int64), k0 + 1)
        k = k0[:, None] + np.arange(int((k1 - k0).max()))[None, :]
        length = np.clip(
            np.minimum(uhi[:, None], k + 1) - np.maximum(ulo[:, None], k), 0.0, None
        )
        total = length.sum(axis=1)
        length[total == 0, 0] = 1.0  # a block thinner than the snapping: one cell
        cells.append(k)
        fracs.append(length / length.sum(axis=1, keepdims=True))
        origin.append(corner + h / 2)
    (kx, fx), (ky, fy), (kz, fz) = zip(cells, fracs, strict=True)
    frac = fx[:, :, None, None] * fy[:, None, :, None] * fz[:, None, None, :]
    keep = frac > 0
    shape = frac.shape
    piece_row = np.broadcast_to(np.arange(n)[:, None, None, None], shape)[keep]
    index = [
        np.broadcast_to(kx[:, :, None, None], shape)[keep],
        np.broadcast_to(ky[:, None, :, None], shape)[keep],
        np.broadcast_to(kz[:, None, None, :], shape)[keep],
    ]
    volume = (sizes[0] * sizes[1] * sizes[2])[piece_row] * frac[keep]
    return index, origin, float(h), piece_row, volume


def _freeze(values: np.ndarray, shape) -> np.ndarray:
    grid = np.asarray(values).reshape(shape)
    grid.flags.writeable = False
    return grid


def _block_grid(table, found, axes, coords, cell_size, note, full=False):
    """Whole blocks: the cell size (given or inferred), indices and origin."""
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
                    f"unequal spacing ({spacings}); jaxcave needs cubic cells: "
                    "pass cell_size (block_model.cell_size_m) to split the blocks "
                    "into cubic cells of that size, by volume",
                    f"{s:g} m",
                )
    index, origin = [], []
    for a, c in zip(axes, coords, strict=True):
        k, o = _grid_axis(table, found[a], c, h, note=note)
        index.append(k)
        origin.append(o)
        if cell_size is not None and not full:  # full=True: "missing blocks"
            _check_not_too_fine(table, found[a], k, h)
    if cell_size is None:
        # Refine the size on the longest axis (exact for exactly written spacings).
        a = int(np.argmax([int(k.max()) + 1 for k in index]))
        n = int(index[a].max()) + 1
        if n > 1:
            lo = coords[a][index[a] == 0][0]
            hi = coords[a][index[a] == n - 1][0]
            h = float((hi - lo) / (n - 1))
    return index, origin, h


def _check_not_too_fine(table, column, k, h) -> None:
    """A given cell size that divides the blocks' spacing would read a full model as
    a sparse one with most cells absent: refuse it."""
    u = np.unique(k)
    if u.size < 2:
        return
    step = int(np.gcd.reduce(np.diff(u)))
    if step > 1:
        raise table.error(
            None,
            column,
            f"every block is a multiple of {step} cells from the next along this "
            f"axis: the blocks are {step * h:g} m apart, so cell_size={h:g} m is too "
            "small (it would leave most cells absent)",
            f"{h:g} m",
        )


def _sizes(table, column, *, slow):
    values = parse_numbers(table, column, slow=slow)
    bad = np.flatnonzero(~(values > 0))
    if bad.size:
        row = int(bad[0])
        raise table.error(
            row, column, "block size must be > 0 m", table.rows[row][column]
        )
    return values


def _sub_block_grid(table, found, axes, coords, sizes, cell_size, *, fits=True):
    """Sub-blocks: the flow cell (the largest block, cubic), each row's cell and the
    grid origin; a sub-block must lie inside one flow cell (``fits=False``: None
    where one does not, or the largest blocks are off the cells: resample)."""
    names = list(SIZE_ALIASES)
    if cell_size is None:
        tops = [float(s.max()) for s in sizes]
        h = tops[0]
        if any(abs(t - h) > GRID_TOL * h for t in tops):
            a = int(np.argmax([abs(t - h) for t in tops]))
            raise table.error(
                None,
                found[names[a]],
                "the largest blocks are not cubic (largest sizes "
                + ", ".join(f"{t:g}" for t in tops)
                + " m); jaxcave's flow cells are cubic: pass cell_size (the blocks "
                "are then split into cubic cells of that size, by volume)",
                f"{tops[a]:g} m",
            )
    else:
        h = float(cell_size)
    index, origin = [], []
    for a, (c, s) in enumerate(zip(coords, sizes, strict=True)):
        col = found[axes[a]]
        big = np.flatnonzero(np.abs(s - h) <= GRID_TOL * h)
        if big.size:
            try:
                _, o = _grid_axis(table, col, c[big], h, rows=big)
            except InputError:
                if fits:
                    raise
                return None
        else:
            o = float(np.min(c - s / 2)) + h / 2
        corner = o - h / 2
        lo = (c - s / 2 - corner) / h
        hi = (c + s / 2 - corner) / h
        k = np.floor(lo + GRID_TOL).astype(np.int64)
        straddle = np.flatnonzero((hi - k > 1 + GRID_TOL) | (s > h * (1 + GRID_TOL)))
        if straddle.size and not fits:
            return None
        if straddle.size:
            row = int(straddle[0])
            raise table.error(
                row,
                col,
                f"sub-block of size {s[row]:g} m crosses a flow cell boundary "
                f"(cells of {h:g} m from {corner:g} m): a sub-block must lie in one "
                "cell of the largest block size",
                table.rows[row][col],
            )
        kmin = int(k.min())
        index.append(k - kmin)
        origin.append(o + kmin * h)
    return index, origin, h


def _check_overlap(table, found, axes, flat, covered, h, piece_row=None):
    over = np.flatnonzero(covered > 1 + GRID_TOL)
    if over.size:
        cell = int(over[0])
        rows = np.flatnonzero(flat == cell)
        if piece_row is not None:
            rows = piece_row[rows]
        row = int(rows[-1])
        xyz = ", ".join(table.rows[row][found[a]] for a in axes)
        raise InputError(
            table.path,
            f"overlapping sub-blocks: the {rows.size} blocks of this flow cell "
            f"({h:g} m) fill {100 * covered[cell]:.4g} % of it (first on line "
            f"{table.lines[int(rows[0])]})",
            line=table.lines[row],
            column="/".join(table.header[found[a]] for a in axes),
            value=xyz,
        )


def _numbers_or_missing(table: Table, column: int, *, slow: bool) -> np.ndarray:
    """A numeric attribute column: empty cells and NaN become NaN (missing);
    text and infinities are errors naming the cell."""
    cells = table.cells(column)
    out = np.empty(len(cells))
    for row, text in enumerate(cells):
        if text == "" or text.lower() == "nan":
            out[row] = np.nan
        else:
            out[row] = parse_number(table, row, column, text)
    return out


def _weighted_mean(flat, values, weight, n_cells, counts):
    """Per cell: the weighted mean of the rows with a value (NaN if none)."""
    if values.dtype.kind != "f":
        values = values.astype(np.float64)
    if np.all(counts <= 1):
        grid = np.full(n_cells, np.nan)
        grid[flat] = values  # one row per cell: the value itself, bit for bit
        return grid
    ok = np.isfinite(values)
    w = np.where(ok, weight, 0.0)
    num = np.bincount(flat, weights=w * np.where(ok, values, 0.0), minlength=n_cells)
    den = np.bincount(flat, weights=w, minlength=n_cells)
    single = (counts == 1) & (den > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        grid = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
    # a cell of one block keeps its value exactly (no w * x / w rounding)
    one = np.flatnonzero(counts[flat] == 1)
    grid[flat[one]] = np.where(single[flat[one]], values[one], np.nan)
    return grid


def _majority(flat, codes, weight, n_cells, n_labels):
    """Per cell: the text code of most tonnes (ties: the first label); -1 if absent."""
    grid = np.full(n_cells, -1, np.int32)
    key = flat.astype(np.int64) * n_labels + codes
    uk, inv = np.unique(key, return_inverse=True)
    w = np.bincount(inv.reshape(-1), weights=weight)
    cell, code = np.divmod(uk, n_labels)
    order = np.lexsort((code, -w, cell))
    first = order[np.r_[True, cell[order][1:] != cell[order][:-1]]]
    grid[cell[first]] = code[first]
    return grid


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


def _check_duplicates(table, found, axes, flat) -> None:
    """Whole blocks: no cell twice."""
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


def _missing_blocks(table, found, axes, present, shape, origin, h) -> None:
    """``full=True``: name the first absent block."""
    total = int(np.prod(shape))
    first_missing = int(np.flatnonzero(~present)[0])
    ijk = np.unravel_index(first_missing, shape)
    xyz = ", ".join(f"{o + int(k) * h:g}" for o, k in zip(origin, ijk, strict=True))
    raise InputError(
        table.path,
        f"missing block(s): {total - int(present.sum())} of the {total} blocks of the "
        f"{shape[0]} x {shape[1]} x {shape[2]} grid (cell {h:g} m) are absent, "
        f"the first at cell {tuple(int(k) for k in ijk)}; the grid must be full "
        "(full=True)",
        column="/".join(table.header[found[a]] for a in axes),
        value=xyz,
    )
