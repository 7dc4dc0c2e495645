"""From a scenario's input files to the flow simulator's inputs.

The ``jaxcave.io`` records (NumPy, host side) become a :class:`jaxcave.flow.BlockModel`,
:class:`jaxcave.flow.Drawpoints` and a ``(periods, drawpoints)`` array of tonnes.
Every problem is a one-line :class:`ScenarioError` or :class:`jaxcave.io.InputError`
naming the file, the field or column and the value.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .. import flow, io
from ..io._block_model import DENSITY_RANGE_KG_M3, MASSFLOW_NUMERIC
from ._cave import CaveInputs, build_cave
from ._columns import column, first_bad
from ._coupling import build_coupling
from ._draw_control import apply_draw_control
from ._errors import ScenarioError
from ._footprints import drawpoint_footprints
from ._scenario import Scenario
from ._sparse import SparseFill, fill_absent, grade_attributes
from ._waste_grades import apply_waste_grades

__all__ = ["CoupledModels", "FlowInputs", "build_inputs"]


@dataclasses.dataclass(frozen=True, eq=False)
class FlowInputs:
    """Everything a run needs, read and checked.

    Attributes:
        scenario: the scenario.
        table: the block model as read (origin, cell size, every column).
        block_model: the flow model's block model (material ids, density kg/m^3,
            d50 m, cave mask, grade attributes).
        drawpoints: the flow model's drawpoints (one cell each, or the footprints
            of ``[drawpoints]``).
        records: the drawpoints as read (names, coordinates, drawbells).
        schedule: tonnes ``(periods, drawpoints)``, float64.
        periods: period labels as in the schedule file.
        days: days per period, or None.
        material_labels: the label of each material id (text codes or integers).
        diluent_ids: material ids counted as dilution.
        grade_names: attribute names carried and reported (block-model columns).
        params: the flow parameters.
        coupling: the coupled models (:class:`CoupledModels`) when the scenario
            has a ``[coupling]`` table, else None.
        draw_control: with a ``[draw_control]`` table, the rule's plan (a dict,
            :mod:`jaxcave.runner._draw_control`; ``schedule`` is then the rule's
            tonnes), else None.
        sparse: what the absent blocks became and the counts of absent blocks,
            sub-blocks and missing values (:class:`jaxcave.runner._sparse.
            SparseFill`); ``sparse.source`` is the block model as read.
        grade_gaps: grades with missing values in cells that can flow; each is
            carried with an indicator attribute (``_sparse.known_name``).
    """

    scenario: Scenario
    table: io.BlockModelTable
    block_model: flow.BlockModel
    drawpoints: flow.Drawpoints
    records: tuple[io.DrawpointRecord, ...]
    schedule: np.ndarray
    periods: tuple[str, ...]
    days: np.ndarray | None
    material_labels: tuple[str, ...]
    diluent_ids: tuple[int, ...]
    grade_names: tuple[str, ...]
    params: flow.FlowParams
    coupling: CoupledModels | None = None
    draw_control: dict | None = None
    sparse: SparseFill | None = None
    grade_gaps: tuple[str, ...] = ()
    cave: CaveInputs | None = None  # [cave]: the cave shapes per period


@dataclasses.dataclass(frozen=True, eq=False)
class CoupledModels:
    """What ``[coupling]`` asks :func:`jaxcave.coupled.simulate_coupled` for.

    Attributes:
        stress: :class:`jaxcave.coupled.StressCoupling` or None.
        fragmentation: :class:`jaxcave.coupled.TravelDistanceFragmentation` (with
            a :class:`jaxcave.coupled.BCCMReport`) or None.
        period_days: days per period, (P,).
        parameters: the resolved parameters, JSON-ready (``summary.json``).
    """

    stress: object
    fragmentation: object
    period_days: np.ndarray
    parameters: dict


def _materials(table, scenario):
    col = column(table, scenario.material_column, scenario, "block_model.material")
    values = np.asarray(table.attributes[col])
    if col in table.codes:
        codes = table.codes[col]
        labels = tuple(sorted(codes, key=codes.__getitem__))
        return col, values.astype(np.int32), labels
    bad = (values < 0) | (values != np.round(values))
    if np.any(bad):
        raise ScenarioError(
            table.path,
            f"material ids must be integers >= 0 (or text codes); "
            f"{first_bad(table, bad)}",
            field=col,
            value=float(values[bad][0]),
        )
    # ids are labels (9999, 2e9 ...): dense ids 0..M-1 in the order of the
    # labels, which the report keeps
    uniq, dense = np.unique(values, return_inverse=True)
    labels = tuple(str(int(u)) for u in uniq)
    return col, dense.reshape(values.shape).astype(np.int32), labels


def _cave_mask(scenario: Scenario, table: io.BlockModelTable):
    """The cave mask of ``inputs.cave_surface`` or ``inputs.cave_dxf`` (or None)."""
    if scenario.cave_surface is not None:
        return io.read_cave_surface_csv(
            scenario.cave_surface, table, decimal=scenario.decimal
        )
    if scenario.cave_dxf is None:
        return None
    layers = (
        None if scenario.cave_dxf_layers is None else list(scenario.cave_dxf_layers)
    )
    return np.asarray(io.read_cave_dxf(scenario.cave_dxf, table, layers=layers), bool)


def build_inputs(scenario: Scenario) -> FlowInputs:
    """Read a scenario's input files and build the flow simulator's inputs.

    Block model columns: the material column (text codes or integer ids), d50 in m
    (a column or one value), density in kg/m^3 (the ``jaxcave.io`` density column,
    t/m^3 columns such as MassFlow's ``SolidsDen`` converted, or one value), and the
    grade columns carried with the material. Drawpoints are placed in the cell that
    contains them, or get the footprints of the scenario's ``[drawpoints]`` table
    (:func:`jaxcave.runner._footprints.drawpoint_footprints`); the cave-surface CSV
    or cave DXF, when given, makes the cave mask (cells below the surface are
    caved, the rest solid rock).

    Returns:
        A :class:`FlowInputs`. Raises :class:`ScenarioError` or
        :class:`jaxcave.io.InputError` (both ``ValueError``) with one-line messages.
    """
    source = io.read_block_model_csv(
        scenario.block_model,
        missing_values=scenario.missing_values,
        bearing_deg=scenario.bearing_deg,
        decimal=scenario.decimal,
        cell_size=scenario.cell_size_m,
    )
    grades = _grade_names(source, scenario)
    sparse = fill_absent(
        source,
        column(source, scenario.material_column, scenario, "block_model.material"),
        above=scenario.absent_above,
        below=scenario.absent_below,
        grades=grades,
        error=lambda f, p, v: ScenarioError(scenario.path, p, field=f, value=v),
    )
    table = sparse.table
    if table.bearing_deg != 0.0:
        _check_turned(scenario)
    mat_col, material, labels = _materials(table, scenario)

    diluent_ids = []
    for d in scenario.diluent:
        if d not in labels:
            raise ScenarioError(
                scenario.path,
                f"not a material of column {mat_col!r} (materials: "
                f"{', '.join(labels)})",
                field="dilution.diluent",
                value=d,
            )
        diluent_ids.append(labels.index(d))
    table, applied = apply_waste_grades(
        scenario, table, material, labels, diluent_ids, grades,
        ~(sparse.air | sparse.rock),
    )  # fmt: skip
    if applied:
        sparse.counts["waste_grades"] = applied  # summary.json, the notes

    used = {mat_col, "density_kg_m3"}
    if scenario.d50_column is not None:
        d50_col = column(table, scenario.d50_column, scenario, "block_model.d50")
        if d50_col in table.codes:
            raise ScenarioError(
                scenario.path,
                "the d50 column holds text, expected sizes in m",
                field="block_model.d50",
                value=d50_col,
            )
        d50 = np.asarray(table.attributes[d50_col], float)
        bad = ~(d50 > 0)
        if np.any(bad):
            raise ScenarioError(
                table.path,
                f"d50 must be > 0 m {first_bad(table, bad)}",
                field=d50_col,
                value=float(d50[bad][0]),
            )
        used.add(d50_col)
    else:
        d50 = np.full(table.shape, scenario.d50_m)

    if "density_kg_m3" in table.attributes and scenario.density_kg_m3 is not None:
        raise ScenarioError(
            scenario.path,
            f"{Path(table.path).name} has a density column; the block model's "
            "densities and this value cannot both be used: remove one",
            field="block_model.density_kg_m3",
            value=scenario.density_kg_m3,
        )
    if "density_kg_m3" in table.attributes:
        density = np.asarray(table.attributes["density_kg_m3"], float)
    elif scenario.density_kg_m3 is not None:
        lo, hi = DENSITY_RANGE_KG_M3
        if not lo <= scenario.density_kg_m3 <= hi:
            raise ScenarioError(
                scenario.path,
                f"expected a density in [{lo:g}, {hi:g}] kg/m^3",
                field="block_model.density_kg_m3",
                value=scenario.density_kg_m3,
            )
        density = np.full(table.shape, scenario.density_kg_m3)
    else:
        raise ScenarioError(
            scenario.path,
            f"{Path(table.path).name} has no density column (SolidsDen, Density, "
            "Density_kg_m3, ...); give one or set block_model.density_kg_m3",
            field="block_model.density_kg_m3",
        )

    cave = _cave_mask(scenario, table)
    if (sparse.air.any() or sparse.rock.any()) and (
        cave is not None or scenario.cave is None
    ):
        # without a cave shape every block present is caved; with one (or with
        # [cave], whose shapes come next) the blocks above the cave back stay in
        # situ until they cave. Absent blocks filled as rock never cave.
        cave = (np.ones(table.shape, bool) if cave is None else cave) & ~sparse.rock
    air = sparse.air if sparse.air.any() else None
    granular = (np.ones(table.shape, bool) if cave is None else cave) & ~sparse.air
    records = tuple(
        io.read_drawpoints_csv(scenario.drawpoints, table, decimal=scenario.decimal)
    )
    names = [r.name for r in records]
    plan = io.read_schedule_csv(scenario.schedule, names, decimal=scenario.decimal)
    cave_in = None
    if scenario.cave is not None:
        solid = sparse.rock if sparse.rock.any() else None
        cave, cave_in = build_cave(scenario, table, cave, plan.periods, solid)
        granular = cave & ~sparse.air  # the cave at the start of the draw
    attributes, gaps = grade_attributes(table, grades, granular)
    coupled = None
    if scenario.coupled is not None:
        dtype = jnp.asarray(1.0).dtype  # float64 under x64 (the CLI), else float32
        stress, frag, ucs_name, ucs, cparams = build_coupling(
            scenario, table, material, labels, dtype
        )
        if frag is not None and ucs_name not in attributes:
            # carried after the grades, so the report's grade columns are unchanged
            attributes[ucs_name] = ucs
        days = plan.days if scenario.coupled.period_days is None else None
        if days is None and scenario.coupled.period_days is None:
            if frag is not None:
                raise ScenarioError(
                    scenario.path,
                    f"{Path(scenario.schedule).name} has no days column; give the "
                    "period length for the stress-time of the BCCM report",
                    field="coupling.period_days",
                )
            days = np.ones(len(plan.periods))
        elif days is None:
            days = np.full(len(plan.periods), scenario.coupled.period_days)
        cparams["period_days"] = [float(x) for x in np.asarray(days, float)]
        coupled = CoupledModels(stress, frag, np.asarray(days, float), cparams)
    try:
        bm = flow.BlockModel(
            material,
            density,
            d50,
            cave=cave,
            air=air,
            attributes=attributes,
            cell_size=table.cell_size_m,
            n_materials=len(labels),
        )
    except ValueError as e:
        raise ScenarioError(table.path, str(e)) from None
    dps = flow.Drawpoints(names, drawpoint_footprints(scenario, records, table))
    try:
        dps.validate(bm)
    except ValueError as e:
        src = scenario.cave_surface or scenario.cave_dxf
        note = "" if src is None else f" (cave mask from {src.name})"
        if scenario.footprint_m is None and not scenario.drawbells:
            raise ScenarioError(scenario.drawpoints, f"{e}{note}") from None
        field = "footprint_m" if scenario.footprint_m is not None else "drawbells"
        raise ScenarioError(
            scenario.path,
            f"{e}{note} (footprints from {scenario.drawpoints.name})",
            field=f"drawpoints.{field}",
            value=list(scenario.footprint_m) if field == "footprint_m" else True,
        ) from None
    # no gradient is estimated from a scenario run: its periods skip the score
    params = flow.FlowParams(
        scenario.n, scenario.m, scenario.threshold, order=scenario.order, score=False
    )
    inputs = FlowInputs(
        scenario=scenario,
        table=table,
        block_model=bm,
        drawpoints=dps,
        records=records,
        schedule=flow.make_schedule(dps, plan.tonnes),
        periods=tuple(plan.periods),
        days=plan.days,
        material_labels=labels,
        diluent_ids=tuple(diluent_ids),
        grade_names=grades,
        params=params,
        coupling=coupled,
        sparse=sparse,
        grade_gaps=gaps,
        cave=cave_in,
    )
    if scenario.draw_control is None:
        return inputs
    return apply_draw_control(inputs)  # the schedule becomes the rule's tonnes


def _check_turned(scenario: Scenario) -> None:
    """A turned block model works with drawpoints and cave surfaces given in world
    coordinates; the DXF and footprint paths still assume unturned axes."""
    for field, on in (
        ("inputs.cave_dxf", scenario.cave_dxf is not None),
        ("drawpoints.footprint_m", scenario.footprint_m is not None),
        ("drawpoints.drawbells", scenario.drawbells),
    ):
        if on:
            raise ScenarioError(
                scenario.path,
                f"not supported with a turned block model (block_model.bearing_deg "
                f"= {scenario.bearing_deg:g}): it reads world coordinates on "
                "Easting/Northing axes; use a cave-surface CSV and one-cell "
                "drawpoints, or a model on Easting/Northing axes",
                field=field,
            )


def _grade_names(table: io.BlockModelTable, scenario: Scenario) -> tuple[str, ...]:
    """The grade columns: ``block_model.grades``, or every numeric column not used
    otherwise (material, density, d50, MassFlow's mandatory columns)."""
    used = {
        column(table, scenario.material_column, scenario, "block_model.material"),
        "density_kg_m3",
    }
    if scenario.d50_column is not None:
        used.add(column(table, scenario.d50_column, scenario, "block_model.d50"))
    if scenario.grades is None:
        return tuple(
            c
            for c in table.attributes
            if c not in used
            and c not in table.codes
            and c.lower() not in MASSFLOW_NUMERIC
        )
    else:
        grades = []
        for g in scenario.grades:
            c = column(table, g, scenario, "block_model.grades")
            if c in table.codes:
                raise ScenarioError(
                    scenario.path,
                    "a grade column must hold numbers, this one holds text",
                    field="block_model.grades",
                    value=g,
                )
            grades.append(c)
        grades = tuple(grades)
    return grades
