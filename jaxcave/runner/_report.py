"""The run's reports: per period and drawpoint, and per drawpoint over the run.

:func:`drawpoint_summary` (``drawpoint_summary.csv``): tonnes, height of draw,
dilution, dilution entry (with the draw column it is a percentage of) and grades per
drawpoint; :func:`field_metadata` and :func:`grade_fields`: what the 3D field files
say about each field; :func:`input_notes`: how the inputs were read. This stage
depends on the inputs (:mod:`._inputs`, :mod:`._sparse`) and the flow's outputs only.

The drawpoint report: one row per period and drawpoint.

Columns (single run): ``period, drawpoint, days, scheduled_t, tonnes, t_<material>``
for every material, ``dilution_pct`` (diluent share of the period's tonnes),
``cum_tonnes, cum_dilution_pct``, ``d50_m`` (tonnage-weighted mean d50 of the cells
drawn), one column per grade (tonnage-weighted mean), ``owed_t`` (tonnes carried to
the next period, Paper 5 rounding to whole cells) and ``exhausted`` (0/1).
Ensembles: the per-replicate table gets a ``replicate`` column; the summary table has
``<quantity>_mean`` and ``<quantity>_p<q>`` columns for every quantity and
``exhausted_fraction``. Percentiles ignore replicates where nothing was drawn (NaN).

Coupled runs with fragmentation (``[coupling.fragmentation]``): the flow's
tonnage-weighted cell d50 is reported as ``d50_cell_m`` and, in its place, the BCCM
report of :func:`jaxcave.coupled.simulate_coupled` gives ``d10_m``, ``d50_m``,
``d80_m`` (m, of the blended PSD of what the drawpoint drew in the period) and
``stress_time_MPa_day`` (tonnage-weighted accumulated stress-time).
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from .. import flow
from ..flow import PeriodRecord
from ._inputs import FlowInputs
from ._sparse import known_name
from ._waste_grades import waste_grade_note

__all__ = [
    "CSV_FLOATS",
    "DrawpointSummary",
    "input_notes",
    "column_half_width",
    "drawpoint_summary",
    "ensemble_report_columns",
    "report_columns",
]


_FRAG = ("d10_m", "d50_m", "d80_m", "stress_time_MPa_day")


def _quantities(
    inputs: FlowInputs, hist: PeriodRecord, frag: dict | None = None
) -> dict[str, np.ndarray]:
    """Every per-(replicate, period, drawpoint) quantity, arrays ``(R, P, D)``."""
    t = np.asarray(hist.tonnes, float)
    tbm = np.asarray(hist.tonnes_by_material, float)
    dil_t = tbm[..., list(inputs.diluent_ids)].sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        dil = np.where(t > 0, 100.0 * dil_t / np.where(t > 0, t, 1.0), np.nan)
        ct = np.cumsum(t, axis=1)
        cdil = np.where(
            ct > 0, 100.0 * np.cumsum(dil_t, axis=1) / np.where(ct > 0, ct, 1.0), np.nan
        )
    q = {"tonnes": t}
    for m, label in enumerate(inputs.material_labels):
        q[f"t_{label}"] = tbm[..., m]
    q["dilution_pct"] = dil
    q["cum_tonnes"] = ct
    q["cum_dilution_pct"] = cdil
    if frag is None:
        q["d50_m"] = np.asarray(hist.d50, float)
    else:
        q["d50_cell_m"] = np.asarray(hist.d50, float)
        for k in _FRAG:
            q[k] = np.asarray(frag[k], float)
    q.update(_grades(inputs, hist, t))
    q["owed_t"] = np.asarray(hist.owed, float)
    return q


def _grades(inputs: FlowInputs, hist: PeriodRecord, t: np.ndarray) -> dict:
    """Tonnage-weighted grades ``(R, P, D)``, missing values left out: a grade with
    gaps is carried as the grade (0 where unknown) and its indicator, so the grade
    of what was drawn is their ratio; ``<grade>_unknown_t`` are the tonnes drawn
    whose grade is unknown."""
    attrs = np.asarray(hist.attributes, float)
    names = tuple(inputs.block_model.attributes)  # the order the flow state uses
    out = {}
    for g in inputs.grade_names:
        a = attrs[..., names.index(g)]
        if g in inputs.grade_gaps:
            k = attrs[..., names.index(known_name(g))]
            with np.errstate(invalid="ignore", divide="ignore"):
                out[g] = np.where(k > 0, a / np.where(k > 0, k, 1.0), np.nan)
            # k = 1 up to rounding where every cell drawn had a grade
            unknown = np.where(k < 1.0 - 1e-12, t * (1.0 - k), 0.0)
            out[f"{g}_unknown_t"] = np.where(t > 0, np.maximum(unknown, 0.0), 0.0)
        else:
            out[g] = a
    return out


def _keys(inputs: FlowInputs, R: int | None):
    P, D = inputs.schedule.shape
    cols = {}
    if R is not None:
        cols["replicate"] = np.repeat(np.arange(R), P * D)
    reps = 1 if R is None else R
    cols["period"] = list(np.tile(np.repeat(inputs.periods, D), reps))
    cols["drawpoint"] = list(np.tile(inputs.drawpoints.names, P * reps))
    if inputs.days is not None:
        cols["days"] = np.tile(np.repeat(inputs.days, D), reps)
    cols["scheduled_t"] = np.tile(inputs.schedule.reshape(-1), reps)
    return cols


def report_columns(
    inputs: FlowInputs,
    hist: PeriodRecord,
    *,
    replicate_column: bool = False,
    frag: dict | None = None,
) -> dict[str, Sequence]:
    """The per-run report as CSV columns, rows ordered (replicate,) period,
    drawpoint. ``hist`` is batched over replicates (leading axis R); ``frag`` is
    the BCCM report of a coupled run, arrays ``(R, P, D)`` (or None)."""
    R = np.shape(hist.tonnes)[0]
    cols = _keys(inputs, R if replicate_column else None)
    for name, v in _quantities(inputs, hist, frag).items():
        cols[name] = v.reshape(-1)
    cols["exhausted"] = np.asarray(hist.exhausted).reshape(-1).astype(int)
    return cols


def ensemble_report_columns(
    inputs: FlowInputs,
    hist: PeriodRecord,
    percentiles: Sequence[float],
    *,
    frag: dict | None = None,
) -> dict[str, Sequence]:
    """Mean and percentiles over replicates of every quantity, one row per period
    and drawpoint (``frag``: as :func:`report_columns`)."""
    cols = _keys(inputs, None)
    for name, v in _quantities(inputs, hist, frag).items():
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: none drawn
            cols[f"{name}_mean"] = np.nanmean(v, axis=0).reshape(-1)
            for p in percentiles:
                cols[f"{name}_p{p:g}"] = np.nanpercentile(v, p, axis=0).reshape(-1)
    cols["exhausted_fraction"] = (
        np.asarray(hist.exhausted, float).mean(axis=0).reshape(-1)
    )
    return cols


@dataclasses.dataclass(frozen=True, eq=False)
class DrawpointSummary:
    """The per-drawpoint summary of a run (``drawpoint_summary.csv``).

    Attributes:
        columns: the CSV columns, one row per drawpoint.
        per_replicate: every summarised quantity per replicate, arrays ``(R, D)``:
            ``tonnes``, ``hod_pct``, ``hod_m``, ``dilution_pct``,
            ``dilution_entry_pct``, the grades; and ``hod_pct_by_period``
            ``(R, P, D)`` (HOD at the end of each period).
        column_t: in-situ tonnes of each drawpoint's draw column, ``(D,)``.
        column_height_m: height of each column from the bottom of the drawpoint
            cell to the top of its highest caved cell, ``(D,)``.
        definition: the draw column and the units, JSON-ready (``summary.json``).
    """

    columns: dict
    per_replicate: dict
    column_t: np.ndarray
    column_height_m: np.ndarray
    definition: dict


def column_half_width(inputs: FlowInputs) -> tuple[int, str]:
    """The draw column's half-width in cells: ``[dilution] column_width_m`` when
    given, else half the median nearest-neighbour spacing of the drawpoints,
    rounded down (columns that tile the level); and how it was chosen."""
    h = inputs.table.cell_size_m
    width = getattr(inputs.scenario, "column_width_m", None)
    if width is not None:
        return max(0, int(round((width / h - 1.0) / 2.0))), "[dilution] column_width_m"
    xy = np.array([[c[0], c[1]] for fp in inputs.drawpoints.cells for c in fp[:1]])
    if len(xy) < 2:
        return 0, "one drawpoint: its footprint"
    d = np.sqrt(((xy[:, None, :] - xy[None, :, :]) ** 2).sum(-1)).astype(float)
    d[d == 0] = np.inf
    spacing = float(np.median(d.min(axis=1)))  # cells
    if not np.isfinite(spacing):
        return 0, "drawpoints share one plan cell: their footprints"
    return int(spacing // 2), (
        f"default: half the median nearest-drawpoint spacing "
        f"({spacing * h:g} m), rounded down to whole cells"
    )


def _column_heights(inputs: FlowInputs, half_width: int) -> np.ndarray:
    bm = inputs.block_model
    gran = np.asarray(bm.granular)
    nx, ny, nz = bm.shape
    h = inputs.table.cell_size_m
    out = np.zeros(len(inputs.drawpoints))
    for d, fp in enumerate(inputs.drawpoints.cells):
        top, base = -1, min(k for _, _, k in fp)
        for i, j, _ in fp:
            sub = gran[
                max(i - half_width, 0) : i + half_width + 1,
                max(j - half_width, 0) : j + half_width + 1,
                base:,
            ]
            ks = np.nonzero(sub.any(axis=(0, 1)))[0]
            if ks.size:
                top = max(top, int(ks.max()) + base)
        out[d] = 0.0 if top < 0 else (top + 1 - base) * h
    return out


def drawpoint_summary(
    inputs: FlowInputs,
    states,
    hist: PeriodRecord,
    percentiles: Sequence[float],
    *,
    half_width: int | None = None,
) -> DrawpointSummary:
    """Per drawpoint over the whole run: tonnes, height of draw, dilution, dilution
    entry and grades (ensembles: mean and percentiles over replicates).

    Definitions (also in ``summary.json``): the draw column is
    :func:`jaxcave.flow.draw_column_tonnes` with ``half_width`` cells (default
    :func:`column_half_width`); HOD (height of draw) is 100 x tonnes drawn /
    column tonnes (% of the column) and that fraction of the column height (m);
    the dilution entry is :func:`jaxcave.flow.dilution_entry` (% of the column
    drawn when diluent first reports; empty where none has); dilution and grades
    are tonnage-weighted over everything drawn (grades without their missing
    values; ``<grade>_unknown_t``: tonnes drawn of unknown grade).

    Args:
        inputs: the run's inputs.
        states: final states, batched over replicates (leading axis R).
        hist: the history, batched ``(R, P, D)``.
        percentiles: reported for ensembles (R > 1).
        half_width: the draw column's half-width in cells.
    """

    how = "argument"
    if half_width is None:
        half_width, how = column_half_width(inputs)
    col = flow.draw_column_tonnes(
        inputs.block_model, inputs.drawpoints, half_width=half_width
    )
    height = _column_heights(inputs, half_width)
    t = np.asarray(hist.tonnes, float)  # (R, P, D)
    R, P, D = t.shape
    tbm = np.asarray(hist.tonnes_by_material, float)
    dil_t = tbm[..., list(inputs.diluent_ids)].sum(axis=-1)
    total = t.sum(axis=1)  # (R, D)
    with np.errstate(invalid="ignore", divide="ignore"):
        safe_col = np.where(col > 0, col, np.nan)
        hod_by_period = 100.0 * np.cumsum(t, axis=1) / safe_col
        q = {
            "tonnes": total,
            "hod_pct": 100.0 * total / safe_col,
            "hod_m": total / safe_col * height,
            "dilution_pct": np.where(
                total > 0,
                100.0 * dil_t.sum(axis=1) / np.where(total > 0, total, 1),
                np.nan,
            ),
        }
        de = np.stack(
            [
                flow.dilution_entry(
                    flow.replicate(states, r),
                    list(inputs.diluent_ids),
                    col,
                )
                for r in range(R)
            ]
        )
        q["dilution_entry_pct"] = de
        grades = _grades(inputs, hist, t)
        for g in inputs.grade_names:
            a = grades[g]
            ok = np.isfinite(a) & (t > 0)
            w = np.where(ok, t, 0.0)
            if g in inputs.grade_gaps:
                w = np.where(ok, t - grades[f"{g}_unknown_t"], 0.0)
            num = np.where(ok, w * np.where(ok, a, 0.0), 0.0).sum(axis=1)
            den = w.sum(axis=1)
            q[g] = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
            if g in inputs.grade_gaps:
                q[f"{g}_unknown_t"] = grades[f"{g}_unknown_t"].sum(axis=1)
    cols: dict = {"drawpoint": list(inputs.drawpoints.names)}
    cols["easting_m"] = [r.easting_m for r in inputs.records]
    cols["northing_m"] = [r.northing_m for r in inputs.records]
    cols["elevation_m"] = [r.elevation_m for r in inputs.records]
    cols["footprint_cells"] = [len(fp) for fp in inputs.drawpoints.cells]
    cols["column_t"] = col
    cols["column_height_m"] = height
    cols["scheduled_t"] = inputs.schedule.sum(axis=0)
    for name, v in q.items():
        if R == 1:
            cols[name] = v[0]
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: none drawn
            cols[f"{name}_mean"] = np.nanmean(v, axis=0)
            for p in percentiles:
                cols[f"{name}_p{p:g}"] = np.nanpercentile(v, p, axis=0)
    cols["dilution_entry_reached_fraction"] = np.isfinite(de).mean(axis=0)
    h = inputs.table.cell_size_m
    definition = {
        "draw_column": (
            "caved, non-air cells from the drawpoint level up whose plan position "
            f"lies within {half_width} cell(s) of the drawpoint's footprint "
            f"(a {(2 * half_width + 1) * h:g} m square for a one-cell drawpoint)"
        ),
        "column_half_width_cells": int(half_width),
        "column_width_m": float((2 * half_width + 1) * h),
        "column_width_from": how,
        "hod_pct": "100 x tonnes drawn / column_t",
        "hod_m": "tonnes drawn / column_t x column_height_m",
        "dilution_entry_pct": (
            "100 x tonnes drawn before the first diluent cell / column_t "
            "(empty: no diluent drawn yet)"
        ),
        "units": "tonnes t, lengths m, dilution and HOD in % (0-100)",
    }
    per = dict(q)
    per["hod_pct_by_period"] = hod_by_period
    return DrawpointSummary(cols, per, col, height, definition)


# every CSV a run writes: floats with 15 significant digits (jaxcave.io.write_csv)
CSV_FLOATS = "15 significant digits (relative rounding <= 5e-15); NaN: empty cell"


def input_notes(inputs: FlowInputs) -> list[str]:
    """One-line notes on how the inputs were read: absent blocks and what they
    became, sub-blocks, missing values, a turned model, drawpoint levels."""
    notes = []
    sp = inputs.sparse
    name = Path(inputs.table.path).name
    if sp is not None:
        c = sp.counts
        absent = c["absent_above"] + c["absent_below"]
        if absent:
            notes.append(
                f"{name}: sparse block model: {absent} of the {c['cells']} cells "
                f"absent ({c['absent_above']} above the highest block of their "
                f"plan column: {c['absent_above_rule']}; {c['absent_below']} below "
                f"it: {c['absent_below_rule']})"
            )
        if c.get("resampled"):
            notes.append(
                f"{name}: blocks that do not fit cubic cells of "
                f"{inputs.table.cell_size_m:g} m ([block_model] cell_size_m) split "
                "into the cells they overlap, by volume (tonnes and metal kept; "
                "a cell's grade is the tonnage-weighted grade of its parts)"
            )
        elif c["sub_blocked_cells"] or c["partly_covered_cells"]:
            notes.append(
                f"{name}: sub-blocks: {c['rows']} rows read into {c['present']} flow "
                f"cells of {inputs.table.cell_size_m:g} m; cells made of several "
                f"sub-blocks: {c['sub_blocked_cells']}, cells only partly filled: "
                f"{c['partly_covered_cells']} (tonnes summed, grades "
                "tonnage-weighted)"
            )
        if c["missing_values"]:
            parts = ", ".join(f"{k} {v}" for k, v in c["missing_values"].items())
            notes.append(
                f"{name}: missing values (rows): {parts}; left out of the "
                "tonnage-weighted grades (tonnes of unknown grade: <grade>_unknown_t)"
            )
        waste = waste_grade_note(name, c.get("waste_grades", []))
        if waste is not None:
            notes.append(waste)
        if c["bearing_deg"]:
            notes.append(
                f"{name}: model axes at bearing {c['bearing_deg']:g} deg; fields and "
                "figures are in the model frame"
            )
    levels: dict[float, list[str]] = {}
    for r in inputs.records:
        z = inputs.table.origin_m[2] + r.cell[2] * inputs.table.cell_size_m
        levels.setdefault(z, []).append(r.name)
    if len(levels) > 1:
        parts = "; ".join(f"{z:g} m: {', '.join(n)}" for z, n in sorted(levels.items()))
        notes.append(
            f"drawpoints on {len(levels)} levels ({parts}): each draws from its own "
            "cell; draw columns (HOD, dilution entry) start at each drawpoint's "
            "level; stress probes use the lowest level"
        )
    return notes


def grade_fields(inputs: FlowInputs) -> dict[str, np.ndarray]:
    """The grades of the block model as read, ``(nx, ny, nz)`` (NaN where the block
    is absent or its value missing), for the 3D field files."""
    src = inputs.table if inputs.sparse is None else inputs.sparse.source
    return {
        g: np.asarray(src.attributes[g], float)
        for g in inputs.grade_names
        if g.isidentifier() and g not in _FIELD_NAMES
    }


def _grade_units(name: str) -> str:
    """Units of a grade column from its name's usual suffix, else "1"."""
    low = name.lower()
    for suffixes, unit in (
        (("_pct", "pct", "_percent", "%"), "percent"),
        (("_gt", "_gpt", "_g_t", "gpt"), "g/t"),
        (("_ppm", "ppm"), "ppm"),
    ):
        if low.endswith(suffixes):
            return unit
    return "1"


# what each 3D field of a run is (netCDF long_name; jaxcave.runner.run_fields)
_FIELD_NAMES = {
    "material": "material id of the block before the draw",
    "material_final": "material id of what is in the cell after the draw "
    "(replicate 0; fill: no material: empty, air or solid rock)",
    "d50_m": "mean fragment size d50 of the block",
    "cave": "cell caved (flowable) before the draw",
    "d50_final_m": "d50 of what is in the cell after the draw (replicate 0)",
    "origin_elevation_m": "original elevation of what is in the cell after the "
    "draw (replicate 0)",
    "extraction_zone": "fraction of replicates in which the block was extracted",
    "movement_zone": "fraction of replicates in which the block moved",
    "sigma_v_MPa": "vertical stress after the draw (replicate 0)",
    "sigma_v_ratio": "vertical stress after the draw over the pre-draw stress",
}


def field_metadata(inputs: FlowInputs) -> dict[str, dict]:
    """CF variable attributes of the run's 3D fields (``write_netcdf(variables=)``):
    long names, the materials as flags, -1 as the fill value of
    ``material_final``, grade units from their names."""
    labels = [str(x).strip().replace(" ", "_") or "_" for x in inputs.material_labels]
    flags = {
        "flag_values": list(range(len(labels))),
        "flag_meanings": " ".join(labels),
    }
    out = {k: {"long_name": v} for k, v in _FIELD_NAMES.items()}
    out["material"].update(flags)
    out["material_final"].update(flags, _FillValue=-1)
    out["cave"].update(flag_values=[0, 1], flag_meanings="solid_rock caved")
    for g in inputs.grade_names:
        out[g] = {
            "long_name": f"{g} of the block as read (NaN: absent block or "
            "missing value)",
            "units": _grade_units(g),
        }
    return out
