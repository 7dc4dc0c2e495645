"""Stochastic cellular-automaton stress transmission (thesis, Paper 4, Eqs. 1-5).

A grid of cells (plan ``nx x ny``, ``nz`` levels, level 0 at the base) carries load
level by level from the top. A cell ``j`` carries its own weight plus what it
receives from the 9 cells above (Paper 4, Eq. 2)::

    P_j = gamma_j V + sum_i E_i P_i beta_ij,

where ``E_i`` is the buoyancy of the source (the fraction of its load passed down;
``1 - E_i`` is held by friction, Eq. 1) and ``beta_ij`` are inverse-distance weights
(Eq. 4) normalised over the source's 9 targets::

    beta_ij = m_j (1 / d_ij)^s_i / (sum_k m_k (1 / d_ik)^s_i [+ walls]),

with ``d`` in cell units (1, sqrt 2, sqrt 3), ``m_j = 0`` for a void target, ``R``
for a moving one and 1 otherwise. Eq. 3 of the paper writes a multinomial with
factorials of these distances; distances are not integers and the multinomial
would give the probability of a count vector, not a weight, so Eq. 3 is read as
"the 9 weights are the normalised probabilities of Eq. 4" (the same rule as the
flow simulator's void diffusion). The base (floor) is one more level without own
weight, so the floor load is ``E P`` of the bottom cells (this reproduces Eq. 5).

Which boundary applies, whether negative ``s`` is kept, and the flow condition are
configured objects (see ``docs/stress.md``). One replicate is a ``lax.scan`` over
levels; replicates are ``jax.vmap`` over keys.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Bool, Float

from .._validate import is_concrete as _concrete
from ._ca_boundary import AbstractBoundary, RenormaliseAtWalls
from ._ca_flow import FlowCondition

_OFFSETS = tuple((dx, dy) for dx in (-1, 0, 1) for dy in (-1, 0, 1))
# log of the distance to each target, in cell units: 1, sqrt 2 or sqrt 3.
_LOG_D = tuple(0.5 * math.log(1 + dx * dx + dy * dy) for dx, dy in _OFFSETS)
_LOG_D_MAX = 0.5 * math.log(3.0)


class StressGrid(eqx.Module):
    """The cells of a CA stress model.

    Arguments:
        density_kg_m3: (nx, ny, nz) density of each cell (the bulk density for
            granular material), kg/m^3; level ``k = 0`` is at the base.
        cell_size_m: edge of the cubic cells, m.
        void: (nx, ny, nz) bool, True for void cells (no weight, carry nothing).
            ``None``: no voids.
        moving: (nx, ny, nz) bool, True for cells in a movement zone (used only
            with a :class:`FlowCondition`). ``None``: none moving.
    """

    density_kg_m3: Float[Array, "nx ny nz"]
    cell_size_m: Float[Array, ""]
    void: Bool[Array, "nx ny nz"]
    moving: Bool[Array, "nx ny nz"]

    def __init__(self, density_kg_m3, cell_size_m, void=None, moving=None):
        density = jnp.asarray(density_kg_m3)
        if not jnp.issubdtype(density.dtype, jnp.floating):
            density = density.astype(jnp.asarray(1.0).dtype)
        self.density_kg_m3 = density
        self.cell_size_m = jnp.asarray(cell_size_m, dtype=density.dtype)
        shape = density.shape
        self.void = (
            jnp.zeros(shape, bool) if void is None else jnp.asarray(void, dtype=bool)
        )
        self.moving = (
            jnp.zeros(shape, bool)
            if moving is None
            else jnp.asarray(moving, dtype=bool)
        )

    def __check_init__(self):
        d = self.density_kg_m3
        if d.ndim != 3 or min(d.shape) < 1:
            raise ValueError(
                f"StressGrid.density_kg_m3 must be a non-empty (nx, ny, nz) array, "
                f"got shape {d.shape}"
            )
        for name in ("void", "moving"):
            m = getattr(self, name)
            if m.shape != d.shape:
                raise ValueError(
                    f"StressGrid.{name} has shape {m.shape}, expected the density "
                    f"shape {d.shape}"
                )
        if self.cell_size_m.shape != ():
            raise ValueError(
                f"StressGrid.cell_size_m must be a scalar, got {self.cell_size_m.shape}"
            )
        if _concrete(self.cell_size_m):
            c = float(self.cell_size_m)
            if not (math.isfinite(c) and c > 0.0):
                raise ValueError(
                    f"StressGrid.cell_size_m must be finite and > 0 m, got {c}"
                )
        if _concrete(d):
            a = np.asarray(d)
            if np.isnan(a).any():
                raise ValueError(
                    f"StressGrid.density_kg_m3 contains {int(np.isnan(a).sum())} NaN "
                    "value(s); expected finite densities >= 0 kg/m^3"
                )
            if not np.isfinite(a).all() or (a < 0).any():
                raise ValueError(
                    "StressGrid.density_kg_m3 must be finite and >= 0 kg/m^3, got "
                    f"min {a.min()} and max {a.max()}"
                )

    @property
    def shape(self) -> tuple[int, int, int]:
        return self.density_kg_m3.shape

    @property
    def cell_area_m2(self) -> Array:
        return self.cell_size_m * self.cell_size_m

    def cell_weight_N(self, g: float = 9.81) -> Array:
        """(nx, ny, nz) weight of every cell, gamma V (0 in voids), N."""
        w = self.density_kg_m3 * (g * self.cell_size_m**3)
        return jnp.where(self.void, jnp.zeros((), w.dtype), w)

    @classmethod
    def homogeneous(cls, shape, density_kg_m3, cell_size_m, dtype=None):
        """A grid of one density, without voids or moving cells."""
        dtype = jnp.asarray(1.0).dtype if dtype is None else dtype
        return cls(jnp.full(shape, density_kg_m3, dtype=dtype), cell_size_m)


class CAStressParams(eqx.Module):
    """Parameters of the static CA stress model (Paper 4, Eqs. 1-4 and 7).

    Arguments:
        E: buoyancy, the fraction of its load a cell passes down, in [0, 1].
        mu_s: mean of the distance exponent s of Eq. 4.
        sigma_s: standard deviation of s >= 0 (0: constant s = mu_s). Per cell,
            ``s = mu_s + sigma_s * eps`` with ``eps ~ N(0, 1)`` (reparameterised so
            gradients reach mu_s and sigma_s).
    """

    E: Array
    mu_s: Array
    sigma_s: Array

    def __init__(self, E: ArrayLike, mu_s: ArrayLike, sigma_s: ArrayLike = 0.0):
        E = jnp.asarray(E)
        if not jnp.issubdtype(E.dtype, jnp.floating):
            E = E.astype(jnp.asarray(1.0).dtype)
        self.E = E
        self.mu_s = jnp.asarray(mu_s, dtype=E.dtype)
        self.sigma_s = jnp.asarray(sigma_s, dtype=E.dtype)

    def __check_init__(self):
        if _concrete(self.E):
            e = np.asarray(self.E)
            if e.shape != () or not (0.0 <= float(e) <= 1.0):
                raise ValueError(
                    f"CAStressParams.E must be a scalar in [0, 1], got {e}"
                )
        if _concrete(self.mu_s) and not np.isfinite(np.asarray(self.mu_s)).all():
            raise ValueError(f"CAStressParams.mu_s must be finite, got {self.mu_s}")
        if _concrete(self.sigma_s):
            s = np.asarray(self.sigma_s)
            if not (np.isfinite(s).all() and (s >= 0).all()):
                raise ValueError(
                    f"CAStressParams.sigma_s must be finite and >= 0, got {s}"
                )


class CAStressResult(eqx.Module):
    """Output of :func:`ca_stress` for one replicate (leading axes under vmap).

    Fields:
        load_N: (nx, ny, nz) vertical load carried by each cell, N (``None`` when
            ``save_field=False``).
        base_load_N: (nx, ny) load delivered to the floor under each column, N.
        cell_area_m2: plan area of a cell, m^2.
        weight_N: total weight of the grid, N.
        retained_N: load held by friction, sum of (1 - E_i) P_i, N.
        dropped_N: load aimed at targets beyond the walls (DropAtWalls), N.
        stranded_N: load of cells with no admissible target (all void), N.
        Exactly, ``weight_N = base + retained + dropped + stranded``.
    """

    load_N: Array | None
    base_load_N: Array
    cell_area_m2: Array
    weight_N: Array
    retained_N: Array
    dropped_N: Array
    stranded_N: Array

    @property
    def stress_Pa(self) -> Array:
        """Vertical stress of every cell, load / cell plan area, Pa."""
        if self.load_N is None:
            raise ValueError("CAStressResult.load_N was not saved (save_field=False)")
        return self.load_N / self.cell_area_m2[..., None, None, None]

    @property
    def base_stress_Pa(self) -> Array:
        """(nx, ny) vertical stress on the floor, Pa."""
        return self.base_load_N / self.cell_area_m2[..., None, None]


def _movement_height(grid: StressGrid) -> Array:
    moving = grid.moving & ~grid.void
    levels = jnp.any(moving, axis=(0, 1))
    k = jnp.arange(levels.shape[0])
    top = jnp.max(jnp.where(levels, k, -1))
    bottom = jnp.min(jnp.where(levels, k, levels.shape[0]))
    n = jnp.maximum(top - bottom + 1, 0).astype(grid.cell_size_m.dtype)
    return n * grid.cell_size_m


def _exponent_field_level(mu_s, sigma_s, key, eps, k, plan_shape, dtype):
    if eps is not None:
        e = eps
    elif key is not None:
        e = jax.random.normal(jax.random.fold_in(key, k), plan_shape, dtype)
    else:
        return jnp.broadcast_to(mu_s, plan_shape)
    return mu_s + sigma_s * e


def ca_stress(
    grid: StressGrid,
    params: CAStressParams,
    *,
    key: Array | None = None,
    eps: Array | None = None,
    flow: FlowCondition | None = None,
    boundary: AbstractBoundary = RenormaliseAtWalls(),
    clip_negative_s: bool = False,
    save_field: bool = True,
    g: float = 9.81,
) -> CAStressResult:
    """Vertical load field of one CA replicate (Paper 4, Eqs. 1-4; section 2.2).

    Arguments:
        grid: the cells (:class:`StressGrid`).
        params: E, mu_s, sigma_s (:class:`CAStressParams`).
        key: ``jax.random`` key for the per-cell s field; the normal deviate of
            level ``k`` is drawn from ``fold_in(key, k)`` so a key fixes the field
            (common random numbers across calls).
        eps: alternatively, a (nx, ny, nz) array of standard normals (e.g. from
            ``jaxcave.calibration.common_random_normals``). Without key and eps, s
            is the constant ``mu_s`` (then ``sigma_s`` must be 0).
        flow: optional :class:`FlowCondition` (relaxation R and E_min on the
            ``grid.moving`` cells). ``None``: static model.
        boundary: :class:`RenormaliseAtWalls` (default: the treatment every
            calibration of this package uses, static and during draw),
            :class:`DropAtWalls` (the thesis's description; it loses the load
            aimed beyond the walls, about half the base stress of the Castro et
            al. column, see docs/stress.md) or :class:`Periodic`.
        clip_negative_s: if True, use ``max(s, 0)``: a negative exponent would
            favour the far (diagonal) targets; clipping makes such cells spread
            uniformly instead. Default False keeps Eq. 4 as written.
        save_field: return the 3-D load field (False saves memory in ensembles).
        g: gravity, m/s^2.

    Returns:
        :class:`CAStressResult` (loads in N; ``.stress_Pa``, ``.base_stress_Pa``).
    """
    if eps is not None and eps.shape != grid.shape:
        raise ValueError(f"ca_stress: eps has shape {eps.shape}, expected {grid.shape}")
    if key is None and eps is None and _concrete(params.sigma_s):
        if float(params.sigma_s) != 0.0:
            raise ValueError(
                f"ca_stress: sigma_s = {float(params.sigma_s)} needs a key (or eps) "
                "to draw the s field"
            )
    return _ca_stress(
        grid,
        params,
        key=key,
        eps=eps,
        flow=flow,
        boundary=boundary,
        clip_negative_s=clip_negative_s,
        save_field=save_field,
        g=g,
    )


@eqx.filter_jit
def _ca_stress(
    grid, params, *, key, eps, flow, boundary, clip_negative_s, save_field, g
):
    dtype = grid.density_kg_m3.dtype
    nx, ny, nz = grid.shape
    E = jnp.asarray(params.E, dtype)
    E = eqx.error_if(E, (E < 0) | (E > 1) | jnp.isnan(E), "ca_stress: E outside [0, 1]")
    mu_s = jnp.asarray(params.mu_s, dtype)
    mu_s = eqx.error_if(mu_s, ~jnp.isfinite(mu_s), "ca_stress: mu_s not finite")
    sigma_s = eqx.error_if(
        jnp.asarray(params.sigma_s, dtype),
        ~(params.sigma_s >= 0) | ~jnp.isfinite(params.sigma_s),
        "ca_stress: sigma_s not finite and >= 0",
    )
    weight = grid.cell_weight_N(g)
    weight = eqx.error_if(
        weight, jnp.any(jnp.isnan(weight) | (weight < 0)), "ca_stress: bad densities"
    )
    solid = ~grid.void
    if flow is None:
        moving = jnp.zeros(grid.shape, bool)
        R = jnp.ones((), dtype)
        E_moving = E
    else:
        moving = grid.moving & solid
        R = jnp.asarray(flow.R, dtype)
        R = eqx.error_if(R, ~((R >= 0) & (R <= 1)), "ca_stress: flow.R outside [0, 1]")
        h = flow.movement_height_m
        h = _movement_height(grid) if h is None else jnp.asarray(h, dtype)
        E_moving = jnp.asarray(flow.E_min(h), dtype)
        E_moving = eqx.error_if(
            E_moving,
            jnp.any(~((E_moving >= 0) & (E_moving <= 1))),
            "ca_stress: flow.E_min outside [0, 1]",
        )

    # Level-major arrays, top level first; each step also needs the level below
    # (the floor, below level 0: solid, not moving, no weight).
    def to_levels(a):
        return jnp.moveaxis(a, 2, 0)[::-1]

    floor = jnp.ones((1, nx, ny), bool)
    solid_below = jnp.concatenate([to_levels(solid)[1:], floor])
    moving_below = jnp.concatenate([to_levels(moving)[1:], ~floor])
    xs = dict(
        k=jnp.arange(nz - 1, -1, -1),
        weight=to_levels(weight),
        moving=to_levels(moving),
        solid_below=solid_below,
        moving_below=moving_below,
    )
    if eps is not None:
        xs["eps"] = to_levels(jnp.asarray(eps, dtype))
    # Outside-the-plan indicator of every target (constant over levels).
    ones = jnp.ones((nx, ny), dtype)
    outside = (
        [1 - boundary.gather(ones, dx, dy, 0.0) for dx, dy in _OFFSETS]
        if boundary.drop_outside
        else None
    )
    zero = jnp.zeros((), dtype)

    def step(carry, x):
        received, retained, dropped, stranded = carry
        load = x["weight"] + received
        s = _exponent_field_level(
            mu_s, sigma_s, key, x.get("eps"), x["k"], (nx, ny), dtype
        )
        if clip_negative_s:
            s = jnp.maximum(s, zero)
        e_cell = jnp.where(x["moving"], E_moving, E)
        passed = e_cell * load
        # Stable (1/d)^s: divide every weight by the largest, exp(max(0, -s ln d3)).
        shift = jnp.maximum(zero, -s * _LOG_D_MAX)
        raw = [jnp.exp(-s * ld - shift) for ld in _LOG_D]
        factor = jnp.where(x["moving_below"], R, jnp.ones((), dtype))
        admissible = [
            raw[i]
            * boundary.gather(jnp.where(x["solid_below"], factor, zero), dx, dy, 0.0)
            for i, (dx, dy) in enumerate(_OFFSETS)
        ]
        denom = sum(admissible)
        out_share = (
            sum(r * o for r, o in zip(raw, outside, strict=True)) if outside else zero
        )
        denom = denom + out_share
        ok = denom > 0
        safe = jnp.where(ok, denom, jnp.ones((), dtype))
        scale = jnp.where(ok, passed / safe, zero)
        new_received = sum(
            boundary.scatter(a * scale, dx, dy)
            for a, (dx, dy) in zip(admissible, _OFFSETS, strict=True)
        )
        carry = (
            new_received,
            retained + jnp.sum(load - passed),
            dropped + jnp.sum(out_share * scale),
            stranded + jnp.sum(jnp.where(ok, zero, passed)),
        )
        return carry, (load if save_field else None)

    init = (jnp.zeros((nx, ny), dtype), zero, zero, zero)
    (base, retained, dropped, stranded), loads = jax.lax.scan(step, init, xs)
    load_field = None if loads is None else jnp.moveaxis(loads[::-1], 0, 2)
    return CAStressResult(
        load_N=load_field,
        base_load_N=base,
        cell_area_m2=grid.cell_area_m2,
        weight_N=jnp.sum(weight),
        retained_N=retained,
        dropped_N=dropped,
        stranded_N=stranded,
    )


def ca_stress_ensemble(
    grid: StressGrid,
    params: CAStressParams,
    *,
    key: Array,
    n: int,
    batch_size: int | None = None,
    **kwargs,
) -> CAStressResult:
    """``n`` replicates of :func:`ca_stress` with s fields from ``split(key, n)``.

    Replicates are ``vmap``-ed; with ``batch_size`` they run ``batch_size`` at a time
    (``lax.map``) to bound memory. Every field of the result gains a leading axis n.
    Other keyword arguments go to :func:`ca_stress`.
    """
    keys = jax.random.split(key, n)

    def one(k):
        return ca_stress(grid, params, key=k, **kwargs)

    if batch_size is None:
        return jax.vmap(one)(keys)
    return jax.lax.map(one, keys, batch_size=batch_size)


def _safe_sqrt(x):
    pos = x > 0
    return jnp.where(pos, jnp.sqrt(jnp.where(pos, x, jnp.ones_like(x))), 0 * x)


def base_stress_statistics(
    base_stress_Pa: Array,
    footprint: Array | None = None,
    *,
    over: str = "cells",
) -> tuple[Array, Array]:
    """Mean and standard deviation of the base stress over a footprint.

    Arguments:
        base_stress_Pa: (..., nx, ny) floor stress, leading axes are replicates.
        footprint: (nx, ny) bool, the cells under the sensor. ``None``: all.
        over: ``"cells"``: mean and (population) std over every footprint cell of
            every replicate, the spread a single-cell sensor would see;
            ``"replicates"``: the footprint mean of each replicate, then its mean
            and sample std (ddof 1) over replicates, the spread of a sensor that
            covers the footprint in repeated fillings.

    Returns:
        (mean, std), Pa.
    """
    x = jnp.asarray(base_stress_Pa)
    if x.ndim < 2:
        raise ValueError(f"base_stress_Pa must be (..., nx, ny), got shape {x.shape}")
    fp = (
        jnp.ones(x.shape[-2:], bool)
        if footprint is None
        else jnp.asarray(footprint, dtype=bool)
    )
    if fp.shape != x.shape[-2:]:
        raise ValueError(
            f"footprint has shape {fp.shape}, expected the plan shape {x.shape[-2:]}"
        )
    w = jnp.broadcast_to(fp, x.shape).astype(x.dtype)
    if over == "cells":
        n = jnp.sum(w)
        mean = jnp.sum(w * x) / n
        var = jnp.sum(w * (x - mean) ** 2) / n
        return mean, _safe_sqrt(var)
    if over == "replicates":
        per = jnp.sum(w * x, axis=(-2, -1)) / jnp.sum(fp).astype(x.dtype)
        per = per.reshape(-1)
        if per.shape[0] < 2:
            raise ValueError("over='replicates' needs at least 2 replicates")
        mean = jnp.mean(per)
        var = jnp.sum((per - mean) ** 2) / (per.shape[0] - 1)
        return mean, _safe_sqrt(var)
    raise ValueError(f"over must be 'cells' or 'replicates', got {over!r}")
