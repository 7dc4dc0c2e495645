"""``jaxcave calibrate flow``: n fitted to a synthetic marker trial made by the model
with a known n (= 4), held-out markers predicted."""

import json

import jax
import numpy as np
import pytest

from jaxcave import _cli, flow, runner
from jaxcave.runner._calibrate_flow import calibrate_flow_markers

N_TRUE = 4.0


def _trial(folder, nx=9, ny=5, nz=12, seed=100, periods=3, tonnes=40):
    """A 1 m grid (ore under one waste layer), two drawpoints, six periods, a
    marker in every cell above the drawpoint level; the recoveries of one run at
    n = 4."""
    folder.mkdir(parents=True, exist_ok=True)
    rows = ["Easting,Northing,Elevation,Density_kg_m3,Rock,CU_PCT"]
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                rock = "waste" if k == nz - 1 else "ore"
                rows.append(f"{i + 0.5},{j + 0.5},{k + 0.5},2000,{rock},1.0")
    (folder / "blocks.csv").write_text("\n".join(rows) + "\n")
    (folder / "drawpoints.csv").write_text(
        "DPName,Easting,Northing,Elevation\na,2.5,2.5,0.5\nb,6.5,2.5,0.5\n"
    )
    (folder / "schedule.csv").write_text(
        "period,drawpoint,tonnes\n"
        + "".join(f"{p},{d},{tonnes}\n" for p in range(1, periods + 1) for d in "ab")
    )
    toml = folder / "trial.toml"
    toml.write_text(
        '[inputs]\nblock_model = "blocks.csv"\ndrawpoints = "drawpoints.csv"\n'
        'schedule = "schedule.csv"\n[block_model]\nmaterial = "Rock"\nd50 = 0.3\n'
        '[flow]\nn = 2.0\nm = 0.0\norder = "sweep"\n[dilution]\ndiluent = ["waste"]\n'
    )
    inp = runner.build_inputs(runner.load_scenario(toml))
    truth, _ = flow.simulate(
        inp.block_model,
        inp.drawpoints,
        inp.schedule,
        flow.FlowParams(N_TRUE, 0.0, 1, order="sweep", score=False),
        key=jax.random.key(seed),
        progress=False,
    )
    cells = [(i, j, k) for i in range(nx) for j in range(ny) for k in range(1, nz)]
    cid = np.array([(i * ny + j) * nz + k for i, j, k in cells])
    obs = flow.synthetic_recoveries(truth, cid)
    m = ["id,Easting,Northing,Elevation"]
    r = ["id,drawpoint,tonnes"]
    for q, (i, j, k) in enumerate(cells):
        m.append(f"M{q},{i + 0.5},{j + 0.5},{k + 0.5}")
        if obs.recovered[q]:
            r.append(f"M{q},{'ab'[int(obs.drawpoint[q])]},{float(obs.tonnes[q])!r}")
    (folder / "markers.csv").write_text("\n".join(m) + "\n")
    (folder / "recoveries.csv").write_text("\n".join(r) + "\n")
    assert 0.05 < obs.recovered.mean() < 0.9
    return toml


def _check_parts(cal):
    """The held-out split and the prediction bands are what they say."""
    assert cal.held_out == round(0.25 * 495) and cal.fitted == 495 - cal.held_out
    for part in ("fit", "predict"):
        for q in ("recovered_fraction", "lateral_reach_cells"):
            b = cal.parts[part][q]
            assert b["p10"] <= b["mean"] <= b["p90"] and b["sd"] > 0
    # the fitted markers at the fit: the observed statistic within the ensemble's
    # spread (the fit matched it)
    b = cal.parts["fit"]["lateral_reach_cells"]
    assert abs(b["observed"] - b["mean"]) < 3 * b["sd"]
    text = cal.report()
    assert "predict" in text and "lateral_reach_cells" in text


@pytest.mark.slow
def test_recovers_the_known_n_within_its_standard_error(tmp_path):
    """R = 128 from n = 3 on the light draw (as notebooks/calibrate_flow.ipynb): n
    within two of its standard errors of n = 4 (a 95 % statement), an informative
    SE, the held-out quarter predicted. (On the heavy draw of
    tests/test_flow_marker_fit.py, 6 x 60 t, R = 64 from n = 2, this trial's
    fitted three quarters gave n = 2.28 +- 0.36 on 2026-12-22: the SE of
    fit_recoveries, from a weighted mean of noisy slopes, was too small there.)"""
    toml = _trial(tmp_path / "trial")
    cal = calibrate_flow_markers(
        toml, toml.parent / "markers.csv", toml.parent / "recoveries.csv",
        holdout=0.25, replicates=128, n0=3.0, steps=6,
    )  # fmt: skip
    assert cal.identified, cal.report()
    assert np.isfinite(cal.n_se) and 0 < cal.n_se < 1.5
    assert abs(cal.n - N_TRUE) < 2 * cal.n_se, (cal.n, cal.n_se)
    _check_parts(cal)


def test_small_fit_reports_what_it_found(tmp_path):
    """Default-set version (R = 16, two steps from n = 3, a light draw): too small
    to pin n down, so the test checks that the report says what it found: a
    finite SE with identified = converged, or "not identified"; the first step
    moves n towards 4 (E[S] falls with n, the trial's S is below E[S] at 3)."""
    toml = _trial(tmp_path / "trial")
    said = []
    cal = calibrate_flow_markers(
        toml, toml.parent / "markers.csv", toml.parent / "recoveries.csv",
        holdout=0.25, replicates=16, n0=3.0, steps=2, progress=said.append,
    )  # fmt: skip
    assert said[0].startswith("fitting n at threshold 1 (371 markers, R = 16)")
    assert cal.steps[0][1] == 3.0 and len(cal.steps) <= 3
    thr, n, S, g, se = cal.steps[0]
    s_obs = cal.parts["fit"]["lateral_reach_cells"]["observed"]
    if g < 0 and len(cal.steps) > 1:  # a Newton step was taken: towards S_obs
        assert (cal.steps[1][1] - n) * (s_obs - S) / g >= 0
    assert cal.identified == (cal.converged and np.isfinite(cal.n_se))
    assert ("not identified" in cal.report()) == (not cal.identified)
    _check_parts(cal)


def test_cli_writes_the_report(tmp_path, capsys, monkeypatch):
    """The CLI only parses and calls: its files and its printed report (the fit
    itself is stubbed by a recorded result)."""
    import jaxcave.runner._calibrate_flow as C

    toml = _trial(tmp_path / "trial")
    seen = {}

    def fake(scenario, markers, recoveries, **kw):
        seen.update(kw, scenario=scenario)
        return C.FlowCalibration(
            4.1, 0.3, 0.0, 1, True, True, ((1, 2.0, 1.5, -0.4, 0.05),),
            {1: (4.1, 0.3, 0.2)}, 10, 8, 2,
            {p: {"markers": 2, "recovered_fraction": dict.fromkeys(
                ("observed", "mean", "sd", "p10", "p90"), 0.5),
                "lateral_reach_cells": dict.fromkeys(
                ("observed", "mean", "sd", "p10", "p90"), 1.0)}
             for p in ("fit", "predict")},
            16,
        )  # fmt: skip

    monkeypatch.setattr(C, "calibrate_flow_markers", fake)
    out = tmp_path / "out"
    rc = _cli.main(
        ["calibrate", "flow", str(toml), "--markers", str(toml.parent / "markers.csv"),
         "--recoveries", str(toml.parent / "recoveries.csv"), "--holdout", "0.2",
         "--replicates", "16", "--thresholds", "1,2", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    assert seen["holdout"] == 0.2 and seen["thresholds"] == (1, 2)
    printed = capsys.readouterr().out
    assert "n = 4.100 +- 0.300" in printed and "predict" in printed
    s = json.loads((out / "flow_calibration.json").read_text())
    assert s["n"] == 4.1 and s["held_out"] == 2
    text = (out / "flow_calibration.csv").read_text().splitlines()
    assert text[0].startswith("part,markers,quantity,unit,observed")
    assert len(text) == 5


@pytest.mark.parametrize("holdout", [-0.1, 1.0])
def test_bad_holdout(tmp_path, holdout):
    with pytest.raises(ValueError, match="holdout"):
        calibrate_flow_markers("x", "y", "z", holdout=holdout)
