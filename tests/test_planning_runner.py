"""``[draw_control]`` in scenario files: one-line errors for bad values, and a run
whose schedule asks for more than the limits allow (no limit broken, the excess
carried and reported, nothing lost)."""

import csv
import json

import numpy as np
import pytest

from jaxcave import runner
from jaxcave.runner._draw_column import run_draw_columns


def _with(toml, text):
    toml.write_text(toml.read_text() + "\n[draw_control]\n" + text + "\n")
    return toml


@pytest.mark.parametrize(
    "text,field,problem",
    [
        ('strategy = "fastest"', "draw_control.strategy", "expected one of schedule"),
        ('strategy = "band"', "draw_control.band_m", "required with strategy"),
        ('strategy = "uniform"\nband_m = 2.0', "draw_control.band_m", "only used"),
        ("max_rate_t = -5.0", "draw_control.max_rate_t", "expected a number > 0"),
        ('hod_limit_m = "high"', "draw_control.hod_limit_m", "expected a number"),
        ("band_m = 0.0\nstrategy = 'band'", "draw_control.band_m", "> 0"),
        ("hod_limit = 100.0", "draw_control.hod_limit", "unknown key"),
        (
            "drawbell_volume_m3 = 500.0\nvolume_ratio_thresholds = [50, 10]",
            "draw_control.volume_ratio_thresholds",
            "increasing",
        ),
        (
            "volume_ratio_thresholds = [10, 50]",
            "draw_control.volume_ratio_thresholds",
            "needs draw_control.drawbell_volume_m3",
        ),
        ("isolated_ui = 0", "draw_control.isolated_ui", "> 0"),
        ("swell_factor = 1.3", "draw_control.swell_factor", "[1.08, 1.16]"),
        (
            "hod_limit_m = {DP1 = -2.0}",
            "draw_control.hod_limit_m.DP1",
            "expected a number > 0",
        ),
    ],
)
def test_bad_draw_control_values_are_one_line_errors(quiet_demo, text, field, problem):
    toml = _with(quiet_demo, text)
    with pytest.raises(runner.ScenarioError) as e:
        runner.load_scenario(toml)
    msg = str(e.value)
    assert "\n" not in msg
    assert e.value.field == field and problem in msg and str(toml.name) in msg


def test_draw_control_parsed_with_defaults(quiet_demo):
    sc = runner.load_scenario(_with(quiet_demo, 'strategy = "band"\nband_m = 3'))
    dc = sc.draw_control
    assert dc.strategy == "band" and dc.band_m == 3.0 and dc.hod_limit_m is None
    assert dc.isolated_ui == 1.0
    assert runner.load_scenario(runner.bundled_scenario_path()).draw_control is None


def test_band_plan_is_built_with_the_inputs(quiet_demo):
    toml = _with(quiet_demo, 'strategy = "band"\nband_m = 0.5\nmax_rate_t = 150')
    inp = runner.build_inputs(runner.load_scenario(toml))
    plan = inp.draw_control
    np.testing.assert_array_equal(inp.schedule, plan["given_t"])
    hod = plan["hod_given_m"]
    nb = plan["neighbours"]
    assert np.abs(hod[:, :, None] - hod[:, None, :])[:, nb].max() <= 0.5 + 1e-9
    assert plan["given_t"].max() <= 150.0 + 1e-9
    np.testing.assert_allclose(
        plan["requested_t"].sum(), plan["given_t"].sum() + plan["carried_t"][-1]
    )


def test_hod_limits_per_drawpoint(quiet_demo):
    toml = _with(quiet_demo, "hod_limit_m = {default = 3.0, DP2 = 1.5}")
    inp = runner.build_inputs(runner.load_scenario(toml))
    plan = inp.draw_control
    np.testing.assert_array_equal(plan["hod_limit_m"], [3.0, 1.5, 3.0, 3.0])
    assert plan["hod_given_m"][:, 1].max() <= 1.5 + 1e-12
    assert plan["hod_given_m"].max() <= 3.0 + 1e-12
    bad = quiet_demo.with_name("bad.toml")
    bad.write_text(
        toml.read_text().replace("DP2 = 1.5", "DP9 = 1.5")  # not a drawpoint
    )
    with pytest.raises(runner.ScenarioError) as e:
        runner.build_inputs(runner.load_scenario(bad))
    assert e.value.field == "draw_control.hod_limit_m.DP9"
    assert "unknown drawpoint 'DP9'" in str(e.value)


def test_run_over_the_limits_carries_and_reports_the_excess(quiet_demo, tmp_path):
    # the demo schedule asks 90-180 t per drawpoint and period, 3060 t in all
    toml = _with(
        quiet_demo,
        'strategy = "schedule"\nhod_limit_m = 4.0\nmax_rate_t = 100.0\n'
        "opening_width_m = 4.0",
    )
    out = runner.run(toml, tmp_path / "out", replicates=2, progress=False)
    inp = runner.build_inputs(runner.load_scenario(toml))
    tpm = run_draw_columns(inp).tonnes_per_m
    cell_t = float(np.asarray(inp.block_model.cell_tonnes).max())
    with open(out / "draw_control_report.csv") as f:
        rows = list(csv.DictReader(f))
    names = list(inp.drawpoints.names)
    P, D = inp.schedule.shape
    assert len(rows) == P * D
    keys = ("requested_t", "given_t", "hod_given_m", "drawn_t", "hod_m", "ui", "sui")
    get = {
        k: np.array([float(r[k] or "nan") for r in rows]).reshape(P, D) for k in keys
    }
    # no limit broken by the rule: rate and HOD
    assert get["given_t"].max() <= 100.0 + 1e-9
    assert get["hod_given_m"].max() <= 4.0 + 1e-9
    # the simulator draws whole cells: within half a cell of the rule's tonnes
    cum = np.cumsum(get["drawn_t"], 0)
    assert np.all(cum <= np.cumsum(get["given_t"], 0) + 0.5 * cell_t + 1e-6)
    assert np.all(get["hod_m"][-1] <= 4.0 + 0.5 * cell_t / tpm + 1e-9)
    assert {r["limit"] for r in rows} >= {"rate", "closed"}
    assert {r["hangup_risk"] for r in rows} <= {"low", "high", ""}
    assert np.all(get["sui"][np.isfinite(get["sui"])] >= 0)
    # the excess is carried and reported, nothing lost
    with open(out / "draw_control_periods.csv") as f:
        per = list(csv.DictReader(f))
    carried = np.array([float(r["carried_t"]) for r in per])
    assert carried[-1] > 0
    s = json.loads((out / "draw_control.json").read_text())
    tot = s["totals_t"]
    assert tot["requested"] == pytest.approx(3060.0)
    # the report rounds balances to 1e-6 t (no float noise), so the identities
    # hold to the rounding of the terms: 1e-6 t each
    assert tot["requested"] == pytest.approx(tot["given"] + carried[-1], abs=2e-6)
    assert tot["given"] == pytest.approx(
        tot["drawn_mean"] + tot["owed_by_the_simulator_mean"], abs=2e-6
    )
    assert tot["shortfall_against_schedule_mean"] == pytest.approx(
        tot["requested"] - tot["drawn_mean"], abs=2e-6
    )
    for k, v in tot.items():  # rounded at the report: at most 6 decimals
        assert round(v, 6) == v, k
    # the periods table: the schedule's tonnes, the rule's, the tonnes drawn and
    # the shortfall against the schedule, side by side
    asked = np.array([float(r["requested_t"]) for r in per])
    drawn_p = np.array([float(r["drawn_t"]) for r in per])
    short = np.array([float(r["shortfall_t"]) for r in per])
    np.testing.assert_allclose(asked, get["requested_t"].sum(1), atol=1e-6)
    np.testing.assert_allclose(short, asked - drawn_p, atol=2e-6)
    assert short.sum() > 0  # the limits refuse part of what the schedule asks
    assert sorted(s["tonnes_per_m"]) == sorted(names)
    # Laubscher's Eq. 2.5 on the run, with its inputs (or why not)
    lb = s["dilution_entry_pct"]["laubscher_eq_2_5"]
    assert lb["H_dc_m"] > 0 and lb["swell_factor"] == 1.12
    assert "de_pct" in lb or lb["note"].startswith("not computed")
    if "de_pct" in lb:
        assert 0 < lb["de_pct"] <= 100 and 0 < lb["dcf"] <= 1
    # the drawpoint report's scheduled tonnes are the rule's
    with open(out / "drawpoint_report.csv") as f:
        dr = list(csv.DictReader(f))
    sched = np.array([float(r["scheduled_t"]) for r in dr]).reshape(P, D)
    np.testing.assert_allclose(sched, get["given_t"])
    req = np.array([float(r["requested_t"]) for r in dr]).reshape(P, D)
    np.testing.assert_allclose(req, get["requested_t"])
    summary = json.loads((out / "summary.json").read_text())
    assert "draw_control.json" in summary["files"]
    assert any(n.startswith("[draw_control] strategy") for n in summary["notes"])
