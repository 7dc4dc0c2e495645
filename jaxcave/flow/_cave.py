"""The cave over time: cave growth, free fall, rilling and the air gap between periods.

Every step here is a pure JAX function of a :class:`FlowState` (and a small
:class:`CaveState` carried alongside it), applied *between* draw periods. The draw
itself is :func:`jaxcave.flow.run_period` with either backend; the cave steps are
the same functions for both, so the two backends agree in law on them by
construction (they differ only in the draw's random stream).

Order within one period ``p`` (:func:`cave_period`):

1. **Cave growth**: the cells of the period's cave shape (surveyed) that are still
   solid rock join the flow, each as the parcel of its own block (marker = its cell
   id, its own material, density, d50, attributes); then the optional
   **rule-driven propagation** advances the cave back where the air gap left by the
   previous period exceeds a limit (:func:`propagate`).
2. **Free fall**: in every plan column, granular cells above empty cells (air gap)
   fall straight down onto the muck pile (:func:`free_fall`): newly caved rock
   drops from the cave back, hanging parcels settle.
3. The **draw** of period ``p`` (:func:`jaxcave.flow.run_period`).
4. Free fall again, then **rilling** of the free surface (:func:`rill`) when an
   angle of repose is given.
5. The **record**: cave back, top of the broken column and air gap per plan column
   (:class:`CaveRecord`).

Swell on a fixed grid (why this representation): a grid cell holds exactly one
parcel, and a parcel's tonnage is its block's in-situ mass (``density * h**3``), so
mass and markers are conserved exactly and every block stays traceable. A block that
caves during the run occupies ``swell`` times its in-situ volume once broken; the
grid cannot give it more than one cell, so the excess ``(swell - 1)`` cell of every
such parcel is carried as a per-parcel *volume allowance* (``CaveState.excess``).
The top of the broken column of a plan column is its highest granular cell plus the
allowances of the parcels in it, and the air gap is the cave back minus that. So
caving ``t`` cells of rock leaves the grid's empty cells unchanged (the rock's cells
empty as its parcels fall) but closes the air gap by ``(swell - 1) * t`` cells, as
bulking does in a cave; a parcel drawn out takes its allowance with it. The flow
rule itself does not see the allowance (the voids' geometry is the grid's).
Cells caved at the start (the block model's cave mask) have no allowance: their
density is taken as the broken column's, as in a run without cave periods.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ._state import AIR, GAP, ROCK, FlowState

__all__ = [
    "CaveSpec",
    "CaveState",
    "CaveRecord",
    "init_cave_state",
    "cave_to",
    "propagate",
    "free_fall",
    "rill",
    "cave_profile",
    "settle",
    "record_cave",
    "cave_before_draw",
    "cave_after_draw",
    "cave_period",
    "prepare_cave",
    "parcel_balance",
    "drawpoint_air_gap",
    "cave_cells_check",
    "CaveRun",
    "simulate_cave",
    "simulate_cave_ensemble",
]


def _float_dtype():
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


class CaveSpec(eqx.Module):
    """How the cave changes between periods (a pytree: arrays traced, switches static).

    Args:
        swell: swell factor (broken volume / in-situ volume, >= 1) of the blocks that
            cave during the run: one value, or one per material id ``(M,)``.
            Laubscher's values are 1.08 (coarse) to 1.16 (fine fragmentation)
            (thesis 2.5, the dilution-entry formula). Default 1.12.
        repose_deg: angle of repose of the broken material at the free surface, in
            degrees (0 < angle < 90); ``None`` switches rilling off. The thesis's
            Table (lab materials) gives 21-40 degrees.
        propagation_limit_m: rule-driven propagation: the cave back advances in a
            plan column while its air gap exceeds this height (m, >= 0); ``None``:
            the cave grows only with the given shapes.
        propagation_rate_m: the most the cave back advances per period (m > 0);
            period ``p`` allows ``floor((p+1) r / h) - floor(p r / h)`` cells, so the
            long-run rate is exactly ``r`` per period on a grid of cell size ``h``.
        rill_radius: how far (in cells, >= 1) a column looks for a lower surface
            when checking its slope; the settled surface is within one cell of the
            angle of repose over every baseline up to this length (a nearest-
            neighbour rule alone would leave 45 degree staircases for any angle
            below 45). Default 4.
        max_rill_rounds: cap on the rounds of rilling per period (each round every
            unstable column gives at most one parcel); ``None``: the grid's number of
            cells, which the rule cannot exceed (each move lowers a parcel).
    """

    swell: jax.Array
    tan_repose: jax.Array
    propagation_limit_m: jax.Array
    propagation_rate_m: float = eqx.field(static=True)
    rilling: bool = eqx.field(static=True)
    propagation: bool = eqx.field(static=True)
    max_rill_rounds: int | None = eqx.field(static=True)
    rill_radius: int = eqx.field(static=True)

    def __init__(
        self,
        swell=1.12,
        repose_deg: float | None = None,
        propagation_limit_m: float | None = None,
        propagation_rate_m: float = 0.0,
        max_rill_rounds: int | None = None,
        rill_radius: int = 4,
    ):
        dt = _float_dtype()
        s = np.atleast_1d(np.asarray(swell, dtype=float))
        if s.ndim != 1 or s.size == 0 or not np.all(np.isfinite(s)) or np.any(s < 1):
            raise ValueError(
                f"CaveSpec.swell={swell!r}: expected a finite factor >= 1 (broken "
                "over in-situ volume), or one per material"
            )
        self.swell = jnp.asarray(s, dt)
        self.rilling = repose_deg is not None
        if repose_deg is not None:
            a = float(repose_deg)
            if not (math.isfinite(a) and 0 < a < 90):
                raise ValueError(
                    f"CaveSpec.repose_deg={repose_deg!r}: expected an angle in "
                    "degrees, 0 < angle < 90"
                )
            self.tan_repose = jnp.asarray(math.tan(math.radians(a)), dt)
        else:
            self.tan_repose = jnp.asarray(1.0, dt)
        self.propagation = propagation_limit_m is not None
        if self.propagation:
            lim = float(propagation_limit_m)
            if not (math.isfinite(lim) and lim >= 0):
                raise ValueError(
                    f"CaveSpec.propagation_limit_m={propagation_limit_m!r}: "
                    "expected a finite height >= 0 in m"
                )
            r = float(propagation_rate_m)
            if not (math.isfinite(r) and r > 0):
                raise ValueError(
                    f"CaveSpec.propagation_rate_m={propagation_rate_m!r}: expected "
                    "a finite rate > 0 in m per period (with propagation_limit_m)"
                )
            self.propagation_limit_m = jnp.asarray(lim, dt)
            self.propagation_rate_m = r
        else:
            self.propagation_limit_m = jnp.asarray(0.0, dt)
            self.propagation_rate_m = 0.0
        if max_rill_rounds is not None and int(max_rill_rounds) < 1:
            raise ValueError(
                f"CaveSpec.max_rill_rounds={max_rill_rounds!r}: expected an integer "
                ">= 1 or None"
            )
        if (
            isinstance(rill_radius, bool)
            or int(rill_radius) != rill_radius
            or (rill_radius < 1)
        ):
            raise ValueError(
                f"CaveSpec.rill_radius={rill_radius!r}: expected an integer >= 1 "
                "(cells)"
            )
        self.rill_radius = int(rill_radius)
        self.max_rill_rounds = None if max_rill_rounds is None else int(max_rill_rounds)

    def swell_of(self, material: jax.Array) -> jax.Array:
        """Swell factor of each material id (one value broadcasts)."""
        if self.swell.shape[0] == 1:
            return jnp.broadcast_to(self.swell[0], material.shape)
        return self.swell[jnp.clip(material, 0, self.swell.shape[0] - 1)]


class CaveState(eqx.Module):
    """What the cave carries between periods besides the :class:`FlowState`.

    Attributes:
        excess: ``(N,)`` volume allowance of each parcel, in cells: ``swell - 1``
            for blocks caved during the run, 0 otherwise (indexed by marker).
        caved_period: ``(N,)`` int32 per block (cell id): -1 never caved, 0 caved at
            the start or before the draw of period 0, ``p`` before the draw of
            period ``p``.
        has_parcel: ``(N,)`` bool: the block's parcel exists (granular at the start
            or caved since), so it is in the grid or in the extraction log.
        solid: ``(N,)`` bool: blocks that never cave, whatever a cave shape or the
            propagation rule says (a sparse model's absent blocks filled as solid
            rock, ``absent_below = "rock"``).
    """

    excess: jax.Array
    caved_period: jax.Array
    has_parcel: jax.Array
    solid: jax.Array


class CaveRecord(eqx.Module):
    """The cave after one period, per plan column ``(nx, ny)`` unless scalar.

    Heights are in m above the bottom face of the grid; NaN where the column has no
    cave back (no caved cell, or caved up to the top of the model: open to air).

    Attributes:
        cave_back_m: height of the cave back (bottom face of the first solid cell
            above the caved part of the column).
        muck_top_m: top of the broken column: highest granular cell's top face plus
            the swell allowance of the column's parcels, at most the cave back
            (a choked column); NaN where the column has no caved cell.
        air_gap_m: cave back minus top of the broken column (>= 0).
        caved_cells: cells that joined the flow this period ().
        fallen: parcels that fell in the free-fall steps ().
        rilled: parcel moves by rilling ().
        rill_settled: rilling reached a stable surface within its cap ().
    """

    cave_back_m: jax.Array
    muck_top_m: jax.Array
    air_gap_m: jax.Array
    caved_cells: jax.Array
    fallen: jax.Array
    rilled: jax.Array
    rill_settled: jax.Array


def init_cave_state(state: FlowState, solid=None) -> CaveState:
    """The cave state of a fresh flow state: no allowance, the caved cells at 0.

    Args:
        state: a fresh :class:`FlowState`.
        solid: optional ``(nx, ny, nz)`` booleans: cells that never cave
            (:class:`CaveState`); default none.
    """
    c = _codes_ijk(state)
    dt = state.parcel_density.dtype
    N = c.size
    flat = c.reshape(-1)
    never = (
        jnp.zeros((N,), bool)
        if solid is None
        else jnp.asarray(np.asarray(solid, bool).reshape(-1))
    )
    return CaveState(
        excess=jnp.zeros((N,), dt),
        caved_period=jnp.where(flat != ROCK, 0, -1).astype(jnp.int32),
        has_parcel=flat >= 0,
        solid=never & (flat == ROCK),
    )


# --- grid access: user region as (nz, ny, nx), k slowest ---------------------------


def _codes(state: FlowState) -> jax.Array:
    g = state.geometry
    return state.grid.reshape(g.sz, g.sy, g.sx)[: g.nz, 1:-1, 1:-1]


def _codes_ijk(state: FlowState) -> jax.Array:
    return _codes(state).transpose(2, 1, 0)


def _with_codes(state: FlowState, c: jax.Array) -> FlowState:
    g = state.geometry
    grid = state.grid.reshape(g.sz, g.sy, g.sx).at[: g.nz, 1:-1, 1:-1].set(c)
    return eqx.tree_at(lambda s: s.grid, state, grid.reshape(-1))


def _ids(state: FlowState) -> jax.Array:
    """Marker (cell id ``(i * ny + j) * nz + k``) of every cell, (nz, ny, nx)."""
    g = state.geometry
    k, j, i = jnp.meshgrid(
        jnp.arange(g.nz), jnp.arange(g.ny), jnp.arange(g.nx), indexing="ij"
    )
    return ((i * g.ny + j) * g.nz + k).astype(jnp.int32)


def _column_tops(c: jax.Array):
    """Per column: highest non-rock cell ``top`` (-1 none) and the start ``a`` of the
    top non-rock segment (the cell above the highest rock cell below ``top``).

    Air over the in-situ rock of a column (only air above its highest rock cell:
    the sky over a sparse model's topography, or a column drawn empty above its
    rock) is not part of the cave: the top segment is then the one under that
    rock, whose cave back is the rock's bottom face. A column whose cave has
    broken through to the air (a parcel or gap above its highest rock cell) keeps
    its top segment: it has no cave back."""
    nz = c.shape[0]
    k = jnp.arange(nz, dtype=jnp.int32)[:, None, None]
    rock = c == ROCK
    high = jnp.max(jnp.where(rock, k, -1), axis=0)
    above = k > high[None]
    sky = (high >= 0) & jnp.all(jnp.where(above, c == AIR, True), axis=0)
    nonrock = ~rock & ~(above & sky[None])
    top = jnp.max(jnp.where(nonrock, k, -1), axis=0)
    a = 1 + jnp.max(jnp.where(~nonrock & (k < top[None]), k, -1), axis=0)
    return top, a


# --- cave growth -------------------------------------------------------------------


def cave_to(
    state: FlowState, cave: CaveState, mask: jax.Array, spec: CaveSpec
) -> tuple[FlowState, CaveState, jax.Array]:
    """Cave every cell of ``mask`` that is still solid rock (pure; jit/vmap).

    Each such cell becomes the parcel of its own block (marker = cell id, never in
    the grid before, so no marker is duplicated); its swell allowance is set from
    its material. The parcels stay where they are until :func:`free_fall`.

    Args:
        state, cave: the states.
        mask: boolean ``(nx, ny, nz)``: the cave shape of this period (cells already
            caved, air or granular, are left alone: a cave does not heal).
        spec: gives the swell.

    Returns:
        ``(state, cave, n_caved)``.
    """
    c = _codes(state)
    m = jnp.asarray(mask, bool).transpose(2, 1, 0)
    new = m & (c == ROCK) & ~_solid_codes(state, cave)
    return _cave_cells(state, cave, new, spec)


def _solid_codes(state: FlowState, cave: CaveState) -> jax.Array:
    """``cave.solid`` on the grid's (nz, ny, nx) layout."""
    g = state.geometry
    return cave.solid.reshape(g.nx, g.ny, g.nz).transpose(2, 1, 0)


def _cave_cells(state, cave, new, spec):
    c = _codes(state)
    ids = _ids(state)
    c = jnp.where(new, ids, c)
    new_id = new.transpose(2, 1, 0).reshape(-1)  # cell-id order (i, j, k)
    excess = jnp.where(
        new_id, spec.swell_of(state.parcel_material) - 1.0, cave.excess
    ).astype(cave.excess.dtype)
    caved_period = jnp.where(new_id, state.period, cave.caved_period)
    cave = CaveState(
        excess=excess,
        caved_period=caved_period.astype(jnp.int32),
        has_parcel=cave.has_parcel | new_id,
        solid=cave.solid,
    )
    return _with_codes(state, c), cave, jnp.sum(new, dtype=jnp.int32)


def _gap_cells(c: jax.Array, excess: jax.Array):
    """Per column: cave back index ``kb`` (the first cell above the caved part),
    whether the column has a cave back, the highest granular index ``g`` of the top
    segment, and the effective air gap in cells (swell allowances deducted)."""
    nz = c.shape[0]
    k = jnp.arange(nz, dtype=jnp.int32)[:, None, None]
    top, a = _column_tops(c)
    in_top = (k >= a[None]) & (k <= top[None])
    gran = (c >= 0) & in_top
    g = jnp.max(jnp.where(gran, k, a[None] - 1), axis=0)
    allowance = jnp.sum(jnp.where(gran, excess[jnp.maximum(c, 0)], 0.0), axis=0)
    has_back = (top >= 0) & (top < nz - 1)
    gap = (top - g).astype(excess.dtype) - allowance
    return top + 1, has_back, g, allowance, gap


def propagate(
    state: FlowState, cave: CaveState, spec: CaveSpec
) -> tuple[FlowState, CaveState, jax.Array]:
    """Rule-driven cave propagation for one period (pure; jit/vmap).

    The rule (a documented simple rule, not a geomechanics model): in every plan
    column with a cave back, the cave back advances one cell at a time while the
    column's air gap exceeds ``spec.propagation_limit_m``, at most the period's
    allowance of ``spec.propagation_rate_m`` (see :class:`CaveSpec`), and only while
    the swollen rock fits in the gap (a cell of swell ``s`` needs ``s - 1`` cells of
    gap: bulking chokes the cave). Each caved cell closes the gap by ``s - 1`` cells.
    It stands for the caving practice that the cave back propagates into the space
    the draw opens under it, as fast as the rock mass caves and no faster
    (Laubscher's draw-controlled caving, thesis 2.5 [40]; the cave-back of the
    FlowSim lineage [75], [184]), with the air gap kept small.

    Returns:
        ``(state, cave, n_caved)``.
    """
    if not spec.propagation:
        return state, cave, jnp.zeros((), jnp.int32)
    g = state.geometry
    h = g.cell_size
    c = _codes(state)
    dt = cave.excess.dtype
    kb, has_back, _, _, gap = _gap_cells(c, cave.excess)
    r = spec.propagation_rate_m / h
    p = state.period.astype(dt)
    steps = jnp.floor((p + 1) * r + 1e-9) - jnp.floor(p * r + 1e-9)
    ids = _ids(state)
    solid = cave.solid  # by cell id
    swell = spec.swell_of(state.parcel_material)  # by marker = cell id
    new = jnp.zeros(c.shape, bool)
    active = has_back
    nz = g.nz
    for s in range(int(math.ceil(r)) + 1):
        k = kb + s
        kc = jnp.clip(k, 0, nz - 1)
        code = jnp.take_along_axis(c, kc[None], axis=0)[0]
        cid = jnp.take_along_axis(ids, kc[None], axis=0)[0]
        sw = swell[cid] - 1.0
        ok = (
            active
            & (s < steps)
            & (k < nz)
            & (code == ROCK)
            & ~solid[cid]
            & (gap * h > spec.propagation_limit_m)
            & (gap >= sw - 1e-9)
        )
        gap = gap - jnp.where(ok, sw, 0.0)
        new = new | (
            (jnp.arange(nz, dtype=jnp.int32)[:, None, None] == kc[None]) & ok[None]
        )
        active = ok
    return _cave_cells(state, cave, new, spec)


# --- free fall and rilling: permutations of the column contents -------------------


def free_fall(state: FlowState, *, period=None) -> tuple[FlowState, jax.Array]:
    """Granular cells above empty cells fall straight down their column (pure).

    Within every run of non-rock cells of a plan column, the parcels keep their
    order and move to the bottom, the empty cells (gap, air) to the top: a
    permutation of each column, so every marker is conserved. Parcels that fall add
    the fall height to their travelled distance and count as moved this period.

    Args:
        state: the state.
        period: the period the fall is recorded in (``parcel_last_moved``);
            default the period just drawn (``state.period - 1``, at least 0).

    Returns:
        ``(state, number of parcels that fell)``.
    """
    c = _codes(state)
    nz = c.shape[0]
    k = jnp.broadcast_to(jnp.arange(nz, dtype=jnp.int32)[:, None, None], c.shape)
    rock = c == ROCK
    gran = c >= 0
    empty = ~rock & ~gran
    last_rock = lax.cummax(jnp.where(rock, k, -1), axis=0)
    a = last_rock + 1  # segment start (for non-rock cells)
    next_rock = lax.cummin(jnp.where(rock, k, nz), axis=0, reverse=True)
    gi = gran.astype(jnp.int32)
    ei = empty.astype(jnp.int32)
    gc = jnp.cumsum(gi, axis=0)
    ec = jnp.cumsum(ei, axis=0)
    gx, ex = gc - gi, ec - ei
    ac = jnp.clip(a, 0, nz - 1)
    endc = jnp.clip(next_rock - 1, 0, nz - 1)
    g_before = jnp.take_along_axis(gx, ac, axis=0)
    e_before = jnp.take_along_axis(ex, ac, axis=0)
    n_gran = jnp.take_along_axis(gc, endc, axis=0) - g_before
    tgt = jnp.where(
        rock,
        k,
        jnp.where(gran, a + gx - g_before, a + n_gran + ex - e_before),
    )
    j = jnp.broadcast_to(jnp.arange(c.shape[1])[None, :, None], c.shape)
    i = jnp.broadcast_to(jnp.arange(c.shape[2])[None, None, :], c.shape)
    new = jnp.zeros_like(c).at[tgt, j, i].set(c, unique_indices=True)
    fell = gran & (tgt != k)
    drop = jnp.where(fell, (k - tgt), 0).astype(state.parcel_distance.dtype)
    npar = state.parcel_distance.shape[0]
    pid = jnp.where(fell, c, npar).reshape(-1)
    dist = state.parcel_distance.at[pid].add(
        drop.reshape(-1) * state.geometry.cell_size, mode="drop"
    )
    last = state.parcel_last_moved.at[pid].set(
        _moved_period(state) if period is None else period, mode="drop"
    )
    st = _with_codes(state, new)
    st = eqx.tree_at(
        lambda s: (s.parcel_distance, s.parcel_last_moved), st, (dist, last)
    )
    return st, jnp.sum(fell, dtype=jnp.int32)


def _moved_period(state: FlowState) -> jax.Array:
    # between periods state.period is the next period; a move then belongs to the
    # period just drawn (the start of the run: period 0)
    return jnp.maximum(state.period - 1, 0).astype(jnp.int32)


def _offsets(radius: int):
    """Plan offsets within ``radius`` cells, with the columns a parcel rolls over."""
    out = []
    for dy in range(-radius, radius + 1):
        for dx in range(-radius, radius + 1):
            L = math.hypot(dy, dx)
            if L == 0 or L > radius + 1e-9:
                continue
            n = max(abs(dy), abs(dx))
            path = tuple((round(dy * t / n), round(dx * t / n)) for t in range(1, n))
            out.append((dy, dx, L, path))
    return out


def _rill_round(state: FlowState, tan_phi, radius: int):
    """One round of rilling: every unstable column gives its top parcel to the
    column it is steepest above (within ``radius``), receivers taking one parcel
    each (the lowest giver index wins) and giving none; returns the state, the
    number of moves and whether any column was unstable."""
    g = state.geometry
    c = _codes(state)
    nz, ny, nx = c.shape
    dt = state.parcel_distance.dtype
    top, a = _column_tops(c)
    k = jnp.arange(nz, dtype=jnp.int32)[:, None, None]
    in_top = (k >= a[None]) & (k <= top[None])
    n_gran = jnp.sum((c >= 0) & in_top, axis=0, dtype=jnp.int32)
    # after free fall the top segment holds its parcels at the bottom: the surface
    # (first empty cell) is a + n_gran
    H = a + n_gran
    valid = top >= 0
    give = valid & (n_gran > 0)
    recv = valid & (H <= top)
    big = jnp.int32(nz + 2)
    offs = _offsets(radius)
    Pm = max(1, max(len(o[3]) for o in offs))
    R = radius
    # (O, 1 + Pm) plan offsets: the target first, then the columns rolled over
    # (padded with the target, whose own conditions hold whenever it is eligible)
    oy = np.array(
        [[o[0]] + [m[0] for m in o[3]] + [o[0]] * (Pm - len(o[3])) for o in offs]
    )
    ox = np.array(
        [[o[1]] + [m[1] for m in o[3]] + [o[1]] * (Pm - len(o[3])) for o in offs]
    )
    Ls = jnp.asarray([o[2] for o in offs], dt)[:, None, None]
    jy = jnp.arange(ny)[None, None, :, None] + R + jnp.asarray(oy)[:, :, None, None]
    ix = jnp.arange(nx)[None, None, None, :] + R + jnp.asarray(ox)[:, :, None, None]
    Hs = jnp.pad(H, R, constant_values=big)[jy, ix]  # (O, 1 + Pm, ny, nx)
    Ts = jnp.pad(top, R, constant_values=-1)[jy, ix]
    Rs = jnp.pad(recv, R, constant_values=False)[jy[:, 0], ix[:, 0]]
    lvl = (H - 1)[None]  # level of the top parcel
    dh = H[None] - Hs[:, 0]
    ok = (
        give[None]
        & Rs
        & (Ts[:, 0] >= lvl)  # the target is open at the parcel's level
        & (dh >= 2)  # the parcel drops at least one level
        # steeper than the angle of repose by a full cell: integer heights of
        # a slope at the angle differ from it by less than one cell
        & (dh.astype(dt) >= tan_phi * Ls + 1.0 - 1e-9)
        # it rolls over open columns no higher than itself
        & jnp.all((Hs[:, 1:] <= lvl[:, None]) & (Ts[:, 1:] >= lvl[:, None]), axis=1)
    )
    # the parcel rests on the nearest column that takes it, then the steepest
    # (a parcel rolls no further than it must)
    score = jnp.where(ok, dh.astype(dt) / Ls - 1e3 * Ls, -jnp.inf)
    bsel = jnp.where(jnp.any(ok, axis=0), jnp.argmax(score, axis=0), -1).astype(
        jnp.int32
    )
    propose = bsel >= 0
    ody = jnp.asarray([o[0] for o in offs], jnp.int32)
    odx = jnp.asarray([o[1] for o in offs], jnp.int32)
    jg = jnp.broadcast_to(jnp.arange(ny, dtype=jnp.int32)[:, None], (ny, nx))
    ig = jnp.broadcast_to(jnp.arange(nx, dtype=jnp.int32)[None, :], (ny, nx))
    jj = jnp.clip(jg + ody[jnp.maximum(bsel, 0)], 0, ny - 1)
    ii = jnp.clip(ig + odx[jnp.maximum(bsel, 0)], 0, nx - 1)
    me = jg * nx + ig
    rflat = jnp.where(propose, jj * nx + ii, ny * nx)
    claim = (
        jnp.full((ny * nx,), ny * nx, jnp.int32)
        .at[rflat.reshape(-1)]
        .min(me.reshape(-1), mode="drop")
    )
    rflat_c = jnp.minimum(rflat, ny * nx - 1)
    win = (
        propose
        & (claim[rflat_c] == me)
        & ~propose.reshape(-1)[rflat_c]  # a receiver gives nothing this round
    )
    # giver cell (H - 1, j, i) and receiver cell (Hn, jj, ii)
    Hn = H[jj, ii]
    kg = jnp.clip(H - 1, 0, nz - 1)
    kr = jnp.clip(Hn, 0, nz - 1)
    mk = c[kg, jg, ig]
    above = jnp.where(H <= nz - 1, c[jnp.clip(H, 0, nz - 1), jg, ig], AIR)
    vac = jnp.where(above == AIR, AIR, GAP)
    oob = nz  # dropped row index
    c = c.at[jnp.where(win, kg, oob), jg, ig].set(vac, mode="drop")
    c = c.at[jnp.where(win, kr, oob), jj, ii].set(mk, mode="drop")
    npar = state.parcel_distance.shape[0]
    pid = jnp.where(win, mk, npar).reshape(-1)
    hd = jnp.sqrt(
        ((jj - jg) ** 2 + (ii - ig) ** 2 + (kg - kr) ** 2).astype(dt)
    ) * jnp.asarray(g.cell_size, dt)
    dist = state.parcel_distance.at[pid].add(hd.reshape(-1), mode="drop")
    last = state.parcel_last_moved.at[pid].set(_moved_period(state), mode="drop")
    st = _with_codes(state, c)
    st = eqx.tree_at(
        lambda s: (s.parcel_distance, s.parcel_last_moved), st, (dist, last)
    )
    return st, jnp.sum(win, dtype=jnp.int32), jnp.any(propose)


def rill(state: FlowState, spec: CaveSpec) -> tuple[FlowState, jax.Array, jax.Array]:
    """Rilling at the free surface until it is stable (pure; jit/vmap).

    The free surface of a plan column is the top of the parcels of its top run of
    non-rock cells (call :func:`free_fall` first). A column whose surface stands
    more than ``tan(repose) * d`` cells above a neighbour's (``d`` = 1 or sqrt 2
    cells), and at least two cells, gives its top parcel to its steepest such
    neighbour, where it lands on the surface; rounds repeat until no column is
    unstable. A settled surface therefore has no neighbour step steeper than the
    angle of repose by more than one cell (a grid resolves heights to one cell).
    Every move relocates one parcel: markers are conserved exactly. Rilling is
    deterministic (the steepest neighbour, the lowest column index on ties).

    Returns:
        ``(state, moves, settled)``; ``settled`` is False when the round cap of
        ``spec.max_rill_rounds`` stopped it first.
    """
    if not spec.rilling:
        return state, jnp.zeros((), jnp.int32), jnp.asarray(True)
    g = state.geometry
    cap = spec.max_rill_rounds or (g.nx * g.ny * g.nz + 1)

    def cond(carry):
        _, _, r, more = carry
        return more & (r < cap)

    def body(carry):
        st, moves, r, _ = carry
        st, mv, more = _rill_round(st, spec.tan_repose, spec.rill_radius)
        return st, moves + mv, r + 1, more

    st, moves, _, more = lax.while_loop(
        cond, body, (state, jnp.zeros((), jnp.int32), jnp.int32(0), jnp.asarray(True))
    )
    return st, moves, ~more


def settle(
    state: FlowState, spec: CaveSpec
) -> tuple[FlowState, jax.Array, jax.Array, jax.Array]:
    """Free fall, then rilling: ``(state, fallen, rilled, settled)``."""
    st, fallen = free_fall(state)
    st, rilled, ok = rill(st, spec)
    return st, fallen, rilled, ok


def cave_profile(state: FlowState, cave: CaveState) -> dict[str, jax.Array]:
    """Cave back, top of the broken column and air gap per plan column, m ``(nx, ny)``.

    See :class:`CaveRecord` for the definitions (NaN without a cave back).
    """
    c = _codes(state)
    h = state.geometry.cell_size
    dt = cave.excess.dtype
    kb, has_back, g, allowance, gap = _gap_cells(c, cave.excess)
    back = jnp.where(has_back, kb.astype(dt) * h, jnp.nan)
    muck = ((g + 1).astype(dt) + allowance) * h
    # a surveyed shape can cave more rock than the gap holds swollen: the broken
    # column is then choked up to the cave back (air gap 0), not above it
    muck = jnp.where(has_back, jnp.minimum(muck, back), muck)
    air = jnp.where(has_back, jnp.maximum(gap, 0.0) * h, jnp.nan)
    return dict(
        cave_back_m=back.T,
        muck_top_m=jnp.where(kb > 0, muck, jnp.nan).T,
        air_gap_m=air.T,
    )


def record_cave(state, cave, caved, fallen, rilled, settled) -> CaveRecord:
    """The :class:`CaveRecord` of a state after its period."""
    p = cave_profile(state, cave)
    return CaveRecord(
        cave_back_m=p["cave_back_m"],
        muck_top_m=p["muck_top_m"],
        air_gap_m=p["air_gap_m"],
        caved_cells=jnp.asarray(caved, jnp.int32),
        fallen=jnp.asarray(fallen, jnp.int32),
        rilled=jnp.asarray(rilled, jnp.int32),
        rill_settled=jnp.asarray(settled),
    )


def cave_before_draw(state, cave, mask, spec):
    """Steps 1-2 of a period (module docstring): cave growth to ``mask`` (None: no
    surveyed shape), rule-driven propagation and free fall (pure; jit/vmap).

    Returns ``(state, cave, cells caved, parcels fallen)``."""
    n1 = jnp.zeros((), jnp.int32)
    if mask is not None:
        state, cave, n1 = cave_to(state, cave, mask, spec)
    state, cave, n2 = propagate(state, cave, spec)
    state, f1 = free_fall(state, period=state.period)
    return state, cave, n1 + n2, f1


def cave_after_draw(state, cave, spec, caved, fallen):
    """Steps 4-5 of a period: free fall and rilling after the draw, and the
    :class:`CaveRecord` (pure; jit/vmap). Returns ``(state, record)``."""
    state, f2, rilled, ok = settle(state, spec)
    return state, record_cave(state, cave, caved, fallen + f2, rilled, ok)


def cave_period(
    state: FlowState,
    cave: CaveState,
    mask: jax.Array | None,
    tonnes: jax.Array,
    params,
    spec: CaveSpec,
    *,
    key: jax.Array,
    backend: str = "jax",
):
    """One period of a growing cave (pure; jit/vmap with ``backend="jax"``).

    :func:`cave_before_draw`, the draw (:func:`jaxcave.flow.run_period`, same key
    use) and :func:`cave_after_draw` (module docstring).

    Returns:
        ``(state, cave, PeriodRecord, CaveRecord)``.
    """
    from ._kernel import run_period

    state, cave, caved, fallen = cave_before_draw(state, cave, mask, spec)
    state, rec = run_period(state, tonnes, params, key=key, backend=backend)
    state, crec = cave_after_draw(state, cave, spec, caved, fallen)
    return state, cave, rec, crec


def parcel_balance(state: FlowState, cave: CaveState) -> dict:
    """Exact parcel bookkeeping of one (unbatched) state, on the host.

    Every block that has a parcel (granular at the start or caved since) must be in
    the grid or in the extraction log exactly once, and nothing else may be.

    Returns:
        dict: ``parcels`` (blocks with a parcel), ``in_grid``, ``drawn``,
        ``tonnes_expected`` / ``tonnes_accounted`` (in-situ tonnes), ``duplicated``
        and ``missing`` (counts of markers seen twice / never), ``unexpected``
        (markers of blocks without a parcel) and ``ok``.
    """
    g = state.geometry
    grid = np.asarray(_codes(state)).reshape(-1)
    n = min(int(state.log_count), g.log_capacity)
    log = np.asarray(state.log_marker)[:n]
    seen = np.concatenate([grid[grid >= 0], log])
    N = g.nx * g.ny * g.nz
    count = np.bincount(seen, minlength=N)
    has = np.asarray(cave.has_parcel)
    t = np.asarray(state.parcel_density, float) * g.cell_size**3 / 1000.0
    out = dict(
        parcels=int(has.sum()),
        in_grid=int((grid >= 0).sum()),
        drawn=int(n),
        tonnes_expected=float(t[has].sum()),
        tonnes_accounted=float((t * count).sum()),
        duplicated=int((count > 1).sum()),
        missing=int((has & (count == 0)).sum()),
        unexpected=int((~has & (count > 0)).sum()),
    )
    out["ok"] = (
        out["duplicated"] == 0
        and out["missing"] == 0
        and out["unexpected"] == 0
        and int(state.log_count) <= g.log_capacity
    )
    return out


def drawpoint_air_gap(air_gap_m, drawpoints) -> tuple[np.ndarray, np.ndarray]:
    """Air gap per drawbell: mean and max over the plan columns of each drawpoint's
    footprint, ``(..., D)`` from maps ``(..., nx, ny)`` (NaN columns ignored; NaN
    when the footprint has no cave back)."""
    a = np.asarray(air_gap_m, float)
    means, maxs = [], []
    for fp in drawpoints.cells:
        cols = sorted({(i, j) for i, j, _ in fp})
        v = np.stack([a[..., i, j] for i, j in cols], axis=-1)
        ok = np.isfinite(v)
        cnt = ok.sum(axis=-1)
        s = np.where(ok, v, 0.0).sum(axis=-1)
        means.append(np.where(cnt > 0, s / np.maximum(cnt, 1), np.nan))
        maxs.append(np.where(cnt > 0, np.where(ok, v, -np.inf).max(axis=-1), np.nan))
    return np.stack(means, axis=-1), np.stack(maxs, axis=-1)


def cave_cells_check(block_model, mask: np.ndarray, what: str = "cave shape") -> None:
    """Raise ``ValueError`` when a cell that can cave has no valid flow properties
    (material id out of range, density or d50 not finite and > 0)."""
    m = np.asarray(mask, bool)
    mat = np.asarray(block_model.material)
    for name, arr, bad in (
        ("material", mat, (mat < 0) | (mat >= block_model.n_materials)),
        ("density", np.asarray(block_model.density), None),
        ("d50", np.asarray(block_model.d50), None),
    ):
        if bad is None:
            bad = ~np.isfinite(arr) | (arr <= 0)
        hit = m & bad
        if hit.any():
            idx = tuple(int(v) for v in np.argwhere(hit)[0])
            raise ValueError(
                f"{what}: cell {idx} can cave but its {name} is {arr[idx]!r}; "
                "expected a material id in range and a finite density and d50 > 0"
            )


class CaveRun(eqx.Module):
    """Result of :func:`simulate_cave` (batched over replicates for the ensemble).

    Attributes:
        state, cave: the final flow and cave states.
        history: :class:`PeriodRecord` stacked over periods.
        cave_history: :class:`CaveRecord` stacked over periods, plus the state
            before the first draw is not recorded (see ``initial``).
        initial: the :class:`CaveRecord` of the start (no period drawn).
    """

    state: FlowState
    cave: CaveState
    history: object
    cave_history: CaveRecord
    initial: CaveRecord


@eqx.filter_jit
def _period_jit(state, cave, mask, tonnes, params, spec, key, backend):
    return cave_period(
        state, cave, mask, tonnes, params, spec, key=key, backend=backend
    )


@eqx.filter_jit
def _period_vmap(states, caves, mask, tonnes, params, spec, keys, backend):
    return jax.vmap(
        lambda s, c, k: cave_period(
            s, c, mask, tonnes, params, spec, key=k, backend=backend
        )
    )(states, caves, keys)


def prepare_cave(block_model, drawpoints, schedule, spec, *, shapes=None,
                 solid=None, fresh=True, draw_count="nearest"):  # fmt: skip
    """Check a cave run's inputs and make its initial states.

    The log capacity covers every cell that may join the flow (the shapes, and
    with propagation every cell above a caved one), so a run in chunks makes its
    states once from the whole schedule; ``draw_count``: the runs'
    ``FlowParams.draw_count`` (the Bernoulli count may draw more cells).

    Returns:
        ``(schedule (P, D), shapes or None, FlowState, CaveState)``; the states
        are None with ``fresh=False``.
    """
    from ._model import make_schedule
    from ._simulate import log_capacity_for
    from ._state import init_state

    sched = make_schedule(drawpoints, schedule)
    P = sched.shape[0]
    nxyz = block_model.shape
    if shapes is not None:
        shapes = np.asarray(shapes, bool)
        if shapes.ndim != 4 or shapes.shape[1:] != nxyz:
            raise ValueError(
                "shapes: expected (S, nx, ny, nz) booleans with (nx, ny, nz) = "
                f"{nxyz}, got shape {shapes.shape}"
            )
        if shapes.shape[0] > P:
            raise ValueError(
                f"shapes: {shapes.shape[0]} cave shapes for {P} periods; expected at "
                "most one per period"
            )
    gran = np.asarray(block_model.granular)
    can = np.zeros(nxyz, bool)
    if shapes is not None:
        can |= shapes.any(axis=0)
    if spec.propagation:
        # any solid cell above the caved part of a caved column can join
        cav = np.asarray(block_model.cave) | can
        k = np.arange(nxyz[2])
        lowest = np.where(cav.any(axis=2), np.argmax(cav, axis=2), nxyz[2])
        can |= k[None, None, :] >= lowest[..., None]
    can &= ~np.asarray(block_model.cave)
    if solid is not None:
        solid = np.asarray(solid, bool)
        if solid.shape != nxyz:
            raise ValueError(
                f"solid: expected (nx, ny, nz) = {nxyz} booleans, got shape "
                f"{solid.shape}"
            )
        can &= ~solid
    cave_cells_check(block_model, can)
    if spec.swell.shape[0] not in (1, block_model.n_materials):
        raise ValueError(
            f"CaveSpec.swell: {spec.swell.shape[0]} values for "
            f"{block_model.n_materials} materials; expected one or one per material"
        )
    if not fresh:
        return sched, shapes, None, None
    # the origin log must hold the cells that may join, too
    tmp = eqx.tree_at(lambda b: b.cave, block_model, jnp.asarray(gran | can))
    cap = log_capacity_for(tmp, sched, draw_count)
    st0 = init_state(block_model, drawpoints, log_capacity=cap)
    return sched, shapes, st0, init_cave_state(st0, solid)


def simulate_cave(
    block_model,
    drawpoints,
    schedule,
    params,
    spec: CaveSpec,
    *,
    key: jax.Array,
    shapes=None,
    solid=None,
    backend: str = "jax",
    progress: bool | None = None,
    start: tuple[FlowState, CaveState] | None = None,
) -> CaveRun:
    """Run a draw schedule with the cave changing between periods.

    Args:
        block_model: the block model; its cave mask is the cave at the start.
        drawpoints, schedule, params: as :func:`jaxcave.flow.simulate`.
        spec: swell, rilling and propagation (:class:`CaveSpec`).
        key: the run's key, used by the draw exactly as in ``simulate``.
        shapes: optional ``(S, nx, ny, nz)`` booleans, S <= periods: the cave shape
            of period ``p < S`` (cells caved before its draw; cells never heal).
        solid: optional ``(nx, ny, nz)`` booleans: cells that never cave
            (:class:`CaveState`).
        backend: the draw's backend (``"jax"``, ``"native"``, ``"auto"``); the
            cave steps are the same JAX functions for every backend.
        progress: tqdm bar over periods.
        start: continue from these states (a run in chunks: the states after the
            earlier periods, made by :func:`prepare_cave` from the whole
            schedule); ``schedule`` and ``shapes`` are then the remaining
            periods'. The result equals the matching part of one run bit for bit.

    Returns:
        A :class:`CaveRun` (``initial``: the record of the state it started from).
    """

    from ._native import resolve_backend

    backend = resolve_backend(backend)
    sched, shapes, st, cv = prepare_cave(
        block_model, drawpoints, schedule, spec, shapes=shapes, solid=solid,
        fresh=start is None, draw_count=params.draw_count,
    )  # fmt: skip
    if start is not None:
        st, cv = start
    initial = record_cave(st, cv, 0, 0, 0, True)

    def step(st, cv, mask, tonnes):
        return _period_jit(st, cv, mask, tonnes, params, spec, key, backend)

    return _run_periods(step, st, cv, sched, shapes, progress, initial, axis=0)


def simulate_cave_ensemble(
    block_model,
    drawpoints,
    schedule,
    params,
    spec: CaveSpec,
    *,
    keys: jax.Array,
    shapes=None,
    solid=None,
    backend: str = "jax",
    progress: bool | None = None,
    start: tuple[FlowState, CaveState] | None = None,
) -> CaveRun:
    """Replicates of :func:`simulate_cave`, one per key (vmapped per period; the
    native backend runs the replicates of a draw on its thread pool). Replicate
    ``r`` equals ``simulate_cave(..., key=keys[r])``. Results have a leading
    replicate axis R (histories ``(R, P, ...)``); ``start``: batched states to
    continue from (as :func:`simulate_cave`)."""

    from ._native import resolve_backend

    backend = resolve_backend(backend)
    R = keys.shape[0]
    if R < 1:
        raise ValueError(f"keys: expected at least one replicate, got {keys.shape}")
    sched, shapes, st0, cv0 = prepare_cave(
        block_model, drawpoints, schedule, spec, shapes=shapes, solid=solid,
        fresh=start is None, draw_count=params.draw_count,
    )  # fmt: skip
    if start is None:
        initial = record_cave(st0, cv0, 0, 0, 0, True)
        bcast = lambda t: jax.tree.map(  # noqa: E731
            lambda x: jnp.broadcast_to(x, (R, *x.shape)), t
        )
        st, cv = bcast(st0), bcast(cv0)
    else:
        st, cv = start
        initial = jax.vmap(lambda s, c: record_cave(s, c, 0, 0, 0, True))(st, cv)

    def step(st, cv, mask, tonnes):
        return _period_vmap(st, cv, mask, tonnes, params, spec, keys, backend)

    return _run_periods(step, st, cv, sched, shapes, progress, initial, axis=1)


def _run_periods(step, st, cv, sched, shapes, progress, initial, axis) -> CaveRun:
    """The period loop of both drivers: period ``p`` draws ``sched[p]`` after the
    cave steps with shape ``p`` (if any); records stacked on ``axis`` (the period
    axis: 0 for one run, 1 behind the replicate axis of an ensemble)."""
    from tqdm import tqdm

    dt = st.parcel_density.dtype
    recs, crecs = [], []
    # periods past the surveyed shapes cave to an empty mask (no cell is added:
    # the same result as no mask), so every period of a run with shapes has the
    # same arguments and the period step compiles once, not twice
    empty = None if shapes is None else jnp.zeros(shapes.shape[1:], shapes.dtype)
    for p in tqdm(
        range(sched.shape[0]),
        desc="cave periods",
        disable=None if progress is None else not progress,
    ):
        mask = empty if shapes is None or p >= shapes.shape[0] else shapes[p]
        st, cv, rec, crec = step(st, cv, mask, jnp.asarray(sched[p], dt))
        recs.append(rec)
        crecs.append(crec)
    stack = lambda xs: jax.tree.map(lambda *a: jnp.stack(a, axis=axis), *xs)  # noqa: E731
    return CaveRun(st, cv, stack(recs), stack(crecs), initial)
