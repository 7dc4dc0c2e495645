"""The draw column of each drawpoint: one definition of the tributary area, the
tonnes per metre of height of draw (HOD) and the column, used by the
draw-control rule (:mod:`._draw_control`), ``drawpoint_summary.csv`` and
``summary.json`` (:mod:`._report`), the HOD and dilution-entry maps
(:mod:`._figures`) and the draw-control report (:mod:`._draw_control_report`).

Definitions (``docs/planning.md``, "Height of draw and the draw column"):

- **Tributary area** of a drawpoint: the plan cells of the model grid whose
  centre is nearer (in plan) to the centre of the drawpoint's own cell than to
  any other drawpoint's (ties to the first drawpoint in file order: a Voronoi
  polygon on the lattice), plus the cells of its footprint (``[drawpoints]
  footprint_m`` / ``drawbells``), which are always its own. **Edge rule**: the
  area is clipped to the model (cells outside the grid do not exist) and to
  ``tributary_radius_m`` of the drawpoint's centre (``[drawpoints]
  tributary_radius_m``; default one median nearest-drawpoint spacing, which
  leaves the areas of interior drawpoints of square, rectangular with sides up
  to 1:1.7, and offset layouts unclipped, and lets an edge or corner
  drawpoint reach at most one spacing outward).
- **Tonnes per metre** of HOD: the in-situ tonnes of the tributary area's
  caved cells on the drawpoint's level, divided by the cell height.
- **HOD** (m): cumulative tonnes / tonnes per metre, the same number in the
  rule, the reports and the maps.
- **Draw column**: the caved, non-air cells of the tributary area from the
  drawpoint's level up to the cave back (the highest caved cell of the area's
  plan cells). ``column_t`` are its in-situ tonnes; ``column_height_m`` =
  ``column_t / tonnes_per_m`` is the HOD at which the column has been drawn
  (for a column of full layers of one density, the height to the cave back),
  so HOD % = 100 x HOD / ``column_height_m`` = 100 x tonnes / ``column_t``;
  ``cave_back_m`` is the height from the drawpoint level to the top of the
  column's highest cell, and ``ore_height_m`` the column's non-diluent tonnes
  over the tonnes per metre (the height to the ore/waste contact, Laubscher's
  ``H_dc``).

The vertical extent follows the cave given to :func:`draw_columns` (``caved``:
default the block model's cave mask before the draw); a run whose cave grows
can call it again with each period's cave.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .. import flow

__all__ = ["DrawColumns", "default_tributary_radius", "draw_columns"]


@dataclasses.dataclass(frozen=True, eq=False)
class DrawColumns:
    """Each drawpoint's tributary area and draw column (see the module).

    Attributes:
        owner: ``(nx, ny)`` int, the drawpoint whose tributary area holds each
            plan cell (-1: none, beyond the radius).
        level: ``(D,)`` the drawpoint's level (cell index k).
        area_m2: ``(D,)`` plan area of each tributary area, m^2.
        tonnes_per_m: ``(D,)`` t per m of HOD.
        column_t: ``(D,)`` in-situ tonnes of the draw column.
        ore_t: ``(D,)`` its non-diluent tonnes.
        column_height_m: ``(D,)`` ``column_t / tonnes_per_m``, m.
        cave_back_m: ``(D,)`` drawpoint level (cell bottom) to the top of the
            column's highest cell, m.
        ore_height_m: ``(D,)`` ``ore_t / tonnes_per_m``, m.
        radius_m: the edge rule's radius, m.
        radius_from: where the radius came from.
    """

    owner: np.ndarray
    level: np.ndarray
    area_m2: np.ndarray
    tonnes_per_m: np.ndarray
    column_t: np.ndarray
    ore_t: np.ndarray
    column_height_m: np.ndarray
    cave_back_m: np.ndarray
    ore_height_m: np.ndarray
    radius_m: float
    radius_from: str

    def hod_m(self, tonnes) -> np.ndarray:
        """HOD, m, of cumulative tonnes ``(..., D)`` (NaN where the drawpoint's
        level has no caved tonnes in its area: no HOD is defined)."""
        tpm = np.where(self.tonnes_per_m > 0, self.tonnes_per_m, np.nan)
        return np.asarray(tonnes, float) / tpm

    def hod_pct(self, tonnes) -> np.ndarray:
        """HOD as % of the draw column (NaN where the column is empty)."""
        col = np.where(self.column_t > 0, self.column_t, np.nan)
        return 100.0 * np.asarray(tonnes, float) / col

    def definition(self) -> dict:
        """The definitions, JSON-ready (``summary.json``)."""
        return {
            "tributary_area": (
                "plan cells nearer to the drawpoint's cell than to any other "
                "drawpoint's (ties to the first in file order), its footprint "
                f"always its own; clipped to the model and to {self.radius_m:g} m "
                "of the drawpoint"
            ),
            "tributary_radius_m": float(self.radius_m),
            "tributary_radius_from": self.radius_from,
            "tonnes_per_m": "caved tonnes of the tributary area on the drawpoint's "
            "level / cell height",
            "hod_m": "cumulative tonnes drawn / tonnes_per_m (the draw-control "
            "rule's HOD, the same number)",
            "draw_column": "caved, non-air cells of the tributary area from the "
            "drawpoint's level up to the cave back",
            "column_height_m": "column_t / tonnes_per_m",
            "hod_pct": "100 x hod_m / column_height_m = 100 x tonnes / column_t",
            "ore_height_m": "non-diluent tonnes of the column / tonnes_per_m "
            "(height to the ore/waste contact)",
            "cave_back_m": "drawpoint level to the top of the column's highest "
            "caved cell",
        }


def _centres(drawpoints: flow.Drawpoints) -> np.ndarray:
    """The plan cell (i, j) and level k of each drawpoint's own cell, ``(D, 3)``."""
    return np.asarray([fp[0] for fp in drawpoints.cells], int)


def default_tributary_radius(drawpoints: flow.Drawpoints, cell_m: float):
    """One median nearest-drawpoint spacing in plan, m, and how it was chosen."""
    c = _centres(drawpoints)[:, :2].astype(float) * cell_m
    if len(c) < 2:
        return np.inf, "one drawpoint: the whole model"
    d = np.hypot(*(c[:, None, :] - c[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    s = float(np.median(d.min(axis=1)))
    if not (np.isfinite(s) and s > 0):
        return np.inf, "drawpoints share one plan cell: the whole model"
    return s, "default: the median nearest-drawpoint spacing"


def draw_columns(
    block_model: flow.BlockModel,
    drawpoints: flow.Drawpoints,
    *,
    radius_m: float | None = None,
    diluent=(),
    caved: np.ndarray | None = None,
) -> DrawColumns:
    """The tributary areas and draw columns of ``drawpoints`` (module docstring).

    Args:
        block_model: the flow model's block model (cell tonnes, cave mask).
        drawpoints: the drawpoints with their footprints.
        radius_m: the edge rule's radius, m (> 0); None: one median
            nearest-drawpoint spacing.
        diluent: material ids counted as diluent (for ``ore_t``).
        caved: ``(nx, ny, nz)`` cells that can be drawn (the cave and what lies
            in it), default ``block_model.granular``: the column reaches the top
            of these.
    """
    h = float(block_model.cell_size)
    nx, ny, nz = block_model.shape
    how = "[drawpoints] tributary_radius_m"
    if radius_m is None:
        radius_m, how = default_tributary_radius(drawpoints, h)
    elif not radius_m > 0:
        raise ValueError(f"radius_m: expected > 0 m, got {radius_m!r}")
    gran = np.asarray(block_model.granular if caved is None else caved, bool)
    if gran.shape != (nx, ny, nz):
        raise ValueError(f"caved: expected shape {(nx, ny, nz)}, got {gran.shape}")
    t = np.where(gran, np.asarray(block_model.cell_tonnes, float), 0.0)
    ore = gran & ~np.isin(np.asarray(block_model.material), list(diluent))
    t_ore = np.where(ore, t, 0.0)
    c = _centres(drawpoints)
    D = len(c)
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    d2 = ((ii[..., None] - c[:, 0]) ** 2 + (jj[..., None] - c[:, 1]) ** 2) * h * h
    owner = np.argmin(d2, axis=-1)  # ties: the first in file order
    near = np.take_along_axis(d2, owner[..., None], -1)[..., 0]
    # the edge rule (a small tolerance: a cell centre on the circle is inside)
    owner = np.where(near <= radius_m**2 * (1 + 1e-12), owner, -1)
    for d, fp in enumerate(drawpoints.cells):  # a footprint is its drawpoint's
        for i, j, _ in fp:
            if 0 <= i < nx and 0 <= j < ny:
                owner[i, j] = d
    area = np.zeros(D)
    tpm, col, ore_t, back = np.zeros(D), np.zeros(D), np.zeros(D), np.zeros(D)
    for d in range(D):
        k = c[d, 2]
        m = owner == d
        area[d] = m.sum() * h * h
        tpm[d] = t[:, :, k][m].sum() / h
        col[d] = t[:, :, k:][m].sum()
        ore_t[d] = t_ore[:, :, k:][m].sum()
        ks = np.nonzero(gran[:, :, k:][m].any(axis=0))[0]
        back[d] = (int(ks.max()) + 1) * h if ks.size else 0.0
    with np.errstate(invalid="ignore", divide="ignore"):
        height = np.where(tpm > 0, col / np.where(tpm > 0, tpm, 1.0), np.nan)
        ore_h = np.where(tpm > 0, ore_t / np.where(tpm > 0, tpm, 1.0), np.nan)
    return DrawColumns(
        owner=owner,
        level=c[:, 2].copy(),
        area_m2=area,
        tonnes_per_m=tpm,
        column_t=col,
        ore_t=ore_t,
        column_height_m=height,
        cave_back_m=back,
        ore_height_m=ore_h,
        radius_m=float(radius_m),
        radius_from=how,
    )


def run_draw_columns(inputs, caved: np.ndarray | None = None) -> DrawColumns:
    """:func:`draw_columns` of a run's inputs (the scenario's radius and diluent)."""
    return draw_columns(
        inputs.block_model,
        inputs.drawpoints,
        radius_m=getattr(inputs.scenario, "tributary_radius_m", None),
        diluent=inputs.diluent_ids,
        caved=caved,
    )
