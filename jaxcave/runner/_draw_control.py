"""The ``[draw_control]`` table in a run: the draw-control rule applied to the
schedule before the simulation (the report written after it is
:mod:`._draw_control_report`).

The rule (:func:`jaxcave.planning.plan_schedule`) turns the schedule's tonnes per
period into tonnes per drawpoint under the HOD limit, the maximum rate and the
strategy; what the limits refuse is carried to the next period, and what is
still carried after the last period is reported, never dropped. The simulator
then draws the rule's tonnes (the report's ``scheduled_t``). The tonnes per
metre of HOD are those of the one draw column of :mod:`._draw_column`.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from .. import flow, planning
from ._draw_column import run_draw_columns
from ._errors import ScenarioError

__all__ = ["apply_draw_control", "draw_control_note"]


def apply_draw_control(inputs):
    """The rule applied to ``inputs.schedule``: a copy of the inputs whose schedule
    is the rule's tonnes, with the plan in ``inputs.draw_control`` (a dict)."""
    sc = inputs.scenario
    spec = sc.draw_control
    sched = np.asarray(inputs.schedule, float)
    D = sched.shape[1]
    columns = run_draw_columns(inputs)  # the one draw column (._draw_column)
    tpm, col = columns.tonnes_per_m, columns.column_t
    if np.any(tpm <= 0):
        bad = [n for n, v in zip(inputs.drawpoints.names, tpm, strict=True) if v <= 0]
        raise ScenarioError(
            sc.path,
            f"drawpoints {bad[:3]} have no granular cell on their level in their "
            "tributary area, so their height of draw is undefined",
            field="draw_control",
        )
    xy = np.asarray([(r.easting_m, r.northing_m) for r in inputs.records], float)
    radius = spec.neighbour_radius_m or planning.default_neighbour_radius(xy)
    nb = planning.neighbours_within(xy, radius) if D > 1 else np.zeros((1, 1), bool)
    strategy = {
        "schedule": planning.Scheduled(),
        "uniform": planning.Uniform(),
        "sequenced": planning.Sequenced(),
        "band": None,
    }[spec.strategy]
    if spec.strategy == "band":
        strategy = planning.UniformityBand(spec.band_m, nb)
    hod = _hod_limits(sc, spec, list(inputs.drawpoints.names))
    ctrl = planning.DrawControl(
        hod,
        tpm,
        np.inf if spec.max_rate_t is None else spec.max_rate_t,
        planning.open_periods_from_schedule(sched),
        strategy,
    )
    given, info, final = planning.plan_schedule(jnp.asarray(sched), ctrl)
    plan = {
        "requested_t": sched,
        "given_t": np.asarray(given, float),
        "target_t": np.asarray(info.target_t, float),
        "carried_in_t": np.asarray(info.carried_in_t, float),
        "carried_t": np.asarray(info.carried_t, float),
        "limit": np.asarray(info.limit),
        "hod_given_m": np.asarray(info.hod_m, float),
        "tonnes_per_m": tpm,
        "column_t": col,
        "columns": columns,
        "neighbours": nb,
        "neighbour_radius_m": float(radius),
        "hod_limit_m": hod,
    }
    new_sched = flow.make_schedule(inputs.drawpoints, plan["given_t"])
    return dataclasses.replace(inputs, schedule=new_sched, draw_control=plan)


def draw_control_note(inputs) -> str:
    """One line: what the rule did to the schedule (for ``jaxcave check``/``run``)."""
    plan, spec = inputs.draw_control, inputs.scenario.draw_control
    req, given = plan["requested_t"].sum(), plan["given_t"].sum()
    carried = round(float(plan["carried_t"][-1]), 3) + 0.0  # no float noise
    return (
        f"[draw_control] strategy {spec.strategy!r}: {req:,.0f} t asked by the "
        f"schedule, the rule gives {given:,.0f} t, {carried:,.0f} t carried "
        "after the last period (draw_control_report.csv)"
    )


def _hod_limits(sc, spec, names) -> np.ndarray:
    """The HOD limit of each drawpoint, m (inf: none)."""
    v = spec.hod_limit_m
    if v is None:
        return np.full(len(names), np.inf)
    if not isinstance(v, dict):
        return np.full(len(names), float(v))
    unknown = sorted(set(v) - set(names) - {"default"})
    if unknown:
        raise ScenarioError(
            sc.path,
            f"unknown drawpoint {unknown[0]!r} (expected a name of "
            f"{Path(sc.drawpoints).name} or 'default')",
            field=f"draw_control.hod_limit_m.{unknown[0]}",
        )
    dflt = v.get("default", np.inf)
    return np.asarray([v.get(n, dflt) for n in names], float)
