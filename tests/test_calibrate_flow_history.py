"""``jaxcave calibrate flow --history``: (n, m) fitted to a drawpoint dilution history
made by the model with known (n, m), on a small mine of two materials (ore, and a
finer waste beside and above it: m only matters where d50 differs).

Independent references: (1) the Jacobian of the fit is the score-function estimate
of ``flow.expected_grad``, column by column: with the same keys the two give the
same numbers (to rounding); (2) with one d50 everywhere Eq. 4's d50 factor is a
constant, so ``d/dm log p = 0`` exactly and m must come out "not identified" (the
evidence is exactly 0, not small); (3) the slow tests recover the known parameters
within two of their reported standard errors (a 95 % statement)."""

import json

import jax
import numpy as np
import pytest

from jaxcave import _cli, flow, runner
from jaxcave.flow import _history_fit as H

BACKEND = "native" if flow.native_available() else "jax"
#: 10 x 5 x 8 cells of 1 m: waste in the two outer x-slices and the top two levels
SHAPE = (10, 5, 8)


def _materials():
    mat = np.zeros(SHAPE, int)
    mat[:2], mat[-2:], mat[:, :, 6:] = 1, 1, 1
    return mat


def _mine(waste_d50=0.1):
    mat = _materials()
    bm = flow.BlockModel(mat, 2000.0, np.where(mat == 1, waste_d50, 0.4), cell_size=1)
    dps = flow.Drawpoints(["a", "b"], [(3, 2, 0), (6, 2, 0)])
    return bm, dps, np.full((8, 2), 15.0)


def _truth(bm, dps, sched, n, m, seed=99):
    p = flow.FlowParams(n, m, 1, order="sweep")
    _, v = H.predict_history(
        bm, dps, sched, p, keys=jax.random.split(jax.random.key(seed), 1),
        diluent=1, backend=BACKEND,
    )  # fmt: skip
    return {"dilution_pct": v[0, :, :, 0]}


def test_jacobian_is_expected_grad_column_by_column():
    bm, dps, sched = _mine()
    keys = jax.random.split(jax.random.key(3), 8)
    params = flow.with_score(flow.FlowParams(3.0, 0.3, 1, order="sweep"))

    def stat(h):
        return H.history_statistics(h, diluent=1)[1]

    S, sc = H._ensemble(bm, dps, sched, params, keys, BACKEND, stat)
    S = S.reshape(8, -1)
    mu, J, Jse, *_ = H._moments(S, sc, S.mean(0))
    for k in (5, 11):  # (period 2, dp b) and (period 5, dp b)
        p, d = divmod(k, 2)

        def loss(st, h, p=p, d=d):
            return H.history_statistics(h, diluent=1)[1][p, d, 0]

        mean, g, se = flow.expected_grad(
            loss, params, keys, bm, dps, sched, backend=BACKEND
        )
        # the same trajectories (same keys, kernel and order): equal to rounding
        np.testing.assert_allclose(float(mean), mu[k], rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose([g.n, g.m], J[k], rtol=1e-9, atol=1e-9)
        np.testing.assert_allclose([se.n, se.m], Jse[k], rtol=1e-9, atol=1e-9)
    assert np.abs(J[:, 1]).max() > 0  # the d50 contrast: m moves the dilution


def test_one_d50_everywhere_m_is_not_identified():
    """Reference (2): the d/dm score is 0 for every choice, so the evidence for m
    is exactly 0 and m is held; the report says so."""
    bm, dps, sched = _mine(waste_d50=0.4)
    obs = _truth(bm, dps, sched, 4.0, 0.0)
    f = H.fit_history(
        bm, dps, sched[:5], obs, keys=jax.random.split(jax.random.key(1), 8),
        diluent=1, n0=3.0, m0=0.25, steps=1, backend=BACKEND, order="sweep",
    )  # fmt: skip
    assert f.evidence["m"] == (0.0, 3.29, "score identically 0")
    assert not f.identified["m"]
    assert f.m == 0.25 and np.isnan(f.m_se)
    assert f.entries == 10  # 5 periods x 2 drawpoints, all measured


def test_grade_statistic_is_the_complement_of_dilution():
    """Ore at grade 1, waste at 0: the tonnage-weighted grade of what a drawpoint
    drew is exactly 1 - dilution / 100 (a second route to the same tonnes)."""
    bm0, dps, sched = _mine()
    mat = _materials()
    bm = flow.BlockModel(
        mat, 2000.0, np.where(mat == 1, 0.1, 0.4), cell_size=1,
        attributes={"CU": np.where(mat == 1, 0.0, 1.0)},
    )  # fmt: skip
    _, v = H.predict_history(
        bm, dps, sched, flow.FlowParams(4.0, 0.5, 1, order="sweep"),
        keys=jax.random.split(jax.random.key(4), 3), diluent=1,
        grades={"CU": (0, None)}, backend=BACKEND,
    )  # fmt: skip
    assert v.shape == (3, 8, 2, 2) and np.isfinite(v).all()
    np.testing.assert_allclose(v[..., 1], 1.0 - v[..., 0] / 100.0, atol=1e-12)
    assert v[..., 0].max() > 0  # the draw reached the waste


def test_fit_arguments_are_checked():
    bm, dps, sched = _mine()
    obs = _truth(bm, dps, sched, 4.0, 0.0)
    keys = jax.random.split(jax.random.key(1), 4)
    with pytest.raises(ValueError, match="fit="):
        H.fit_history(bm, dps, sched, obs, keys=keys, diluent=1, fit=("k",))
    with pytest.raises(ValueError, match="no such statistic"):
        H.fit_history(bm, dps, sched, {"CU": obs["dilution_pct"]}, keys=keys,
                      diluent=1)  # fmt: skip


def _scenario(folder, n=4.0, m=0.5, seed=99):
    """The mine of :func:`_mine` as a scenario, and the history of one run at
    (n, m) written as a mine would (drawpoint, period, tonnes, dilution %)."""
    folder.mkdir(parents=True, exist_ok=True)
    mat = _materials()
    rows = ["Easting,Northing,Elevation,Density_kg_m3,Rock,D50_M,CU_PCT"]
    for (i, j, k), v in np.ndenumerate(mat):
        rock, d50, cu = ("waste", 0.1, 0.0) if v else ("ore", 0.4, 1.0)
        rows.append(f"{i + 0.5},{j + 0.5},{k + 0.5},2000,{rock},{d50},{cu}")
    (folder / "blocks.csv").write_text("\n".join(rows) + "\n")
    (folder / "drawpoints.csv").write_text(
        "DPName,Easting,Northing,Elevation\na,3.5,2.5,0.5\nb,6.5,2.5,0.5\n"
    )
    (folder / "schedule.csv").write_text(
        "period,drawpoint,tonnes\n"
        + "".join(f"{p},{d},15\n" for p in range(1, 9) for d in "ab")
    )
    toml = folder / "mine.toml"
    toml.write_text(
        '[inputs]\nblock_model = "blocks.csv"\ndrawpoints = "drawpoints.csv"\n'
        'schedule = "schedule.csv"\n[block_model]\nmaterial = "Rock"\n'
        'd50 = "D50_M"\n[flow]\nn = 3.0\nm = 0.2\norder = "sweep"\n'
        '[dilution]\ndiluent = ["waste"]\n'
    )
    inp = runner.build_inputs(runner.load_scenario(toml))
    obs = _truth(inp.block_model, inp.drawpoints, inp.schedule, n, m, seed)
    # the grade of the same tonnes (ore 1, waste 0), sampled at drawpoint a only
    lines = ["drawpoint,period,tonnes,dilution_pct,CU_PCT"]
    for p in range(8):
        for d, name in enumerate("ab"):
            dil = float(obs["dilution_pct"][p, d])
            cu = repr(1.0 - dil / 100.0) if name == "a" else ""
            lines.append(f"{name},{p + 1},15,{dil!r},{cu}")
    (folder / "history.csv").write_text("\n".join(lines) + "\n")
    return toml


def test_cli_writes_fit_and_predict_rows_with_units(tmp_path, capsys):
    """A real (tiny: R = 4, one step, thresholds 1 and 2) run through the CLI: the
    table's rows are the fitted periods (fit) and the last two (predict), units in
    the headers, a convergence line, a parameter line for each of n and m, the
    threshold of smaller misfit kept."""
    toml = _scenario(tmp_path / "mine")
    out = tmp_path / "out"
    rc = _cli.main(
        ["calibrate", "flow", str(toml), "--history", str(toml.parent / "history.csv"),
         "--holdout-periods", "2", "--replicates", "4", "--steps", "1",
         "--thresholds", "1,2", "--out", str(out)]
    )  # fmt: skip
    assert rc == 0
    got = capsys.readouterr()
    printed = got.out
    assert "entries fitted (periods 1-6)" in printed
    assert ("converged" in printed) and ("dilution_pct (%)" in printed)
    for p in ("n", "m"):
        assert any(line.startswith((f"{p} = ", f"{p}: not identified"))
                   for line in printed.splitlines())  # fmt: skip
    # one warning line per kind: not converged, and the parameters not identified
    warn = [w for w in got.err.splitlines() if "warning" in w]
    assert len(warn) == ("NOT converged" in printed) + ("not identified" in printed)
    csv = (out / "flow_calibration.csv").read_text().splitlines()
    assert csv[0] == (
        "part,period,drawpoint,statistic,unit,observed,predicted_mean,"
        "predicted_sd,predicted_p10,predicted_p90"
    )
    rows = [r.split(",") for r in csv[1:]]
    # dilution at both drawpoints, then the grade at a: fitted periods, held out
    assert [(r[0], r[3], r[4]) for r in rows] == (
        [("fit", "dilution_pct", "%")] * 12 + [("predict", "dilution_pct", "%")] * 4
        + [("fit", "CU_PCT", "block model")] * 6
        + [("predict", "CU_PCT", "block model")] * 2
    )  # fmt: skip
    assert {r[2] for r in rows if r[3] == "CU_PCT"} == {"a"}
    s = json.loads((out / "flow_calibration.json").read_text())
    assert s["held_out_periods"] == 2 and s["fit_periods"] == 6
    assert s["replicates"] == 4 and len(s["steps"]) >= 2
    # the threshold searched: both fitted, the one of smaller misfit kept
    by = s["by_threshold"]
    assert set(by) == {"1", "2"} and {st["threshold"] for st in s["steps"]} == {1, 2}
    assert s["threshold"] == int(min(by, key=lambda k: by[k]["misfit"]))
    assert s["misfit"] == by[str(s["threshold"])]["misfit"]


@pytest.mark.parametrize(
    ("args", "msg"),
    [
        (["--markers", "m.csv"], "give --history, or --markers"),
        (["--holdout-periods", "8"], "holdout_periods=8"),
        (["--fit", "n,q"], None),
    ],
)
def test_cli_bad_arguments(tmp_path, capsys, args, msg):
    toml = _scenario(tmp_path / "mine")
    argv = ["calibrate", "flow", str(toml), "--history",
            str(toml.parent / "history.csv"), "--out", str(tmp_path / "o"),
            *args]  # fmt: skip
    if msg is None:  # argparse's own refusal
        with pytest.raises(SystemExit) as e:
            _cli.main(argv)
        assert e.value.code == 2
        return
    assert _cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert msg in err and "\n" not in err


def test_cli_bad_history_is_one_line(tmp_path, capsys):
    toml = _scenario(tmp_path / "mine")
    bad = toml.parent / "bad.csv"
    bad.write_text("drawpoint,period,tonnes,dilution_pct\na,1,15,3\nz,2,15,4\n")
    rc = _cli.main(["calibrate", "flow", str(toml), "--history", str(bad),
                    "--out", str(tmp_path / "o")])  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("jaxcave: ") and "bad.csv:3: column 'drawpoint'" in err
    assert "'z'" in err and "\n" not in err


def _top_mine(waste_d50):
    """9 x 5 x 12 cells of 1 m, ore under waste from level 8 (the draw reaches it
    within the first periods), two drawpoints, nine periods of 30 t."""
    mat = np.zeros((9, 5, 12), int)
    mat[:, :, 8:] = 1
    bm = flow.BlockModel(mat, 2000.0, np.where(mat == 1, waste_d50, 0.4), cell_size=1)
    dps = flow.Drawpoints(["a", "b"], [(2, 2, 0), (6, 2, 0)])
    return bm, dps, np.full((9, 2), 30.0)


def _fit_and_predict(waste_d50, m_true, m0, R=4096):
    bm, dps, sched = _top_mine(waste_d50)
    obs = _truth(bm, dps, sched, 4.0, m_true)
    f = H.fit_history(
        bm, dps, sched[:6], obs, keys=jax.random.split(jax.random.key(1), R),
        diluent=1, n0=3.0, m0=m0, steps=8, backend=BACKEND, order="sweep",
    )  # fmt: skip
    # the three held-out periods predicted at the fit with fresh keys: their
    # observed mean dilution inside the 1-99 % range of the predicted one
    _, S = H.predict_history(
        bm, dps, sched, flow.FlowParams(f.n, f.m, f.threshold, order="sweep"),
        keys=jax.random.split(jax.random.key(2), 256), diluent=1, backend=BACKEND,
    )  # fmt: skip
    late = np.nanmean(S[:, 6:, :, 0], axis=(1, 2))
    lo, hi = np.percentile(late, [1, 99])
    assert lo <= np.mean(obs["dilution_pct"][6:]) <= hi, (lo, hi)
    return f


@pytest.mark.slow  # about 30 s alone on 2 cores
def test_one_d50_recovers_n_and_reports_m_not_identified():
    """Two materials of one d50 (waste differs only by label): n = 4 recovered
    within two of its standard errors, an informative SE; m not identified (its
    score is 0). Seen 2026-12-24 (native kernel, R = 4096): n = 3.335 +- 0.862,
    evidence for n z = 7.10 > 3.29, converged."""
    f = _fit_and_predict(0.4, 0.0, 0.0)
    assert f.identified["n"] and f.converged, f
    assert 0 < f.n_se < 1.5 and abs(f.n - 4.0) < 2 * f.n_se, (f.n, f.n_se)
    assert not f.identified["m"] and f.evidence["m"][2] == "score identically 0"


@pytest.mark.slow  # about 30 s alone on 2 cores
def test_d50_contrast_recovers_m():
    """Waste four times finer than the ore, (n, m) = (4, 0.5): m, which the
    dilution sees strongly through fines migration, within two of its standard
    errors of 0.5. n is weak beside it: seen 2026-12-24 (native, R = 4096) m =
    0.599 +- 0.087 and n not identified (z of the standardised sum 2.07 <= 3.29,
    held at 1.385 where an early noisy step had taken it). The test holds the
    report to its word: if n is reported identified it must be within 2 SE."""
    f = _fit_and_predict(0.1, 0.5, 0.2)
    assert f.identified["m"] and f.converged, f
    assert 0 < f.m_se < 0.3 and abs(f.m - 0.5) < 2 * f.m_se, (f.m, f.m_se)
    if f.identified["n"]:
        assert abs(f.n - 4.0) < 2 * f.n_se, (f.n, f.n_se)
    else:
        assert np.isnan(f.n_se) and f.evidence["n"][0] <= f.evidence["n"][1]


@pytest.mark.slow  # about 15 s alone on 2 cores
def test_m_standard_error_matches_the_spread_over_histories():
    """The reported SE against an independent measure of the estimate's error: 12
    histories of the same mine at (n, m) = (4, 0.5) (seeds 100-111), m fitted
    with n held at 4 (R = 512). The standard deviation of the 12 estimates must be
    within 0.6-1.6 times the mean reported SE (a sample sd of 12 has a relative
    standard error near 21 %: the band is about 2.5 of them), and their mean within
    three standard errors of the mean of 0.5. Seen 2026-12-24 (native): sd 0.0996,
    mean SE 0.1025, mean 0.473, 10 of 12 within 2 SE."""
    bm, dps, sched = _top_mine(0.1)
    est, se = [], []
    for seed in range(100, 112):
        obs = _truth(bm, dps, sched, 4.0, 0.5, seed=seed)
        f = H.fit_history(
            bm, dps, sched[:6], obs, keys=jax.random.split(jax.random.key(1), 512),
            diluent=1, n0=4.0, m0=0.3, fit=("m",), steps=8, backend=BACKEND,
            order="sweep",
        )  # fmt: skip
        assert f.identified["m"] and not f.identified["n"], f
        est.append(f.m)
        se.append(f.m_se)
    est, se = np.array(est), np.array(se)
    ratio = est.std(ddof=1) / se.mean()
    assert 0.6 < ratio < 1.6, (ratio, est, se)
    assert abs(est.mean() - 0.5) < 3 * se.mean() / np.sqrt(12), est
