"""Flow state: the marker grid, Lagrangian parcel arrays, voids in flight, the log.

Layout (why): only one grid moves. The grid holds, per position, the *marker* of the
parcel there (its original cell id, ``(i * ny + j) * nz + k``) or a negative code.
Everything a parcel carries (material, density, d50, attributes, when it last moved,
how far it travelled) lives in parcel arrays indexed by marker, so a move writes two
grid cells instead of one cell per property, and the properties travel with the
material by construction. ``parcel_d50`` is state, so a fragmentation model can
update it between periods; the transition rule reads it every step.

The grid is stored flat in ``(z, y, x)`` order, x fastest, padded with one ring of
solid rock in x and y and one layer of air above the top: the 9 cells above any
void are then contiguous triples and need no bounds checks.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import BlockModel, Drawpoints

__all__ = [
    "FlowState",
    "Geometry",
    "init_state",
    "replicate",
    "replicate_axes",
    "batch_states",
    "SHARED_FIELDS",
    "VOID",
    "GAP",
    "AIR",
    "ROCK",
]

# Negative grid codes; markers are >= 0.
VOID = -1  # a void in flight
GAP = -2  # a settled void that has no granular cell above (air gap)
AIR = -3  # above the free surface
ROCK = -4  # solid (uncaved) rock and the padding


@dataclasses.dataclass(frozen=True)
class Geometry:
    """Static sizes of a flow problem (hashable, so it is a static pytree field)."""

    nx: int
    ny: int
    nz: int
    cell_size: float
    n_materials: int
    attribute_names: tuple[str, ...]
    n_drawpoints: int
    footprint: int  # max cells per drawpoint
    ring: int  # void slots per drawpoint
    log_capacity: int

    @property
    def sx(self) -> int:
        return self.nx + 2

    @property
    def sy(self) -> int:
        return self.ny + 2

    @property
    def sz(self) -> int:
        return self.nz + 1

    @property
    def size(self) -> int:
        return self.sx * self.sy * self.sz

    @property
    def n_slots(self) -> int:
        return self.n_drawpoints * self.ring

    def flat(self, i, j, k):
        """Padded flat index of user cell ``(i, j, k)``."""
        return (k * self.sy + (j + 1)) * self.sx + (i + 1)

    def unflat(self, idx):
        """User ``(i, j, k)`` of a padded flat index (numpy or jax ints)."""
        x = idx % self.sx - 1
        y = (idx // self.sx) % self.sy - 1
        z = idx // (self.sx * self.sy)
        return x, y, z


class FlowState(eqx.Module):
    """Complete state of a flow simulation after a period (a pytree; checkpointable).

    Grid and slots are internal; use the helpers in ``jaxcave.flow`` (``cell_markers``,
    ``extraction_log``, ``movement_zone``...) to read them in the user's layout.
    """

    grid: jax.Array  # int32 (size,): marker or code per padded position
    parcel_material: jax.Array  # int32 (N,)
    parcel_density: jax.Array  # float (N,), kg/m^3
    parcel_d50: jax.Array  # float (N,), m; read by the rule every step
    parcel_attributes: jax.Array  # float (A, N)
    parcel_last_moved: jax.Array  # int32 (N,): period of last displacement, -1 never
    parcel_distance: jax.Array  # float (N,): distance travelled, m
    slot_pos: jax.Array  # int32 (V,): padded flat index of each void in flight
    slot_birth: jax.Array  # int32 (V,): extraction index (age; smaller = older)
    slot_active: jax.Array  # bool (V,)
    dp_cells: jax.Array  # int32 (D, F): padded flat index, -1 for padding
    owed: jax.Array  # float (D,): tonnes owed, carried between periods
    emit_count: jax.Array  # int32 (D,): cells drawn so far per drawpoint
    ref_tonnes: jax.Array  # float (D,): mass of the last cell seen at the drawpoint
    log_marker: jax.Array  # int32 (L,): marker of each extracted cell, in order
    log_drawpoint: jax.Array  # int32 (L,)
    log_period: jax.Array  # int32 (L,)
    log_count: jax.Array  # int32 (): cells extracted so far
    period: jax.Array  # int32 (): index of the next period
    # Running sum, over every random choice the rule made (every void that drew a
    # destination, whether or not it got the cell), of [d/dn, d/dm] log p(chosen),
    # p = Eq. 4's probability over that choice's candidates: the score of the run's
    # likelihood, for unbiased gradients of expectations (flow.expected_grad).
    score: jax.Array  # float (2,)
    geometry: Geometry = eqx.field(static=True)


def init_state(
    block_model: BlockModel,
    drawpoints: Drawpoints,
    *,
    log_capacity: int = 4096,
    ring: int | None = None,
) -> FlowState:
    """Initial flow state of a block model (validates the drawpoints against it).

    Args:
        block_model: the block model.
        drawpoints: the drawpoints (validated: inside, caved, unique, with a path).
        log_capacity: how many extracted cells the origin log can hold (static).
        ring: void slots per drawpoint, the most voids of one drawpoint in flight
            at once (static). Default: half the column height plus 4 per
            footprint cell, enough when every void climbs; with a threshold > 1
            voids wait in the column and a drawpoint whose slots are all taken
            stops drawing until one frees, so give room for the voids the draw
            zone holds.

    Returns:
        A :class:`FlowState` at period 0.
    """
    drawpoints.validate(block_model)
    if ring is not None and not (int(ring) == ring and ring >= 1):
        raise ValueError(
            f"ring={ring!r}: expected an integer >= 1 (slots per drawpoint)"
        )
    nx, ny, nz = block_model.shape
    F = max(len(fp) for fp in drawpoints.cells)
    D = len(drawpoints)
    k0 = min(k for fp in drawpoints.cells for (_, _, k) in fp)
    geo = Geometry(
        nx=nx,
        ny=ny,
        nz=nz,
        cell_size=block_model.cell_size,
        n_materials=block_model.n_materials,
        attribute_names=tuple(block_model.attributes),
        n_drawpoints=D,
        footprint=F,
        # Voids of one drawpoint leave it every other sweep and climb one level per
        # sweep, so about half the column height is in flight at once.
        ring=max(4, (nz - k0 + 1) // 2 + 4 * F) if ring is None else int(ring),
        log_capacity=int(log_capacity),
    )
    gran = np.asarray(block_model.granular)
    cave = np.asarray(block_model.cave)
    air = np.asarray(block_model.air)
    inner = np.full((nx, ny, nz), ROCK, np.int32)
    inner[cave & air] = AIR
    inner[~cave & air] = AIR
    markers = np.arange(nx * ny * nz, dtype=np.int32).reshape(nx, ny, nz)
    inner[gran] = markers[gran]
    grid = np.full((geo.sz, geo.sy, geo.sx), ROCK, np.int32)
    grid[nz, :, :] = AIR  # the open top: a void reaching it leaves the model
    grid[:nz, 1:-1, 1:-1] = inner.transpose(2, 1, 0)
    dp = np.full((D, F), -1, np.int32)
    for d, fp in enumerate(drawpoints.cells):
        for f, (i, j, k) in enumerate(fp):
            dp[d, f] = geo.flat(i, j, k)
    dt = block_model.density.dtype
    N = nx * ny * nz
    V = geo.n_slots
    attrs = [block_model.attributes[a].reshape(N) for a in geo.attribute_names]
    tonnes0 = np.asarray(block_model.cell_tonnes)[
        tuple(np.asarray([fp[0] for fp in drawpoints.cells]).T)
    ]
    L = geo.log_capacity
    return FlowState(
        grid=jnp.asarray(grid.reshape(-1)),
        parcel_material=block_model.material.reshape(N),
        parcel_density=block_model.density.reshape(N),
        parcel_d50=block_model.d50.reshape(N),
        parcel_attributes=(jnp.stack(attrs) if attrs else jnp.zeros((0, N), dt)),
        parcel_last_moved=jnp.full((N,), -1, jnp.int32),
        parcel_distance=jnp.zeros((N,), dt),
        slot_pos=jnp.zeros((V,), jnp.int32),
        slot_birth=jnp.zeros((V,), jnp.int32),
        slot_active=jnp.zeros((V,), bool),
        dp_cells=jnp.asarray(dp),
        owed=jnp.zeros((D,), dt),
        emit_count=jnp.zeros((D,), jnp.int32),
        ref_tonnes=jnp.asarray(tonnes0, dt),
        log_marker=jnp.full((L,), -1, jnp.int32),
        log_drawpoint=jnp.full((L,), -1, jnp.int32),
        log_period=jnp.full((L,), -1, jnp.int32),
        log_count=jnp.zeros((), jnp.int32),
        period=jnp.zeros((), jnp.int32),
        score=jnp.zeros((2,), dt),
        geometry=geo,
    )


# Rank of each array field of one replicate. A batch of states (an ensemble) has a
# leading replicate axis on the fields that change per replicate; the parcel tables
# that every replicate shares (SHARED_FIELDS) keep one copy, without that axis, unless
# they differ per replicate (e.g. d50 after fragmentation).
_RANK = dict(
    grid=1,
    parcel_material=1,
    parcel_density=1,
    parcel_d50=1,
    parcel_attributes=2,
    parcel_last_moved=1,
    parcel_distance=1,
    slot_pos=1,
    slot_birth=1,
    slot_active=1,
    dp_cells=2,
    owed=1,
    emit_count=1,
    ref_tonnes=1,
    log_marker=1,
    log_drawpoint=1,
    log_period=1,
    log_count=0,
    period=0,
    score=1,
)
SHARED_FIELDS = ("parcel_material", "parcel_density", "parcel_d50", "parcel_attributes")


def replicate_axes(states: FlowState) -> FlowState:
    """``vmap`` axes of a batch of states: 0 on the fields with a replicate axis,
    None on the shared ones (a :class:`FlowState` of axes, for ``in_axes``)."""
    return dataclasses.replace(
        states,
        **{
            name: (0 if jnp.ndim(getattr(states, name)) > r else None)
            for name, r in _RANK.items()
        },
    )


def replicate(states: FlowState, r: int) -> FlowState:
    """Replicate ``r`` of a batch of states (an ensemble's result): the fields with
    a replicate axis are indexed, the shared parcel tables are kept."""
    spec = replicate_axes(states)
    return dataclasses.replace(
        states,
        **{
            name: (getattr(states, name)[r] if getattr(spec, name) == 0 else
                   getattr(states, name))
            for name in _RANK
        },
    )  # fmt: skip


def batch_states(state: FlowState, n: int) -> FlowState:
    """``n`` replicates of one state: per-replicate fields broadcast to a leading
    axis of ``n``, the shared parcel tables kept as one copy."""
    return dataclasses.replace(
        state,
        **{
            name: (getattr(state, name) if name in SHARED_FIELDS else
                   jnp.broadcast_to(getattr(state, name),
                                    (n, *jnp.shape(getattr(state, name)))))
            for name in _RANK
        },
    )  # fmt: skip
