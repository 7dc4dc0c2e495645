"""Inputs of the gravity-flow cellular automaton: block model, drawpoints, parameters.

Thesis section 2.5 and Paper 5 (Eqs. 1-4). All three are ``equinox.Module`` pytrees:
arrays are fields, sizes and names are static. Concrete values are validated in
``__check_init__`` (skipped for tracers so the objects stay constructible in jit).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .._validate import is_concrete as _concrete

__all__ = [
    "BlockModel",
    "DRAW_COUNTS",
    "Drawpoints",
    "FlowParams",
    "ORDERS",
    "make_schedule",
]

#: Processing orders of the voids of a period (docs/flow.md, "Processing order");
#: ``FlowParams`` defaults to ``"sequential"``.
ORDERS = ("sweep", "sequential")
#: How a period's scheduled tonnes become whole cells (``FlowParams.draw_count``;
#: docs/flow.md, "Gradients with respect to the schedule"); default ``"nearest"``.
DRAW_COUNTS = ("nearest", "bernoulli")


#: Largest n of Eq. 4 accepted (thesis 2.5.1: 3-10 on 2 m cells). At n = 100 a
#: diagonal neighbour weighs sqrt(2)^-100 = 9e-16 of the cell straight above: the
#: rule is vertical flow to double precision, and a larger n changes nothing but
#: hides a unit or typing mistake.
MAX_N = 100.0
#: Largest m of Eq. 4 accepted (the thesis tests 0-10 and sees no change above
#: about 3). At m = 50 a d50 ratio of 2 already weighs 2^50 = 1e15, and d50^-m
#: stays finite in double precision for every d50 >= 1 mm.
MAX_M = 50.0
_BOUND_WHY = {
    "n": f"above {MAX_N:g} the rule is vertical flow to double precision",
    "m": f"above {MAX_M:g} the d50 term is all-or-nothing and d50^-m overflows",
}


def _float_dtype():
    return jnp.float64 if jax.config.jax_enable_x64 else jnp.float32


class FlowParams(eqx.Module):
    """Parameters of the transition rule (Paper 5, Eq. 4 and Eqs. 2-3).

    Args:
        n: distance exponent of Eq. 4 (0 <= n <= :data:`MAX_N` = 100; 3-10 for
            2 m cells, thesis 2.5.1).
        m: d50 exponent of Eq. 4 (0 <= m <= :data:`MAX_M` = 50; m = 0 switches
            the migration logic off).
        threshold: minimum number of voids in the 3x3x2 neighbourhood of a void
            (itself included, Eq. 2) for it to move (Eq. 3). Static integer >= 1.
        order: the processing order of the voids of a period, a model choice
            (static; docs/flow.md, "Processing order"): ``"sequential"``
            (default: drawpoints draw in turn and each new void is carried as far
            as it goes before the next draw; the order every calibration in
            :mod:`jaxcave.scenarios` was fitted in) or ``"sweep"`` (synchronous
            sweeps, every void in flight moves at most once per sweep against the
            start-of-sweep grid). Both backends follow the same order for the
            same value.
        score: whether a period accumulates ``FlowState.score``, the d/dn and
            d/dm log-probability of its random choices (static; default False).
            Only a gradient estimate reads it:
            :func:`~jaxcave.flow.expected_grad` and the fits built on it switch
            it on themselves; a caller of
            :func:`~jaxcave.flow.score_function_estimate` on its own runs passes
            ``score=True``. The trajectory is the same for the same key either
            way; what the score costs on the mine grid, per kernel, is measured
            in docs/performance.md.
        draw_count: how a period's tonnes owed become whole cells (static):
            ``"nearest"`` (default: a drawpoint draws while it owes at least half
            a cell, the remainder carried to the next period, so every output is
            piecewise constant in the tonnes) or ``"bernoulli"`` (the count is
            ``floor(x) + Bernoulli(x - floor(x))``, ``x`` the tonnes owed over
            the tonnes of the drawpoint's next cell: its mean is the tonnes, and
            the expected outputs are differentiable in them, see
            :func:`~jaxcave.flow.schedule_grad`). Same key, same run in either.
    """

    n: jax.Array
    m: jax.Array
    threshold: int = eqx.field(static=True, default=1)
    order: str = eqx.field(static=True, default="sequential")
    score: bool = eqx.field(static=True, default=False)
    draw_count: str = eqx.field(static=True, default="nearest")

    def __init__(
        self,
        n=4.0,
        m=0.0,
        threshold: int = 1,
        order: str = "sequential",
        *,
        score: bool = False,
        draw_count: str = "nearest",
    ):
        dt = _float_dtype()
        self.n = jnp.asarray(n, dt) if _concrete(n) else n
        self.m = jnp.asarray(m, dt) if _concrete(m) else m
        self.threshold = int(threshold)
        self.order = order
        self.score = bool(score) if isinstance(score, np.bool_) else score
        self.draw_count = draw_count

    def __check_init__(self):
        for name, top in (("n", MAX_N), ("m", MAX_M)):
            v = getattr(self, name)
            if _concrete(v):
                a = np.asarray(v)
                if not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > top):
                    shown = a.item() if a.size == 1 else a
                    raise ValueError(
                        f"FlowParams.{name}={shown!r}: expected a finite value in "
                        f"[0, {top:g}] ({_BOUND_WHY[name]})"
                    )
        if self.threshold < 1 or self.threshold > 18:
            raise ValueError(
                f"FlowParams.threshold={self.threshold!r}: expected an integer in "
                "1..18 (voids counted in the 3x3x2 neighbourhood, Eq. 2)"
            )
        if not isinstance(self.order, str) or self.order not in ORDERS:
            raise ValueError(
                f"FlowParams.order={self.order!r}: expected one of "
                f"{', '.join(repr(o) for o in ORDERS)} (the processing order of "
                "the voids of a period)"
            )
        if not isinstance(self.score, bool):
            raise ValueError(
                f"FlowParams.score={self.score!r}: expected True or False (whether "
                "a period accumulates FlowState.score)"
            )
        if not isinstance(self.draw_count, str) or self.draw_count not in DRAW_COUNTS:
            raise ValueError(
                f"FlowParams.draw_count={self.draw_count!r}: expected one of "
                f"{', '.join(repr(c) for c in DRAW_COUNTS)} (how a period's tonnes "
                "become whole cells)"
            )


class BlockModel(eqx.Module):
    """A 3D block model of cubic cells, indexed ``[i, j, k]`` = ``[x, y, z]``, z up.

    Args:
        material: integer material id per cell, ``(nx, ny, nz)``, ids ``>= 0``.
        density: in-situ density per cell in kg/m^3 (a cell weighs
            ``density * cell_size**3 / 1000`` tonnes).
        d50: mean fragment size per cell in m (Eq. 4).
        cave: boolean mask of broken (flowable) cells; ``False`` is solid rock
            (walls). Default: everything caved.
        air: boolean mask of cells above the free surface. Default: none.
        attributes: named per-cell float attributes carried with the material
            (grade, UCS, ...), each ``(nx, ny, nz)``.
        cell_size: cell edge in m.
        n_materials: number of material ids (default ``material.max() + 1``).
    """

    material: jax.Array
    density: jax.Array
    d50: jax.Array
    cave: jax.Array
    air: jax.Array
    attributes: dict[str, jax.Array]
    cell_size: float = eqx.field(static=True)
    n_materials: int = eqx.field(static=True)

    def __init__(
        self,
        material,
        density,
        d50,
        cave=None,
        air=None,
        attributes: Mapping[str, object] | None = None,
        cell_size: float = 2.0,
        n_materials: int | None = None,
    ):
        dt = _float_dtype()
        material = np.asarray(material)
        if material.ndim != 3:
            raise ValueError(
                f"BlockModel.material: expected a 3D (nx, ny, nz) array, got shape "
                f"{material.shape}"
            )
        shape = material.shape
        self.material = jnp.asarray(material, jnp.int32)
        self.density = jnp.broadcast_to(jnp.asarray(density, dt), shape)
        self.d50 = jnp.broadcast_to(jnp.asarray(d50, dt), shape)
        self.cave = jnp.ones(shape, bool) if cave is None else jnp.asarray(cave, bool)
        self.air = jnp.zeros(shape, bool) if air is None else jnp.asarray(air, bool)
        self.attributes = {
            str(k): jnp.broadcast_to(jnp.asarray(v, dt), shape)
            for k, v in (attributes or {}).items()
        }
        self.cell_size = float(cell_size)
        self.n_materials = (
            int(material.max()) + 1 if n_materials is None else int(n_materials)
        )

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.material.shape)

    @property
    def granular(self) -> jax.Array:
        """Cells that hold broken material at the start: in the cave, not air."""
        return self.cave & ~self.air

    @property
    def cell_tonnes(self) -> jax.Array:
        """Mass of each cell in tonnes."""
        return self.density * (self.cell_size**3 / 1000.0)

    def __check_init__(self):
        if not (self.cell_size > 0 and np.isfinite(self.cell_size)):
            raise ValueError(
                f"BlockModel.cell_size={self.cell_size!r}: expected a finite "
                "length > 0 in m"
            )
        shape = tuple(self.material.shape)
        for name in ("density", "d50", "cave", "air"):
            s = tuple(getattr(self, name).shape)
            if s != shape:
                raise ValueError(
                    f"BlockModel.{name}: shape {s} does not match material {shape}"
                )
        for name, v in self.attributes.items():
            if tuple(v.shape) != shape:
                raise ValueError(
                    f"BlockModel.attributes[{name!r}]: shape {tuple(v.shape)} does "
                    f"not match material {shape}"
                )
        if not all(_concrete(getattr(self, f)) for f in ("material", "density", "d50")):
            return
        gran = np.asarray(self.cave) & ~np.asarray(self.air)
        mat = np.asarray(self.material)
        if np.any(mat[gran] < 0) or np.any(mat[gran] >= self.n_materials):
            raise ValueError(
                f"BlockModel.material: ids must lie in 0..{self.n_materials - 1} "
                "in caved cells"
            )
        for name in ("density", "d50"):
            a = np.asarray(getattr(self, name))[gran]
            bad = ~np.isfinite(a) | (a <= 0)
            if np.any(bad):
                idx = np.argwhere(
                    gran
                    & ~(np.isfinite(getattr(self, name)) & (getattr(self, name) > 0))
                )[0]
                raise ValueError(
                    f"BlockModel.{name}: expected finite values > 0 in caved cells, "
                    f"got {a[bad][0]!r} at cell {tuple(int(i) for i in idx)}"
                )


class Drawpoints(eqx.Module):
    """Named drawpoints: each one cell or a footprint of cells (a drawbell).

    Args:
        names: unique drawpoint names.
        cells: per drawpoint either one ``(i, j, k)`` cell or a sequence of them.
    """

    names: tuple[str, ...] = eqx.field(static=True)
    cells: tuple[tuple[tuple[int, int, int], ...], ...] = eqx.field(static=True)

    def __init__(self, names: Sequence[str], cells: Sequence):
        names = tuple(str(n) for n in names)
        fps = []
        for c in cells:
            a = np.asarray(c, dtype=np.int64)
            if a.ndim == 1:
                a = a[None, :]
            if a.ndim != 2 or a.shape[1] != 3 or a.shape[0] < 1:
                raise ValueError(
                    f"Drawpoints.cells: expected (i, j, k) or a list of them, got {c!r}"
                )
            fps.append(tuple(tuple(int(v) for v in row) for row in a))
        self.names = names
        self.cells = tuple(fps)

    def __check_init__(self):
        if len(self.names) != len(self.cells):
            raise ValueError(
                f"Drawpoints: {len(self.names)} names but {len(self.cells)} cell "
                "entries"
            )
        if len(self.names) == 0:
            raise ValueError("Drawpoints.names: expected at least one drawpoint")
        seen = set()
        for n in self.names:
            if n in seen:
                raise ValueError(f"Drawpoints.names: duplicate drawpoint name {n!r}")
            seen.add(n)

    def __len__(self) -> int:
        return len(self.names)

    def validate(self, block_model: BlockModel) -> None:
        """Raise ``ValueError`` for cells outside the grid, in solid rock or air,
        shared between drawpoints, or with no caved cell above (no flow path)."""
        nx, ny, nz = block_model.shape
        gran = np.asarray(block_model.granular)
        cave = np.asarray(block_model.cave)
        owner: dict[tuple[int, int, int], str] = {}
        for name, fp in zip(self.names, self.cells, strict=True):
            for i, j, k in fp:
                if not (0 <= i < nx and 0 <= j < ny and 0 <= k < nz):
                    raise ValueError(
                        f"drawpoint {name!r}: cell {(i, j, k)} is outside the grid "
                        f"{(nx, ny, nz)}"
                    )
                if not gran[i, j, k]:
                    what = "solid rock" if not cave[i, j, k] else "air"
                    raise ValueError(
                        f"drawpoint {name!r}: cell {(i, j, k)} is in {what}; expected "
                        "a caved cell"
                    )
                if (i, j, k) in owner:
                    raise ValueError(
                        f"drawpoint {name!r}: cell {(i, j, k)} already belongs to "
                        f"drawpoint {owner[(i, j, k)]!r}"
                    )
                owner[(i, j, k)] = name
                if k + 1 < nz:
                    above = cave[max(i - 1, 0) : i + 2, max(j - 1, 0) : j + 2, k + 1]
                    if not above.any():
                        raise ValueError(
                            f"drawpoint {name!r}: no caved cell among the 9 cells "
                            f"above {(i, j, k)}; the cave mask gives no flow path"
                        )


def make_schedule(drawpoints: Drawpoints, schedule) -> np.ndarray:
    """Draw schedule as a ``(periods, drawpoints)`` array of tonnes.

    Args:
        drawpoints: the drawpoints.
        schedule: either an array ``(periods, len(drawpoints))`` of tonnes, or a
            mapping ``name -> sequence of tonnes per period`` (missing drawpoints
            draw nothing).

    Returns:
        float64 numpy array of tonnes. Raises ``ValueError`` for unknown names,
        ragged rows, negative or non-finite tonnes.
    """
    D = len(drawpoints)
    if isinstance(schedule, Mapping):
        unknown = [k for k in schedule if k not in drawpoints.names]
        if unknown:
            raise ValueError(
                f"schedule names unknown drawpoint(s) {unknown}; known: "
                f"{list(drawpoints.names)}"
            )
        lengths = {len(np.atleast_1d(v)) for v in schedule.values()}
        if len(lengths) > 1:
            raise ValueError(
                f"schedule: every drawpoint needs the same number of periods, got "
                f"lengths {sorted(lengths)}"
            )
        P = lengths.pop() if lengths else 0
        arr = np.zeros((P, D))
        for k, v in schedule.items():
            arr[:, drawpoints.names.index(k)] = np.atleast_1d(np.asarray(v, float))
    else:
        arr = np.asarray(schedule, dtype=float)
        if arr.ndim != 2 or arr.shape[1] != D:
            raise ValueError(
                f"schedule: expected shape (periods, {D}), got {arr.shape}"
            )
    bad = ~np.isfinite(arr) | (arr < 0)
    if np.any(bad):
        p, d = np.argwhere(bad)[0]
        raise ValueError(
            f"schedule: tonnes must be finite and >= 0, got {arr[p, d]!r} for "
            f"drawpoint {drawpoints.names[d]!r} in period {p}"
        )
    return arr
