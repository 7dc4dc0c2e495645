"""The cave shapes of a ``[cave]`` run, read once the block model is read.

:func:`build_cave` reads one cave shape per schedule period (surface CSVs or DXF
files, or one CSV of surfaces with a period column) on the block model's grid and
gives the initial cave mask and the :class:`jaxcave.flow.CaveSpec` of the run
(:func:`jaxcave.flow.simulate_cave`). Format: ``docs/cave.md``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import io
from ..flow import _cave as C
from ._cave_spec import CaveScenario
from ._errors import ScenarioError

__all__ = ["CaveInputs", "build_cave", "shape_stack"]


@dataclasses.dataclass(frozen=True, eq=False)
class CaveInputs:
    """What a cave run needs: the spec, the shapes per schedule period (None where a
    period has no shape of its own), the warning height (m) and the cells that
    never cave (a sparse model's absent blocks filled as solid rock; None: none)."""

    scenario: CaveScenario
    spec: C.CaveSpec
    shapes: tuple[np.ndarray | None, ...]
    warning_m: float
    solid: np.ndarray | None = None


def build_cave(
    scenario, table, cave, periods, solid=None
) -> tuple[np.ndarray, CaveInputs]:
    """Read the cave shapes of ``scenario.cave`` for the schedule's ``periods``.

    Returns ``(initial cave mask, CaveInputs)``: the initial mask is the inputs'
    cave (``inputs.cave_surface`` / ``cave_dxf``) joined with the first period's
    shape, or that shape alone, less the ``solid`` cells (never caved).
    """
    cs = scenario.cave
    missing = -np.inf if cs.missing_uncaved else None
    P = len(periods)
    shapes: list[np.ndarray | None] = [None] * P
    if cs.shapes is not None:
        if len(cs.shapes) > P:
            raise ScenarioError(
                scenario.path,
                f"{len(cs.shapes)} cave shapes for {P} schedule periods; expected at "
                "most one per period",
                field="cave.shapes",
            )
        layers = None if cs.dxf_layers is None else list(cs.dxf_layers)
        masks = io.read_cave_shapes(
            cs.shapes, table, layers=layers, missing=missing, decimal=scenario.decimal
        )
        for p, m in enumerate(masks):
            shapes[p] = m
    if cs.surfaces is not None:
        for p, m in io.read_cave_surface_periods_csv(
            cs.surfaces, table, periods, missing=missing, decimal=scenario.decimal
        ).items():
            shapes[p] = m
    first = shapes[0]
    if cave is None and first is None:
        if cs.propagation_limit_m is None:
            raise ScenarioError(
                scenario.path,
                "the cave at the start is unknown: give inputs.cave_surface or "
                "inputs.cave_dxf, or a cave shape for the first period",
                field="cave",
            )
    init = cave if first is None else (first if cave is None else (cave | first))
    if solid is not None:
        init = init & ~solid
    spec = C.CaveSpec(
        swell=cs.swell,
        repose_deg=cs.repose_deg,
        propagation_limit_m=cs.propagation_limit_m,
        propagation_rate_m=cs.propagation_rate_m or 0.0,
        rill_radius=cs.rill_radius,
    )
    return init, CaveInputs(cs, spec, tuple(shapes), cs.air_gap_warning_m, solid)


def shape_stack(ci: CaveInputs, nxyz) -> np.ndarray | None:
    """Shapes as the ``(S, nx, ny, nz)`` stack of simulate_cave: a period without a
    shape of its own repeats the one before (a no-op: caved cells never heal)."""
    last = max((p for p, m in enumerate(ci.shapes) if m is not None), default=None)
    if last is None:
        return None
    out, cur = [], np.zeros(nxyz, bool)
    for p in range(last + 1):
        if ci.shapes[p] is not None:
            cur = cur | ci.shapes[p]
        out.append(cur)
    return np.stack(out)
