"""The run's reports: per period and drawpoint, and per drawpoint over the run.

:func:`drawpoint_summary` (``drawpoint_summary.csv``): tonnes, height of draw,
dilution, dilution entry (% of the ore column: the non-diluent tonnes of the
draw column of :mod:`._draw_column`) and grades per drawpoint;
:func:`field_metadata` and :func:`grade_fields`: what the 3D field files say about
each field;
:func:`input_notes`: how the inputs were read. This stage depends on the inputs
(:mod:`._inputs`, :mod:`._sparse`) and the flow's outputs only.

The drawpoint report: one row per period and drawpoint.

Columns (single run): ``period, drawpoint, days, scheduled_t, tonnes, t_<material>``
for every material, ``dilution_pct`` (diluent share of the period's tonnes),
``cum_tonnes, cum_dilution_pct``, ``d50_m`` (tonnage-weighted mean d50 of the cells
drawn), one column per grade (tonnage-weighted mean), ``owed_t`` (tonnes carried to
the next period, Paper 5 rounding to whole cells) and ``exhausted`` (0/1).
Ensembles: the per-replicate table gets a ``replicate`` column; the summary table has
``<quantity>_mean`` and ``<quantity>_p<q>`` columns for every quantity and
``exhausted_fraction``. Percentiles ignore replicates where nothing was drawn (NaN).
With ``[draw_control]``, ``requested_t`` (the schedule's tonnes) comes before
``scheduled_t`` (then the rule's tonnes, what the simulator was asked).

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

import equinox as eqx
import jax.numpy as jnp
import numpy as np

from .. import flow
from ..flow import PeriodRecord
from ._draw_column import DrawColumns, run_draw_columns
from ._inputs import FlowInputs
from ._recovery import (
    Recovery,
    definition as recovery_definition,
    recovery,
    recovery_columns,
)
from ._sparse import known_name
from ._waste_grades import waste_grade_note

__all__ = [
    "CSV_FLOATS",
    "DrawpointSummary",
    "input_notes",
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


def _with_recovery(inputs, hist, frag, rec: Recovery | None) -> dict:
    """:func:`_quantities` and, with ``rec``, the recovery columns after the
    grades (before ``owed_t``)."""
    q = _quantities(inputs, hist, frag)
    if rec is None:
        return q
    owed = q.pop("owed_t")
    q.update(recovery_columns(rec, inputs.grade_names))
    q["owed_t"] = owed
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
    if inputs.draw_control is not None:  # what the planner asked, before the rule
        cols["requested_t"] = np.tile(
            inputs.draw_control["requested_t"].reshape(-1), reps
        )
    cols["scheduled_t"] = np.tile(inputs.schedule.reshape(-1), reps)
    return cols


def report_columns(
    inputs: FlowInputs,
    hist: PeriodRecord,
    *,
    replicate_column: bool = False,
    frag: dict | None = None,
    recovery: Recovery | None = None,
) -> dict[str, Sequence]:
    """The per-run report as CSV columns, rows ordered (replicate,) period,
    drawpoint. ``hist`` is batched over replicates (leading axis R); ``frag`` is
    the BCCM report of a coupled run, arrays ``(R, P, D)`` (or None);
    ``recovery`` (:attr:`DrawpointSummary.recovery`) adds the recovery columns."""
    R = np.shape(hist.tonnes)[0]
    cols = _keys(inputs, R if replicate_column else None)
    for name, v in _with_recovery(inputs, hist, frag, recovery).items():
        cols[name] = v.reshape(-1)
    cols["exhausted"] = np.asarray(hist.exhausted).reshape(-1).astype(int)
    return cols


def ensemble_report_columns(
    inputs: FlowInputs,
    hist: PeriodRecord,
    percentiles: Sequence[float],
    *,
    frag: dict | None = None,
    recovery: Recovery | None = None,
) -> dict[str, Sequence]:
    """Mean and percentiles over replicates of every quantity, one row per period
    and drawpoint (``frag``, ``recovery``: as :func:`report_columns`)."""
    cols = _keys(inputs, None)
    for name, v in _with_recovery(inputs, hist, frag, recovery).items():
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
            ``tonnes``, ``hod_m``, ``hod_pct``, ``dilution_pct``,
            ``dilution_entry_pct`` (% of ``ore_t``),
            ``dilution_entry_column_pct`` (% of ``column_t``), the grades; and
            ``hod_m_by_period``, ``hod_pct_by_period``, ``column_t_by_period``
            and ``ore_t_by_period`` (t),
            ``column_height_m_by_period`` and ``cave_back_m_by_period`` (m)
            ``(R, P, D)``: HOD and draw column at the end of each period (a
            ``[cave]`` run's column grows with the cave).
        draw_columns: the tributary areas and draw columns
            (:class:`jaxcave.runner._draw_column.DrawColumns`), the same the
            draw-control rule uses.
        definition: the draw column, HOD, recovery and units, JSON-ready
            (``summary.json``).
        recovery: ore and metal recovery per drawpoint and period and over the
            footprint (:class:`jaxcave.runner._recovery.Recovery`).
    """

    columns: dict
    per_replicate: dict
    draw_columns: DrawColumns
    definition: dict
    recovery: Recovery | None = None

    @property
    def column_t(self) -> np.ndarray:
        """In-situ tonnes of each drawpoint's draw column ``(D,)``."""
        return self.draw_columns.column_t

    @property
    def column_height_m(self) -> np.ndarray:
        """``column_t / tonnes_per_m`` of each drawpoint ``(D,)``, m."""
        return self.draw_columns.column_height_m


def drawpoint_summary(
    inputs: FlowInputs,
    states,
    hist: PeriodRecord,
    percentiles: Sequence[float],
    *,
    columns: DrawColumns | None = None,
    caved_period: np.ndarray | None = None,
) -> DrawpointSummary:
    """Per drawpoint over the whole run: tonnes, height of draw, dilution, dilution
    entry and grades (ensembles: mean and percentiles over replicates).

    Definitions (also in ``summary.json``; :mod:`jaxcave.runner._draw_column`):
    the draw column is the drawpoint's tributary area from its level to the cave
    back; HOD is tonnes drawn / tonnes per metre (m, the draw-control rule's HOD)
    and 100 x tonnes drawn / column tonnes (% of the column); the dilution entry
    (``dilution_entry_pct``) is the thesis's: :func:`jaxcave.flow.dilution_entry`
    of the column's ore tonnes ``ore_t`` (% of the ore column, to the ore/waste
    contact, drawn when diluent first reports; empty where none has), and
    ``dilution_entry_column_pct`` the same tonnes over ``column_t``; dilution and
    grades are
    tonnage-weighted over everything drawn (grades without their missing values;
    ``<grade>_unknown_t``: tonnes drawn of unknown grade).

    Args:
        inputs: the run's inputs.
        states: final states, batched over replicates (leading axis R).
        hist: the history, batched ``(R, P, D)``.
        percentiles: reported for ensembles (R > 1).
        columns: the draw columns (default :func:`run_draw_columns` of the
            inputs: the cave before the draw).
        caved_period: ``[cave]`` runs: ``(R, nx, ny, nz)`` the period before whose
            draw each block caved (-1 never; :class:`jaxcave.flow.CaveState`).
            The draw column then follows the cave: at the end of period ``p`` it
            reaches the cave back of the cells caved by then (``columns`` is
            ignored); ``column_t`` and ``column_height_m`` are the last period's
            (replicate mean), HOD by period uses each period's column, and the
            dilution entry the (ore) column of the period in which the first
            diluent reported.
    """
    t = np.asarray(hist.tonnes, float)  # (R, P, D)
    R, P, D = t.shape
    if caved_period is None:
        dc = run_draw_columns(inputs) if columns is None else columns
        col_p = np.broadcast_to(dc.column_t, (R, P, D))
        tpm_p = np.broadcast_to(dc.tonnes_per_m, (R, P, D))
        h_p = np.broadcast_to(dc.column_height_m, (R, P, D))
        back_p = np.broadcast_to(dc.cave_back_m, (R, P, D))
        ore_p = np.broadcast_to(dc.ore_t, (R, P, D))
    else:
        dc, col_p, tpm_p, h_p, back_p, ore_p = cave_columns(inputs, caved_period, P)
    col = dc.column_t
    tbm = np.asarray(hist.tonnes_by_material, float)
    dil_t = tbm[..., list(inputs.diluent_ids)].sum(axis=-1)
    total = t.sum(axis=1)  # (R, D)
    cum = np.cumsum(t, axis=1)
    with np.errstate(invalid="ignore", divide="ignore"):
        q = {
            "tonnes": total,
            "hod_m": total / np.where(tpm_p[:, -1] > 0, tpm_p[:, -1], np.nan),
            "hod_pct": 100.0 * total / np.where(col_p[:, -1] > 0, col_p[:, -1], np.nan),
            "dilution_pct": np.where(
                total > 0,
                100.0 * dil_t.sum(axis=1) / np.where(total > 0, total, 1),
                np.nan,
            ),
        }
        # the thesis's dilution entry: % of the ORE column (to the ore/waste
        # contact, Laubscher's H_dc), and the same tonnes over the whole column
        # (waste cap included), comparable with hod_pct
        de, de_col = (
            np.stack(
                [
                    _dilution_entry(
                        flow.replicate(states, r), list(inputs.diluent_ids), c[r]
                    )
                    for r in range(R)
                ]
            )
            for c in (ore_p, col_p)
        )
        q["dilution_entry_pct"] = de
        q["dilution_entry_column_pct"] = de_col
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
    cols["tributary_area_m2"] = dc.area_m2
    cols["tonnes_per_m"] = dc.tonnes_per_m
    cols["column_t"] = col
    cols["ore_t"] = dc.ore_t
    cols["column_height_m"] = dc.column_height_m
    cols["ore_height_m"] = dc.ore_height_m
    cols["cave_back_m"] = dc.cave_back_m
    if inputs.draw_control is not None:  # the planner's schedule, before the rule
        cols["requested_t"] = inputs.draw_control["requested_t"].sum(axis=0)
    cols["scheduled_t"] = inputs.schedule.sum(axis=0)
    rec = recovery(inputs, states, hist, dc, caved_period=caved_period)
    q.update(_recovery_totals(rec, inputs.grade_names))
    cols.update(_column_contents(rec, inputs.grade_names))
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
    definition = {
        **dc.definition(),
        "ore_t": "non-diluent in-situ tonnes of the draw column (the ore column, "
        "from the drawpoint's level to the ore/waste contact)",
        "dilution_entry_pct": (
            "the thesis's dilution entry (Eq. 2.5, Table 1): 100 x tonnes drawn "
            "before the first diluent cell / ore_t, % of the ore column extracted "
            "when dilution first reports (empty: no diluent drawn yet)"
        ),
        "dilution_entry_column_pct": (
            "the same tonnes / column_t (the whole column to the cave back, "
            "diluent included: on the scale of hod_pct)"
        ),
        "scheduled_t": "tonnes the simulator was asked (with [draw_control]: the "
        "rule's; requested_t: the schedule's)",
        **recovery_definition(rec.metal_units),
        "units": "tonnes t, lengths m, areas m^2, dilution, HOD % and recovery in "
        "% (0-100); metal: metal_units",
    }
    if caved_period is not None:
        definition["draw_column_cave"] = (
            "[cave] run: the column of each period reaches the cave back of the "
            "cells caved by its end; column_t, column_height_m, cave_back_m and "
            "hod_pct use the last period's (replicate mean), hod_m_by_period and "
            "hod_pct_by_period each period's, dilution_entry_pct (ore_t) and "
            "dilution_entry_column_pct (column_t) the column of the period in "
            "which the first diluent reported"
        )
    per = dict(q)
    with np.errstate(invalid="ignore", divide="ignore"):
        per["hod_m_by_period"] = cum / np.where(tpm_p > 0, tpm_p, np.nan)
        per["hod_pct_by_period"] = 100.0 * cum / np.where(col_p > 0, col_p, np.nan)
        per["column_t_by_period"] = np.asarray(col_p)
        per["ore_t_by_period"] = np.asarray(ore_p)
        per["column_height_m_by_period"] = np.asarray(h_p, float)
        per["cave_back_m_by_period"] = np.asarray(back_p, float)
    per.update({f"{k}_by_period": v for k, v in rec.by_period.items()})
    return DrawpointSummary(cols, per, dc, definition, rec)


def _recovery_totals(rec: Recovery, grades) -> dict:
    """The recovery over the run per replicate and drawpoint ``(R, D)``."""
    keys = ["ore_drawn_t", "ore_recovery_pct"]
    for g in grades:
        keys += [f"{g}_metal_drawn", f"{g}_metal_recovery_pct"]
    return {k: rec.by_period[k][:, -1] for k in keys}


def _column_contents(rec: Recovery, grades) -> dict:
    """The draw column's in-situ ore and metal at the end of the run (replicate
    mean: a [cave] run's column differs between replicates) ``(D,)``."""
    keys = ["column_ore_t"]
    for g in grades:
        keys.append(f"{g}_column_metal")
        if f"{g}_column_unknown_t" in rec.by_period:
            keys.append(f"{g}_column_unknown_t")
    return {k: rec.by_period[k][:, -1].mean(axis=0) for k in keys}


def cave_columns(inputs: FlowInputs, caved_period, P: int):
    """The draw columns of a ``[cave]`` run at the end of every period.

    The one definition (:func:`run_draw_columns`) is applied to the cave of each
    period (blocks with ``0 <= caved_period <= p``), so a growing cave grows the
    columns. Periods whose cave is unchanged are computed once. Returns the last
    period's :class:`DrawColumns` with the replicate means of its column fields,
    and the column tonnes, tonnes per metre, column height, cave back (m) and
    ore tonnes ``(R, P, D)``."""
    cp = np.asarray(caved_period)
    bm = inputs.block_model
    memo: dict[bytes, DrawColumns] = {}
    R, D = cp.shape[0], len(inputs.drawpoints)
    col, tpm, height, back, ore = (np.zeros((R, P, D)) for _ in range(5))
    last = []
    for r in range(R):
        for p in range(P):
            cave = (cp[r] >= 0) & (cp[r] <= p)
            key = np.packbits(cave).tobytes()
            if key not in memo:
                b = eqx.tree_at(lambda b: b.cave, bm, jnp.asarray(cave))
                memo[key] = run_draw_columns(
                    dataclasses.replace(inputs, block_model=b),
                    caved=np.asarray(b.granular),
                )
            col[r, p], tpm[r, p] = memo[key].column_t, memo[key].tonnes_per_m
            height[r, p] = memo[key].column_height_m
            back[r, p] = memo[key].cave_back_m
            ore[r, p] = memo[key].ore_t
        last.append(memo[key])
    fields = ("tonnes_per_m", "column_t", "ore_t", "column_height_m", "cave_back_m")
    fields += ("ore_height_m",)
    mean = {f: np.mean([getattr(c, f) for c in last], axis=0) for f in fields}
    return dataclasses.replace(last[0], **mean), col, tpm, height, back, ore


def _dilution_entry(state, diluent, col_p) -> np.ndarray:
    """:func:`jaxcave.flow.dilution_entry` against the column of the period in
    which each drawpoint's first diluent reported, ``col_p`` ``(P, D)``."""
    log = flow.extraction_log(state)
    dil = np.isin(log["material"], np.atleast_1d(diluent))
    P, D = col_p.shape
    when = np.full(D, P - 1)
    for d in range(D):
        hit = np.nonzero(dil & (log["drawpoint"] == d))[0]
        if hit.size:
            when[d] = min(int(log["period"][hit[0]]), P - 1)
    by_p = {p: flow.dilution_entry(state, diluent, col_p[p]) for p in set(when)}
    return np.array([by_p[when[d]][d] for d in range(D)])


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
