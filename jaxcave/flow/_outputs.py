"""Derived outputs: origins, dilution, dilution entry, extraction/movement zones, bands.

Everything here reads a :class:`FlowState` or a :class:`PeriodRecord` history; the
zone masks are jnp (vmappable over replicate states), the log and dilution-entry
helpers return numpy for analysis.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from ._kernel import PeriodRecord
from ._model import BlockModel, Drawpoints
from ._state import FlowState

__all__ = [
    "cell_markers",
    "extraction_log",
    "extraction_zone",
    "movement_zone",
    "displaced_zone",
    "displacement",
    "imz_size",
    "zone_height",
    "zone_width",
    "dilution",
    "cumulative_dilution",
    "draw_column_tonnes",
    "dilution_entry",
    "ensemble_bands",
]


def cell_markers(state: FlowState) -> jax.Array:
    """Grid content in the user's ``(nx, ny, nz)`` layout: the marker (original cell
    id ``(i * ny + j) * nz + k``) of the parcel at each cell, or a negative code
    (``VOID``, ``GAP``, ``AIR``, ``ROCK``)."""
    g = state.geometry
    grid = state.grid.reshape(g.sz, g.sy, g.sx)[: g.nz, 1:-1, 1:-1]
    return grid.transpose(2, 1, 0)


def extraction_log(state: FlowState) -> dict[str, np.ndarray]:
    """Every extracted cell in extraction order: ``marker``, ``drawpoint`` (index),
    ``period``, origin ``i, j, k``, ``tonnes``, ``material``, ``d50`` (m) and
    ``distance`` travelled before extraction (m)."""
    g = state.geometry
    n = min(int(state.log_count), g.log_capacity)
    mk = np.asarray(state.log_marker[:n])
    i, rem = np.divmod(mk, g.ny * g.nz)
    j, k = np.divmod(rem, g.nz)
    return dict(
        marker=mk,
        drawpoint=np.asarray(state.log_drawpoint[:n]),
        period=np.asarray(state.log_period[:n]),
        i=i,
        j=j,
        k=k,
        tonnes=np.asarray(state.parcel_density)[mk] * g.cell_size**3 / 1000.0,
        material=np.asarray(state.parcel_material)[mk],
        d50=np.asarray(state.parcel_d50)[mk],
        distance=np.asarray(state.parcel_distance)[mk],
    )


def extraction_zone(state: FlowState, drawpoint: int | None = None) -> jax.Array:
    """Isolated extraction zone (IEZ): mask of the original positions of extracted
    cells, ``(nx, ny, nz)``; optionally only those drawn at one drawpoint index."""
    g = state.geometry
    n = g.nx * g.ny * g.nz
    ok = state.log_marker >= 0
    if drawpoint is not None:
        ok = ok & (state.log_drawpoint == drawpoint)
    idx = jnp.where(ok, state.log_marker, n)
    return (
        jnp.zeros((n,), bool).at[idx].set(True, mode="drop").reshape(g.nx, g.ny, g.nz)
    )


def displacement(state: FlowState) -> jax.Array:
    """Net displacement of every parcel from its original cell (m), at original
    positions ``(nx, ny, nz)``: the distance between the cell a parcel started in
    and the cell it is in now; ``inf`` for extracted parcels, 0 for parcels that
    never moved and for cells that held no parcel (rock, air)."""
    g = state.geometry
    n = g.nx * g.ny * g.nz
    cm = cell_markers(state).reshape(-1)
    i, j, k = jnp.meshgrid(
        jnp.arange(g.nx, dtype=jnp.int32),
        jnp.arange(g.ny, dtype=jnp.int32),
        jnp.arange(g.nz, dtype=jnp.int32),
        indexing="ij",
    )
    here = jnp.stack([i.reshape(-1), j.reshape(-1), k.reshape(-1)], axis=-1)
    oi, rem = jnp.divmod(jnp.maximum(cm, 0), g.ny * g.nz)
    oj, ok = jnp.divmod(rem, g.nz)
    orig = jnp.stack([oi, oj, ok], axis=-1)
    dt = state.parcel_density.dtype
    d = jnp.sqrt(jnp.sum((here - orig) ** 2, axis=-1).astype(dt)) * g.cell_size
    out = jnp.zeros((n,), dt).at[jnp.where(cm >= 0, cm, n)].set(d, mode="drop")
    ext = extraction_zone(state).reshape(-1)
    return jnp.where(ext, jnp.inf, out).reshape(g.nx, g.ny, g.nz)


def displaced_zone(state: FlowState, since_period: int | None = None) -> jax.Array:
    """Mask of the original positions of every parcel ever displaced (by any
    amount) or extracted, ``(nx, ny, nz)``; with ``since_period`` only those that
    moved in that period or later (a moving-cell mask, extraction not included)."""
    g = state.geometry
    lm = state.parcel_last_moved
    moved = lm >= 0 if since_period is None else lm >= since_period
    mz = moved.reshape(g.nx, g.ny, g.nz)
    return mz | extraction_zone(state) if since_period is None else mz


def movement_zone(
    state: FlowState,
    since_period: int | None = None,
    *,
    tolerance: float | None = None,
) -> jax.Array:
    """Movement zone (IMZ) as the thesis defines it (Paper 3, thesis 2.1): the
    original positions of the parcels that changed position, ``(nx, ny, nz)``.

    Args:
        state: the flow state.
        since_period: only parcels that moved in that period or later (a
            moving-cell mask; extraction not included). Ignores ``tolerance``.
        tolerance: displacement (m) a parcel must have made to count, the marker
            displacement an observer can see. Default: one cell, the smallest
            displacement the automaton makes (parcels move a whole cell or not
            at all), so the default zone is every parcel displaced or extracted
            (:func:`displaced_zone`). The Paper 3 physical model saw its markers
            move through the plexiglass; at its 1 cm (2.5 d50) flow cells that is
            any move. Coarser tolerances (``k * cell_size``) give the zone of
            parcels displaced by ``k`` cells or more.
    """
    if since_period is not None:
        return displaced_zone(state, since_period)
    g = state.geometry
    tol = g.cell_size if tolerance is None else float(tolerance)
    if not tol > 0:
        raise ValueError(f"tolerance={tolerance!r}: expected a displacement > 0 in m")
    # the grid's displacements are sqrt(integer) cells: compare with a small slack
    return displacement(state) >= tol * (1.0 - 1e-9)


def imz_size(mask, cell_size: float, base_level: int = 0):
    """Width along x, width along y and height of a zone mask, in m (jnp scalars,
    vmappable): widths are the largest ``(max - min + 1) * cell_size`` over levels
    (Paper 3 measures the IMZ width ``w`` at its widest, and its radius as
    ``w / 2``), the height runs from the bottom of ``base_level`` to the top of the
    highest cell. 0 for an empty mask."""
    m = jnp.asarray(mask)
    nz = m.shape[2]

    def extent(occ):  # occ (n, nz) -> largest extent over levels, in cells
        idx = jnp.arange(occ.shape[0], dtype=jnp.int32)[:, None]
        lo = jnp.min(jnp.where(occ, idx, occ.shape[0]), axis=0)
        hi = jnp.max(jnp.where(occ, idx, -1), axis=0)
        return jnp.max(jnp.where(hi >= lo, hi - lo + 1, 0))

    wx = extent(m.any(axis=1))
    wy = extent(m.any(axis=0))
    ks = jnp.where(m.any(axis=(0, 1)), jnp.arange(nz, dtype=jnp.int32), -1)
    top = jnp.max(ks)
    h = jnp.where(top >= 0, top + 1 - base_level, 0)
    dt = jnp.asarray(1.0).dtype
    return tuple(x.astype(dt) * cell_size for x in (wx, wy, h))


def zone_height(mask, cell_size: float, base_level: int = 0) -> float:
    """Height of a zone mask (m): from the bottom of level ``base_level`` to the top
    of its highest cell."""
    ks = np.nonzero(np.asarray(mask).any(axis=(0, 1)))[0]
    return 0.0 if ks.size == 0 else float((ks.max() + 1 - base_level) * cell_size)


def zone_width(mask, cell_size: float, axis: int = 0, level: int | None = None):
    """Width of a zone mask (m) along ``axis`` (0 = x, 1 = y): the largest extent
    ``(max - min + 1) * cell_size`` over levels, or at one ``level``."""
    m = np.asarray(mask)
    levels = range(m.shape[2]) if level is None else [level]
    best = 0
    for k in levels:
        occ = np.nonzero(m[:, :, k].any(axis=1 - axis))[0]
        if occ.size:
            best = max(best, int(occ.max() - occ.min() + 1))
    return float(best * cell_size)


def _diluent_tonnes(history: PeriodRecord, diluent) -> jax.Array:
    ids = jnp.atleast_1d(jnp.asarray(diluent, jnp.int32))
    return jnp.sum(history.tonnes_by_material[..., ids], axis=-1)


def dilution(history: PeriodRecord, diluent: int | Sequence[int]) -> jax.Array:
    """Fraction of the tonnes drawn in each period that is diluent material, per
    drawpoint (NaN where nothing was drawn)."""
    t = history.tonnes
    return jnp.where(
        t > 0, _diluent_tonnes(history, diluent) / jnp.where(t > 0, t, 1), jnp.nan
    )


def cumulative_dilution(history: PeriodRecord, diluent, axis: int = -2):
    """Cumulative tonnes drawn and cumulative diluent fraction over periods.

    ``axis`` is the period axis of the history arrays (-2 for ``(..., P, D)``).
    Returns ``(cum_tonnes, cum_dilution)``."""
    ct = jnp.cumsum(history.tonnes, axis=axis)
    cd = jnp.cumsum(_diluent_tonnes(history, diluent), axis=axis)
    return ct, jnp.where(ct > 0, cd / jnp.where(ct > 0, ct, 1), jnp.nan)


def draw_column_tonnes(
    block_model: BlockModel, drawpoints: Drawpoints, *, half_width: int
) -> np.ndarray:
    """In-situ tonnes of the draw column of each drawpoint (t).

    The draw column of a drawpoint is every caved, non-air cell at or above the
    drawpoint's level whose plan position lies within ``half_width`` cells (in x
    and in y) of a cell of its footprint: for a one-cell drawpoint a square prism
    ``(2 * half_width + 1)`` cells wide, from the drawpoint level to the top of
    the cave. Columns of neighbouring drawpoints overlap where ``half_width``
    exceeds half the drawpoint spacing, so choose it from the layout: half the
    drawpoint spacing in cells, rounded down, makes columns that tile the level.

    Args:
        block_model: the block model.
        drawpoints: the drawpoints (footprints included).
        half_width: required, in cells (an integer >= 0): how far the column
            reaches out from the footprint. There is no default because the
            dilution entry (:func:`dilution_entry`) is a percentage of this
            column: a column one cell wide under a drawpoint that draws from a
            wider zone gives dilution entries above 100 %.

    Returns:
        ``(D,)`` float64 tonnes.
    """
    if isinstance(half_width, bool) or int(half_width) != half_width or half_width < 0:
        raise ValueError(
            f"draw_column_tonnes: half_width={half_width!r}: expected an integer "
            ">= 0 (cells either side of the footprint)"
        )
    half_width = int(half_width)
    nx, ny, nz = block_model.shape
    t = np.where(
        np.asarray(block_model.granular), np.asarray(block_model.cell_tonnes), 0
    )
    out = np.zeros(len(drawpoints))
    for d, fp in enumerate(drawpoints.cells):
        m = np.zeros((nx, ny, nz), bool)
        for i, j, k in fp:
            i0, i1 = max(i - half_width, 0), min(i + half_width + 1, nx)
            j0, j1 = max(j - half_width, 0), min(j + half_width + 1, ny)
            m[i0:i1, j0:j1, k:] = True
        out[d] = t[m].sum()
    return out


def dilution_entry(state: FlowState, diluent, column_tonnes: np.ndarray) -> np.ndarray:
    """Dilution entry per drawpoint (thesis Eq. 2.5's DE), in % of the draw column.

    100 x the tonnes drawn at the drawpoint before its first diluent cell, divided
    by ``column_tonnes`` (from :func:`draw_column_tonnes`, whose ``half_width``
    defines the column; state it with the result). NaN where no diluent has
    reported yet (the entry lies beyond what was drawn) or the column is empty.

    Args:
        state: a final :class:`FlowState` (one replicate).
        diluent: material id(s) counted as dilution.
        column_tonnes: ``(D,)`` in-situ tonnes of each drawpoint's column, t.
    """
    column_tonnes = np.asarray(column_tonnes, float)
    D = state.geometry.n_drawpoints
    if column_tonnes.shape != (D,):
        raise ValueError(
            f"dilution_entry: column_tonnes has shape {column_tonnes.shape}, "
            f"expected ({D},): one column per drawpoint"
        )
    log = extraction_log(state)
    dil = np.isin(log["material"], np.atleast_1d(diluent))
    out = np.full(D, np.nan)
    for d in range(D):
        sel = log["drawpoint"] == d
        t, isd = log["tonnes"][sel], dil[sel]
        if isd.any() and column_tonnes[d] > 0:
            first = int(np.argmax(isd))
            out[d] = 100.0 * t[:first].sum() / column_tonnes[d]
    return out


def ensemble_bands(x, percentiles: Sequence[float] = (10, 50, 90), axis: int = 0):
    """Mean and percentile bands of a replicate-batched output over ``axis``.

    Returns a dict with ``mean`` and ``p<q>`` entries (NaN-aware)."""
    a = np.asarray(x, dtype=float)
    out = {"mean": np.nanmean(a, axis=axis)}
    for q in percentiles:
        out[f"p{q:g}"] = np.nanpercentile(a, q, axis=axis)
    return out
