"""What a ``[draw_control]`` run writes (:func:`write_draw_control`).

- ``draw_control_report.csv``: one row per period and drawpoint: requested and
  given tonnes, the limit that bound, the HOD (by tonnes given and by tonnes drawn),
  UI / SUI / Delta (thesis Eq. 2.8, of the tonnes drawn), the fragment size, the
  hang-up ratio and risk level (thesis 3.3); ensembles: means over replicates
  (and the risk level of the mean ratio);
- ``draw_control_periods.csv``: per period the tonnes the schedule asked
  (``requested_t``), the rule's target, carried in and out, given (the rule's
  tonnes) and drawn, the shortfall against the schedule (``shortfall_t``,
  ``cum_shortfall_t``) and the share of tonnes drawn in isolation; balances
  rounded to 1e-6 t (:func:`balance`);
- ``draw_control.json``: the limits, tonnes per metre of HOD per drawpoint, the
  neighbourhood, totals, the dilution entry simulated and predicted by the
  thesis's Table 1 relation, and notes on what each number rests on.
"""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .. import flow, planning
from ..io import write_csv

__all__ = ["REPORT", "PERIODS", "SUMMARY", "balance", "write_draw_control"]

REPORT = "draw_control_report.csv"
PERIODS = "draw_control_periods.csv"
SUMMARY = "draw_control.json"


def balance(x):
    """Tonnes of a balance rounded to 1e-6 t for the report (the state keeps
    every digit): differences of sums of equal tonnes print as 0, not -7e-12."""
    return np.round(np.asarray(x, float), 6) + 0.0  # + 0.0: no "-0"


def _fragment_sizes(result, R, P, D):
    """(size (R, P, D) m, label, thresholds, ratio label), the hang-up inputs."""
    frag = result.frag_report
    if frag is not None and "d_max_m" in frag:
        return (
            np.asarray(frag["d_max_m"], float),
            "d_max_m: largest fragment of the BCCM-reported PSD (upper edge of the "
            "coarsest class past 1 % of the mass)",
            (planning.ORE_PASS_RATIO,),
            "D/d_max against 5 (thesis Paper 2 s3.2, after ore-pass studies)",
        )
    d50 = np.asarray(result.history.d50, float).reshape(R, P, D)
    return (
        d50,
        "d50_m: tonnage-weighted cell d50 of the cells drawn (no fragmentation "
        "model in the scenario, so no d80 or largest fragment is known)",
        (planning.KVAPIL_RATIO,),
        "D/d50 against Kvapil's continuous-flow opening 5.92 d50 (thesis Eq. 2.1)",
    )


def _nanmean(a, axis=0):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(a, axis=axis)


def write_draw_control(result, stage: Path) -> list[Path]:
    """Write the draw-control report, period table and summary into ``stage``."""
    inp = result.inputs
    sc = inp.scenario
    spec, plan = sc.draw_control, inp.draw_control
    names = list(inp.drawpoints.names)
    R = result.replicates
    P, D = plan["given_t"].shape
    drawn = np.asarray(result.history.tonnes, float).reshape(R, P, D)
    cum = np.cumsum(drawn, axis=1)
    tpm = plan["tonnes_per_m"]
    hod = cum / tpm
    ui, sui, delta = (
        np.asarray(a, float)
        for a in planning.uniformity_index(jnp.asarray(drawn), plan["neighbours"])
    )
    size, size_note, thresholds, ratio_note = _fragment_sizes(result, R, P, D)
    cols = {
        "period": list(np.repeat(inp.periods, D)),
        "drawpoint": names * P,
        "requested_t": plan["requested_t"].reshape(-1),
        "given_t": plan["given_t"].reshape(-1),
        "limit": [planning.LIMIT_NAMES[k] for k in plan["limit"].reshape(-1)],
        "hod_given_m": plan["hod_given_m"].reshape(-1),
        "drawn_t": _nanmean(drawn).reshape(-1),
        "hod_m": _nanmean(hod).reshape(-1),
        "hod_limit_m": np.tile(np.where(np.isfinite(plan["hod_limit_m"]),
                                        plan["hod_limit_m"], np.nan), P),
        "ui": _nanmean(ui).reshape(-1),
        "sui": _nanmean(sui).reshape(-1),
        "inactive_neighbours": _nanmean(delta).reshape(-1),
    }  # fmt: skip
    if R > 1:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            for q in sc.percentiles:
                cols[f"ui_p{q:g}"] = np.nanpercentile(ui, q, axis=0).reshape(-1)
    size_col = "d_max_m" if size_note.startswith("d_max") else "d50_m"
    cols[size_col] = _nanmean(size).reshape(-1)
    notes = [f"fragment size: {size_note}"]
    if spec.opening_width_m is not None:
        with np.errstate(invalid="ignore", divide="ignore"):
            ratio = spec.opening_width_m / _nanmean(size)
        level = np.asarray(planning.hangup_risk_level(jnp.asarray(ratio), thresholds))
        risk = planning.risk_names(len(thresholds))
        cols["opening_ratio"] = ratio.reshape(-1)
        cols["hangup_risk"] = [risk[k] if k >= 0 else "" for k in level.reshape(-1)]
        notes.append(f"hang-up risk: {ratio_note}; empty where nothing was drawn")
        if result.frag_report is not None and "d80_m" in result.frag_report:
            d80 = _nanmean(np.asarray(result.frag_report["d80_m"], float))
            with np.errstate(invalid="ignore", divide="ignore"):
                cols["opening_ratio_d80"] = (spec.opening_width_m / d80).reshape(-1)
        if spec.drawbell_volume_m3 is not None:
            with np.errstate(invalid="ignore", divide="ignore"):
                vr = spec.drawbell_volume_m3 / _nanmean(size) ** 3
            cols["volume_ratio"] = vr.reshape(-1)
            if spec.volume_ratio_thresholds is not None:
                vt = spec.volume_ratio_thresholds
                lv = np.asarray(planning.hangup_risk_level(jnp.asarray(vr), vt))
                rn = planning.risk_names(len(vt))
                cols["volume_risk"] = [rn[k] if k >= 0 else "" for k in lv.reshape(-1)]
            else:
                notes.append(
                    "volume ratio reported without a risk level: the thesis gives "
                    "no thresholds (Figure 3.10 is not tabulated); set "
                    "draw_control.volume_ratio_thresholds"
                )
    else:
        notes.append("no hang-up risk: set draw_control.opening_width_m")
    files = [write_csv(stage / REPORT, cols)]

    # per period
    iso = np.where(np.nan_to_num(ui, nan=-1.0) >= spec.isolated_ui, drawn, 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        iso_pct = 100.0 * iso.sum(2) / drawn.sum(2)  # (R, P)
    asked = plan["requested_t"].sum(1)
    drawn_p = _nanmean(drawn.sum(2))
    files.append(
        write_csv(
            stage / PERIODS,
            {
                "period": list(inp.periods),
                "requested_t": balance(asked),
                "target_t": balance(plan["target_t"]),
                "carried_in_t": balance(plan["carried_in_t"]),
                "given_t": balance(plan["given_t"].sum(1)),
                "carried_t": balance(plan["carried_t"]),
                "drawn_t": balance(drawn_p),
                "shortfall_t": balance(asked - drawn_p),
                "cum_shortfall_t": balance(np.cumsum(asked - drawn_p)),
                "isolated_pct": _nanmean(iso_pct),
            },
        )
    )

    # the run: totals, dilution entry simulated and predicted
    diluent = list(inp.diluent_ids)
    de = np.stack(
        [
            flow.dilution_entry(
                flow.replicate(result.states, r),
                diluent,
                plan["columns"].ore_t,  # the ore column (drawpoint_summary's)
            )
            for r in range(R)
        ]
    )
    iso_run = 100.0 * iso.sum((1, 2)) / np.maximum(drawn.sum((1, 2)), 1e-300)
    rows = planning.load_uniformity_table()
    lo = min(r.pct_tonnes_isolation for r in rows)
    hi = max(r.pct_tonnes_isolation for r in rows)
    iso_mean = float(np.mean(iso_run))
    if lo <= iso_mean <= hi:
        de_pred = float(planning.dilution_entry_from_isolation(iso_mean))
        pred_note = "thesis Table 1 relation (least-squares line through its 4 rows)"
    else:
        de_pred = None
        pred_note = (
            f"not predicted: {iso_mean:.1f} % of the tonnes drawn in isolation lies "
            f"outside Table 1's range {lo:g}-{hi:g} %"
        )
    laubscher = _laubscher(inp, result, drawn, plan, spec)
    owed = np.asarray(result.history.owed, float).reshape(R, P, D)[:, -1].sum(1)
    summary = {
        "strategy": spec.strategy,
        "hod_limit_m": {
            n: (float(v) if np.isfinite(v) else None)
            for n, v in zip(names, plan["hod_limit_m"], strict=True)
        },
        "max_rate_t": spec.max_rate_t,
        "band_m": spec.band_m,
        "opening_width_m": spec.opening_width_m,
        "drawbell_volume_m3": spec.drawbell_volume_m3,
        "isolated_ui": spec.isolated_ui,
        "neighbour_radius_m": plan["neighbour_radius_m"],
        "neighbours": {
            n: [names[i] for i in np.flatnonzero(plan["neighbours"][d])]
            for d, n in enumerate(names)
        },
        "tonnes_per_m": dict(zip(names, map(float, tpm), strict=True)),
        "column_t": dict(zip(names, map(float, plan["column_t"]), strict=True)),
        "totals_t": {
            k: float(balance(v))
            for k, v in (
                ("requested", plan["requested_t"].sum()),
                ("given", plan["given_t"].sum()),
                ("carried_after_last_period", plan["carried_t"][-1]),
                ("drawn_mean", drawn.sum((1, 2)).mean()),
                ("owed_by_the_simulator_mean", owed.mean()),
                (
                    "shortfall_against_schedule_mean",
                    plan["requested_t"].sum() - drawn.sum((1, 2)).mean(),
                ),
            )
        },  # fmt: skip
        "isolated_pct_mean": iso_mean,
        "dilution_entry_pct": {
            "simulated_mean": float(np.nanmean(de)) if np.isfinite(de).any() else None,
            "simulated_per_drawpoint_mean": {
                n: (float(v) if np.isfinite(v) else None)
                for n, v in zip(names, _nanmean(de), strict=True)
            },
            "table1_prediction": de_pred,
            "table1_note": pred_note,
            "laubscher_eq_2_5": laubscher,
        },
        "notes": notes
        + [
            "tonnes per metre of HOD: caved tonnes of the drawpoint's tributary "
            "area on its level per metre (the one draw column of "
            "drawpoint_summary.csv and hod_map.png); HOD = cumulative tonnes / that",
            "band: live neighbours end each period within band_m of HOD (HODs "
            "filled to a common level, lowest first, under each drawpoint's rate "
            "and HOD limit); max_rate_t caps the tonnes per period",
            f"UI >= {spec.isolated_ui:g} counts as isolated draw (our assumption: "
            "the thesis does not give the UI that separates isolated from "
            "semi-uniform draw)",
            "requested = given + carried after the last period; given = drawn + "
            "owed by the simulator (whole cells); shortfall = requested - drawn "
            "(the planner's schedule against what was drawn); balances rounded to "
            "1e-6 t in this file and the periods table",
        ],
    }
    (stage / SUMMARY).write_text(json.dumps(summary, indent=2) + "\n")
    files.append(stage / SUMMARY)
    return files


def _laubscher(inp, result, drawn, plan, spec) -> dict:
    """Eq. 2.5 on the run: H_dc the non-diluent column over tonnes per metre (mean
    over drawpoints), H_iz from the movement zone of each replicate, DCF from the
    monthly standard deviation of the tonnes drawn (Eq. 2.6)."""
    R = drawn.shape[0]
    bm = inp.block_model
    # the non-diluent tonnes of each draw column over its tonnes per metre
    h_dc = float(np.mean(plan["columns"].ore_height_m))
    days = None
    if inp.coupling is not None:
        days = inp.coupling.period_days
    elif inp.days is not None:
        days = inp.days
    out = {"H_dc_m": h_dc, "swell_factor": spec.swell_factor}
    if days is None:
        out["note"] = (
            "not computed: the schedule has no days column (Eq. 2.6 needs months)"
        )
        return out
    d_e = float(np.mean([planning.monthly_extraction_std(drawn[r], days)
                         for r in range(R)]))  # fmt: skip
    h_iz = [
        planning.interaction_height(
            flow.movement_zone(flow.replicate(result.states, r)),
            inp.drawpoints.cells,
            bm.cell_size,
        )
        for r in range(R)
    ]
    out.update(d_e_t=d_e, H_iz_m=float(np.nanmean(h_iz)) if np.isfinite(h_iz).any()
               else None)  # fmt: skip
    try:
        dcf = float(planning.draw_control_factor(d_e))
        out["dcf"] = dcf
        out["de_pct"] = float(
            planning.laubscher_dilution_entry(
                h_dc, spec.swell_factor, out["H_iz_m"], dcf
            )
        )
        out["note"] = (
            "H_iz: lowest level where the movement zone covers 95 % of the plan "
            "between the drawpoints; swell factor as given (default 1.12, medium)"
        )
    except (ValueError, TypeError) as e:
        out["note"] = f"not computed: {e}"
    return out
