"""The induced-stress physical model of Papers 3 and 4 (1:200), as a coupled scenario.

Source: thesis Paper 3 §2 (model, ore, procedures, Table 3) and Paper 4 §4.2-5,
summarised in ``jaxcave/data/stress_draw_physical_model.md``.

What is given: plan 0.70 x 0.23 m filled to 2.5 m; 9 extraction drifts (ED1..ED9)
x 4 drawpoints = 36 drawpoints on the El Teniente 30 x 15 m layout (at 1:200);
bulk density 1.42 t/m^3, d50 4.0 mm; six load cells of 20 cm^2, 11.5 cm long, on
the crown pillar; the draw procedures of the four tests and the mass at which the
draw changed (Paper 3 §3).

What is RECONSTRUCTED (the figures with the exact positions are not in the text):

- grid: cells of 0.02 m (the thesis's own CA cell for this model, Paper 4 and
  ``stress_static_physical_models.csv``): 35 x 12 x 125 cells, 0.23 m rounded half
  up to 12 cells (0.24 m). 52,500 cells: a coupled run takes seconds.
- drawpoints: two cells each along x (4 x 2 cm, about 8 x 4 m at mine scale),
  level 0: a void-count threshold above 1 (Eqs. 2-3) needs a second void beside
  the first one to start, so a one-cell drawpoint would never flow with the
  calibrated threshold of 2. The 9 EDs at equal spacing along the length
  (x = 1, 5, 9, ..., 33: 0.078 m = 15.6 m at mine scale, the layout's 15 m) and the
  4 drawpoints of each ED at equal spacing across the width (y = 1, 4, 7, 10). The
  layout's stagger between neighbouring EDs is not reproduced.
- load cells: 6 x 1 cells (12 x 2 cm = 24 cm^2, against 11.5 cm x 1.74 cm), across
  the width (y = 3..8) on the floor between ED columns, at x positions chosen to
  match the text's descriptions of each test (which cells were under flow, which
  in the stagnant zone, distances in test 0).
- schedules: periods in which every open drawpoint draws ``kg_per_period`` (default
  0.25 kg); phases switch at the masses given in the text. Test 1 reaches ED1-ED4
  by 27.1 kg (split evenly here); the masses drawn after the last switch in tests 2
  (ED4-6 from 95 kg) and 3 (ED5 from 100 kg) are not given: 15 and 10 kg here.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ..coupled import LoadCellProbe, StressCoupling
from ..flow import BlockModel, Drawpoints
from ..stress import PiecewiseLinear, RenormaliseAtWalls

__all__ = [
    "PHYSICAL_MODEL",
    "STRATEGIES",
    "OBSERVED",
    "Phase",
    "physical_model_block_model",
    "physical_model_drawpoints",
    "physical_model_state",
    "physical_model_load_cells",
    "physical_model_schedule",
    "physical_model_coupling",
]

PHYSICAL_MODEL = dict(
    cell_size_m=0.02,
    shape=(35, 12, 125),
    bulk_density_kg_m3=1420.0,
    d50_m=0.004,
    ed_x=(1, 5, 9, 13, 17, 21, 25, 29, 33),  # first cell of each footprint
    dp_y=(1, 4, 7, 10),
    load_cell_y=tuple(range(3, 9)),
    # Paper 4 Table 5, Castro et al. [70] (this model): E = 98.95 %, s ~ N(4, 3).
    E=0.9895,
    mu_s=4.0,
    sigma_s=3.0,
    R_thesis=0.29,
)

STRATEGIES = {
    0: "isolated draw",
    1: "panel caving",
    2: "block caving, 60 m unmoved zone",
    3: "block caving, 30 m unmoved zone",
}


@dataclasses.dataclass(frozen=True)
class Phase:
    """A stretch of the schedule: the open EDs (1-based) or drawpoint names, and
    the cumulative mass (kg) at which it ends."""

    open_eds: tuple[int, ...]
    until_kg: float
    drawpoints: tuple[str, ...] = ()


_PHASES = {
    0: (Phase((5,), 20.0, drawpoints=("ED5-2",)),),
    1: (
        Phase((1,), 6.8),
        Phase((1, 2), 13.6),
        Phase((1, 2, 3), 20.3),
        Phase((1, 2, 3, 4), 27.1),
        Phase((1, 2, 3, 4, 5), 47.7),
        Phase((3, 4, 5, 6), 67.5),
        Phase((3, 4, 5, 6, 7), 78.2),
    ),
    2: (Phase((1, 2, 3, 7, 8, 9), 95.0), Phase((4, 5, 6), 110.0)),
    3: (Phase((1, 2, 3, 4, 6, 7, 8, 9), 100.0), Phase((5,), 110.0)),
}

# Load-cell x positions (floor between ED columns), reconstructed per test.
_LOAD_CELL_X = {
    0: {"LC1": 25, "LC2": 19, "LC3": 14},  # 16, 4 and 6 cm from ED5-2 (x = 17)
    1: {"LC1": 3, "LC2": 7, "LC3": 15, "LC4": 23, "LC5": 27, "LC6": 31},
    2: {"LC1": 3, "LC2": 7, "LC3": 18, "LC4": 23, "LC5": 27, "LC6": 31},
    3: {"LC1": 7, "LC2": 11, "LC3": 16, "LC4": 23, "LC5": 27},
}

# Observed sigma_v / sigma_v0 (Paper 3 §3, md file): (label, probes, statistic,
# phase index or None for the whole run, observed value, observed text).
# statistic: "mean" over the phase's readings, "max", or "last" reading.
OBSERVED = {
    0: (
        ("IMZ, nearest cell", ("LC2",), "mean", 0, 0.4, "about 0.4"),
        ("IMZ, second cell", ("LC3",), "mean", 0, 0.6, "about 0.6"),
        ("outside IMZ (15.8 cm)", ("LC1",), "mean", 0, 1.0, "unchanged"),
    ),
    1: (
        ("under flow (ED1-5 open)", ("LC1", "LC2"), "mean", 4, 0.28, "0.26-0.30"),
        ("after closing ED1-2", ("LC1",), "max", 5, 1.36, "up to 1.36"),
        ("stagnant, far", ("LC4", "LC5", "LC6"), "max", None, 1.77, "max 1.77"),
    ),
    2: (
        ("moving zones", ("LC1", "LC2", "LC5", "LC6"), "mean", 0, 0.31, "0.31"),
        ("stagnant centre", ("LC3",), "max", 0, 1.86, "1.86"),
        ("stagnant, near flow", ("LC4",), "max", 0, 1.51, "1.51"),
        ("after ED4-6 open", ("LC3", "LC4"), "last", 1, 0.37, "0.35-0.39"),
    ),
    3: (
        ("moving zones", ("LC1", "LC2", "LC4", "LC5"), "mean", 0, 0.55, "about 0.55"),
        ("stagnant pillar", ("LC3",), "max", 0, 2.81, "up to 2.81"),
        (
            "others after ED5 opens",
            ("LC1", "LC2", "LC4", "LC5"),
            "last",
            1,
            1.1,
            "0.8-1.4",
        ),
    ),
}

# Isolated-draw targets for the R / E_min calibration: probe -> observed ratio.
ISOLATED_TARGETS = {"LC1": 1.0, "LC2": 0.4, "LC3": 0.6}


def _dp_name(ed: int, row: int) -> str:
    return f"ED{ed}-{row}"


def physical_model_block_model(dtype=None) -> BlockModel:
    """The filled model: one material (the ore), bulk density 1.42 t/m^3 in every
    cell (the CA cells are broken ore, so their mass is the bulk mass), d50 4 mm."""
    pm = PHYSICAL_MODEL
    shape = pm["shape"]
    return BlockModel(
        np.zeros(shape, np.int32),
        pm["bulk_density_kg_m3"],
        pm["d50_m"],
        cell_size=pm["cell_size_m"],
    )


def physical_model_drawpoints(footprint: int = 2) -> Drawpoints:
    """The 36 drawpoints ``ED<e>-<r>`` (e = 1..9 along x, r = 1..4 across y), each
    ``footprint`` cells (1 or 2) along x from the ED's x position."""
    if footprint not in (1, 2):
        raise ValueError(f"footprint={footprint!r}: expected 1 or 2 cells")
    pm = PHYSICAL_MODEL
    names, cells = [], []
    for e, x in enumerate(pm["ed_x"], start=1):
        for r, y in enumerate(pm["dp_y"], start=1):
            names.append(_dp_name(e, r))
            cells.append([(x + f, y, 0) for f in range(footprint)])
    return Drawpoints(names, cells)


def physical_model_state(drawpoints: Drawpoints | None = None, schedule=None):
    """Initial flow state of the model with room for the voids a threshold > 1
    keeps in the column (one slot per cell the schedule can draw per drawpoint,
    see ``flow.init_state(ring=)``)."""
    from ..flow import init_state, log_capacity_for

    bm = physical_model_block_model()
    dps = physical_model_drawpoints() if drawpoints is None else drawpoints
    cell_kg = PHYSICAL_MODEL["bulk_density_kg_m3"] * PHYSICAL_MODEL["cell_size_m"] ** 3
    per_dp = (
        1
        if schedule is None
        else int(np.max(np.asarray(schedule).sum(axis=0)) * 1000.0 / cell_kg + 2)
    )
    cap = 16 if schedule is None else log_capacity_for(bm, schedule)
    return init_state(bm, dps, log_capacity=cap, ring=max(per_dp, 80))


def physical_model_load_cells(test: int) -> tuple[LoadCellProbe, ...]:
    """The reconstructed load cells of a test (0-3), floor probes of 6 x 1 cells."""
    if test not in _LOAD_CELL_X:
        raise ValueError(f"test={test!r}: expected one of 0, 1, 2, 3")
    ys = PHYSICAL_MODEL["load_cell_y"]
    return tuple(
        LoadCellProbe(name, [(x, y) for y in ys])
        for name, x in _LOAD_CELL_X[test].items()
    )


def physical_model_schedule(
    test: int, kg_per_period: float = 0.25
) -> tuple[np.ndarray, np.ndarray]:
    """Draw schedule of a test: tonnes (P, 36), and the phase index of each period.

    Every open drawpoint draws ``kg_per_period`` per period; a phase lasts
    ``round(phase mass / (kg_per_period * open drawpoints))`` periods (at least 1).
    """
    if test not in _PHASES:
        raise ValueError(f"test={test!r}: expected one of 0, 1, 2, 3")
    if not kg_per_period > 0:
        raise ValueError(f"kg_per_period={kg_per_period!r}: expected > 0")
    dps = physical_model_drawpoints()
    rows, phase_of = [], []
    start = 0.0
    for k, ph in enumerate(_PHASES[test]):
        names = ph.drawpoints or tuple(
            _dp_name(e, r) for e in ph.open_eds for r in range(1, 5)
        )
        n = max(1, round((ph.until_kg - start) / (kg_per_period * len(names))))
        row = np.zeros(len(dps))
        for nm in names:
            row[dps.names.index(nm)] = kg_per_period / 1000.0
        rows += [row] * n
        phase_of += [k] * n
        start = ph.until_kg
    return np.stack(rows), np.asarray(phase_of)


def physical_model_coupling(
    R: float = PHYSICAL_MODEL["R_thesis"],
    E_min_knots_m=(0.0, 0.5, 1.25, 2.5),
    E_min_values=(0.95, 0.9, 0.85, 0.8),
    window: int = 4,
    interval: int = 1,
    dtype=None,
) -> StressCoupling:
    """Stress parameters of the model: E and s of Paper 4 Table 5 (Castro et al.
    [70]), R = 0.29 and an E_min(h) curve (the thesis gives it only as Figure 18:
    the default values are a starting point for :func:`calibrate_flow_condition`),
    moving = displaced in the last ``window`` periods (4 x 0.25 kg = 1 kg per
    drawpoint, the thesis's draw step), walls renormalised (docs/stress.md)."""
    dt = jnp.asarray(1.0).dtype if dtype is None else dtype
    pm = PHYSICAL_MODEL
    return StressCoupling(
        jnp.asarray(pm["E"], dt),
        jnp.asarray(pm["mu_s"], dt),
        jnp.asarray(pm["sigma_s"], dt),
        jnp.asarray(R, dt),
        PiecewiseLinear(jnp.asarray(E_min_knots_m, dt), jnp.asarray(E_min_values, dt)),
        window=window,
        interval=interval,
        boundary=RenormaliseAtWalls(),
    )
