"""The ``jaxcave`` command line: help at every level, the bundled scenario end to end
(outputs re-read and checked for conservation against the input files and an
independent simulator run), and the broken-scenario corpus (exit 2, one line, no
complete-looking output)."""

import csv
import dataclasses
import hashlib
import json
import shutil

import jax
import numpy as np
import pytest

from jaxcave import _cli, flow, io, runner

BUNDLED = runner.bundled_scenario_path().parent
# cell tonnes of the bundled model: SolidsDen 2.7 (ore) and 2.5 (waste) t/m^3 times
# 8 m^3 (2 m cells), read from the README's generation rule, not from the code
CELL_T = {"ore": 21.6, "waste": 20.0}


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _f(cell):
    return float("nan") if cell == "" else float(cell)


def _scheduled(path):
    """Tonnes per drawpoint in the bundled long-form schedule, read with csv."""
    tot = {}
    for row in _read(path):
        tot[row["drawpoint"]] = tot.get(row["drawpoint"], 0.0) + float(row["tonnes"])
    return tot


@pytest.mark.parametrize(
    "argv",
    [
        [],
        ["run"],
        ["demo"],
        ["check"],
        ["init"],
        ["datasets"],
        ["calibrate"],
        ["calibrate", "stress"],
        ["calibrate", "bccm"],
        ["calibrate", "travel"],
    ],
)
def test_help_at_every_level(argv, capsys):
    with pytest.raises(SystemExit) as e:
        _cli.main([*argv, "--help"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"usage: jaxcave {' '.join(argv)}".rstrip())
    # every level says what it does, beyond the usage line
    assert len(out.splitlines()) > 4
    if argv in (["run"], ["demo"]):
        assert "--replicates" in out and "--seed" in out and "drawpoint_report" in out


def _demo(tmp, *extra):
    out = tmp / "demo"
    assert _cli.main(["demo", "--out", str(out), "--no-progress", *extra]) == 0
    return out


@pytest.fixture(scope="module")
def ensemble_run(tmp_path_factory):
    return _demo(tmp_path_factory.mktemp("ens"), "--replicates", "3", "--seed", "5")


@pytest.fixture(scope="module")
def single_run(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("single")
    assert _cli.main(["init", str(tmp / "sc")]) == 0
    out = tmp / "out"
    argv = ["run", str(tmp / "sc" / "demo.toml"), "--out", str(out), "--no-progress"]
    assert _cli.main([*argv, "--replicates", "1", "--seed", "7"]) == 0
    return tmp / "sc", out


def _check_conservation(rows, scheduled):
    drawn = {}
    for r in rows:
        t = float(r["tonnes"])
        parts = {m: float(r[f"t_{m}"]) for m in CELL_T}
        # tonnes per material add up to the tonnes drawn
        assert sum(parts.values()) == pytest.approx(t, rel=1e-12, abs=1e-9)
        # whole cells were drawn: each material's tonnes is a multiple of its cell
        for m, v in parts.items():
            assert v / CELL_T[m] == pytest.approx(round(v / CELL_T[m]), abs=1e-9)
        if t > 0:
            assert float(r["dilution_pct"]) == pytest.approx(
                100 * parts["waste"] / t, rel=1e-12
            )
        drawn.setdefault(r["drawpoint"], []).append((t, float(r["owed_t"])))
    for dp, seq in drawn.items():
        # drawn + still owed (the remainder below half a cell) = scheduled
        total = sum(t for t, _ in seq) + seq[-1][1]
        assert total == pytest.approx(scheduled[dp], rel=1e-12)
        assert abs(seq[-1][1]) <= 0.5 * max(CELL_T.values()) + 1e-9


def test_single_run_outputs_conserve_tonnes_and_match_an_independent_run(single_run):
    sc_dir, out = single_run
    rows = _read(out / runner.REPORT)
    assert "replicate" not in rows[0]
    assert {"period", "drawpoint", "days", "tonnes", "dilution_pct", "d50_m",
            "CU_PCT", "cum_tonnes", "exhausted"} <= set(rows[0])  # fmt: skip
    _check_conservation(rows, _scheduled(sc_dir / "schedule.csv"))

    # the simulator, run here directly with the documented key, extracts exactly
    # the tonnes the report lists (its extraction log, a separate accounting)
    jax.config.update("jax_enable_x64", True)
    inputs = runner.build_inputs(runner.load_scenario(sc_dir / "demo.toml"))
    st, _ = flow.simulate(
        inputs.block_model, inputs.drawpoints, inputs.schedule, inputs.params,
        key=jax.random.key(7), progress=False,
    )  # fmt: skip
    log = flow.extraction_log(st)
    for d, name in enumerate(inputs.drawpoints.names):
        rep = sum(float(r["tonnes"]) for r in rows if r["drawpoint"] == name)
        sim = float(log["tonnes"][log["drawpoint"] == d].sum())
        assert rep == pytest.approx(sim, rel=1e-12)
    total = sum(float(r["tonnes"]) for r in rows)
    assert total == pytest.approx(float(log["tonnes"].sum()), rel=1e-12)


def test_summary_hashes_files_and_fields(single_run):
    sc_dir, out = single_run
    s = json.loads((out / runner.SUMMARY).read_text())
    assert s["complete"] is True and s["replicates"] == 1 and s["seed"] == 7
    assert s["parameters"] == {
        "n": 4.0,
        "m": 0.4,
        "threshold": 1,
        "order": "sequential",
    }
    for role, fname in [("scenario", "demo.toml"), ("block_model", "blocks.csv"),
                        ("schedule", "schedule.csv")]:  # fmt: skip
        digest = hashlib.sha256((sc_dir / fname).read_bytes()).hexdigest()
        assert s["inputs"][role]["sha256"] == digest
    for f in s["files"]:
        assert (out / f).is_file()
    for png in (out / "figures").glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert {p.name for p in (out / "figures").glob("*.png")} == {
        "drawpoint_layout.png", "material.png", "marker_origin.png", "zones.png",
        "dilution.png", "grade_tonnage.png", "drawn_vs_scheduled.png",
        "hod_map.png", "dilution_entry_map.png", "recovery.png",
    }  # fmt: skip
    # the 3D fields: the initial material is the block model's code column
    bm = io.read_block_model_csv(sc_dir / "blocks.csv")
    v = io.read_vti(out / "fields" / "blocks.vti")
    assert v["shape"] == bm.shape and v["origin_m"] == pytest.approx(bm.origin_m)
    np.testing.assert_array_equal(v["cell_data"]["material"], bm.attributes["Rock"])
    iez = v["cell_data"]["extraction_zone"]
    assert set(np.unique(iez)) <= {0.0, 1.0}
    # every extracted block is also in the movement zone
    assert np.all(v["cell_data"]["movement_zone"][iez > 0] == 1)
    # blocks extracted = cells drawn (tonnes / cell tonnes, from the report)
    rows = _read(out / runner.REPORT)
    cells = sum(float(r[f"t_{m}"]) / CELL_T[m] for r in rows for m in CELL_T)
    assert int(iez.sum()) == round(cells)
    # the netCDF copy holds the same fields (an independent writer and reader)
    nc = io.read_netcdf(out / "fields" / "blocks.nc")
    assert nc["shape"] == v["shape"] and nc["origin_m"] == pytest.approx(v["origin_m"])
    assert set(nc["cell_data"]) == set(v["cell_data"])
    for name, a in v["cell_data"].items():
        b = nc["cell_data"][name]
        np.testing.assert_array_equal(b.astype(a.dtype) if b.dtype == bool else b, a)
    assert nc["units"]["d50_m"] == "m"


def test_ensemble_report_is_the_statistics_of_the_replicates(ensemble_run):
    reps = _read(ensemble_run / runner.REPLICATE_REPORT)
    ens = _read(ensemble_run / runner.REPORT)
    sched = _scheduled(BUNDLED / "schedule.csv")
    for r in range(3):
        _check_conservation([x for x in reps if x["replicate"] == str(r)], sched)
    assert len(reps) == 3 * len(ens)
    for row in ens:
        vals = [
            _f(x["cum_dilution_pct"])
            for x in reps
            if (x["period"], x["drawpoint"]) == (row["period"], row["drawpoint"])
        ]
        assert len(vals) == 3
        assert _f(row["cum_dilution_pct_mean"]) == pytest.approx(np.mean(vals))
        for q in (10, 50, 90):
            assert _f(row[f"cum_dilution_pct_p{q}"]) == pytest.approx(
                np.percentile(vals, q)
            )
    s = json.loads((ensemble_run / runner.SUMMARY).read_text())
    assert s["replicates"] == 3 and s["key"].endswith("split into 3")
    # replicates differ (the stochastic rule), so the bands are not degenerate
    assert len({x["cum_dilution_pct"] for x in reps if x["period"] == "6"}) > 1


def test_rerun_into_own_output_replaces_it_and_failed_run_keeps_old(
    single_run, tmp_path, monkeypatch
):
    sc_dir, out = single_run
    target = tmp_path / "out"
    shutil.copytree(out, target)
    before = (target / runner.SUMMARY).read_text()

    def boom(*a, **k):
        raise RuntimeError("disk full (simulated)")

    monkeypatch.setattr("jaxcave.runner._figures.write_figures", boom)
    with pytest.raises(RuntimeError, match="simulated"):
        runner.run(sc_dir / "demo.toml", target, replicates=1, progress=False)
    # the earlier complete run is untouched and no partial folder is left
    assert (target / runner.SUMMARY).read_text() == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


def test_coupling_table_is_validated_not_ignored(single_run, tmp_path, capsys):
    # [coupling] now drives jaxcave.coupled (tests/test_runner_coupled.py); a
    # fragmentation that is not a table is refused before anything runs
    sc_dir, _ = single_run
    sc = tmp_path / "sc"
    shutil.copytree(sc_dir, sc)
    with open(sc / "demo.toml", "a") as f:
        f.write('\n[coupling]\nstress = true\nfragmentation = "bccm"\n')
    out = tmp_path / "out"
    argv = ["run", str(sc / "demo.toml"), "--out", str(out), "--no-progress"]
    assert _cli.main([*argv, "--replicates", "1"]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1
    assert "coupling.fragmentation" in err and "'bccm'" in err
    assert not out.exists()


# ----------------------------------------------------------- broken scenarios


def _corpus_copy(tmp_path, edits):
    sc = tmp_path / "sc"
    shutil.copytree(BUNDLED, sc)
    for name, (old, new) in edits.items():
        text = (sc / name).read_text()
        assert old in text, (name, old)
        (sc / name).write_text(text.replace(old, new, 1))
    return sc / "demo.toml"


BROKEN = {
    "missing key": (
        {"demo.toml": ("n = 4.0 ", "# n ")},
        ["demo.toml", "flow.n", "missing"],
    ),
    "missing table": (
        {"demo.toml": ('[dilution]\ndiluent = ["waste"]', "")},
        ["demo.toml", "'dilution'", "missing table"],
    ),
    "unknown key": (
        {"demo.toml": ("threshold = 1", "treshold = 1")},
        ["demo.toml", "flow.treshold", "unknown key"],
    ),
    "text number": ({"demo.toml": ("n = 4.0", 'n = "four"')}, ["flow.n", "'four'"]),
    "negative n": ({"demo.toml": ("n = 4.0", "n = -1")}, ["flow.n", "-1", ">= 0"]),
    "zero replicates": (
        {"demo.toml": ("replicates = 4", "replicates = 0")},
        ["run.replicates", "0"],
    ),
    "toml syntax": ({"demo.toml": ("n = 4.0", "n = = 4")}, ["demo.toml", "TOML"]),
    "bad path": (
        {"demo.toml": ('"blocks.csv"', '"nope/blocks.csv"')},
        ["inputs.block_model", "nope/blocks.csv", "not found"],
    ),
    "path is a folder": (
        {"demo.toml": ('"schedule.csv"', '"."')},
        ["inputs.schedule", "directory"],
    ),
    "unknown drawpoint": (
        {"schedule.csv": ("1,DP4,90.0,30", "1,DP9,90.0,30")},
        ["schedule.csv:", "DP9", "unknown drawpoint"],
    ),
    "negative tonnes": (
        {"schedule.csv": ("2,DP2,180.0,30", "2,DP2,-180.0,30")},
        ["schedule.csv:", "-180", "tonnes"],
    ),
    "text tonnes": (
        {"schedule.csv": ("2,DP2,180.0,30", "2,DP2,lots,30")},
        ["schedule.csv:", "'lots'"],
    ),
    "unknown diluent": (
        {"demo.toml": ('diluent = ["waste"]', 'diluent = ["wast"]')},
        ["demo.toml", "dilution.diluent", "'wast'", "ore, waste"],
    ),
    "unknown material column": (
        {"demo.toml": ('material = "Rock"', 'material = "Rocks"')},
        ["demo.toml", "block_model.material", "'Rocks'"],
    ),
    "unknown rule for absent blocks": (
        {"demo.toml": ('material = "Rock"', 'material = "Rock"\nabsent_below = "gr"')},
        ["demo.toml", "block_model.absent_below", "'gr'"],
    ),
    "drawpoint outside": (
        {"drawpoints.csv": ("DP4,1011.0,2009.0,501.0", "DP4,1011.0,2099.0,501.0")},
        ["drawpoints.csv", "DP4"],
    ),
    "drawpoint in solid rock": (
        {"drawpoints.csv": ("DP1,1005.0,2005.0", "DP1,1001.0,2005.0,515.0,DB1\n#")},
        ["drawpoints.csv", "DP1", "solid rock"],
    ),
}


@pytest.mark.parametrize("case", list(BROKEN))
def test_broken_scenario_exits_2_with_one_line_and_no_output(case, tmp_path, capsys):
    edits, expected = BROKEN[case]
    scenario = _corpus_copy(tmp_path, edits)
    out = tmp_path / "out"
    rc = _cli.main(["run", str(scenario), "--out", str(out), "--no-progress"])
    captured = capsys.readouterr()
    assert rc == 2
    lines = captured.err.strip().splitlines()
    assert len(lines) == 1, captured.err
    assert "Traceback" not in captured.err
    for s in expected:
        assert s in lines[0], (s, lines[0])
    assert not out.exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["sc"]
    # 'check' reports the same line
    assert _cli.main(["check", str(scenario)]) == 2
    assert capsys.readouterr().err.strip() == lines[0]


def test_foreign_output_folder_is_refused_untouched(tmp_path, capsys):
    out = tmp_path / "mine"
    out.mkdir()
    (out / "precious.txt").write_text("keep")
    rc = _cli.main(["run", str(BUNDLED / "demo.toml"), "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "not empty" in err and "mine" in err
    assert [p.name for p in out.iterdir()] == ["precious.txt"]


def test_bad_command_line_values_exit_2(capsys):
    for argv in (["demo", "--replicates", "0"], ["demo", "--seed", "x"]):
        with pytest.raises(SystemExit) as e:
            _cli.main(argv)
        assert e.value.code == 2
        assert "expected an integer" in capsys.readouterr().err


def test_calibrate_bccm_without_data_says_why(capsys):
    assert _cli.main(["calibrate", "bccm"]) == 2
    err = capsys.readouterr().err
    assert "needs --data" in err and "fitted parameters" in err


def test_calibrate_travel_fits_r50(tmp_path, capsys):
    assert _cli.main(["calibrate", "travel", "--out", str(tmp_path)]) == 0
    rows = _read(tmp_path / "travel_r50_calibration.csv")
    # the command writes the library's fit of the bundled tube tests (the fit
    # itself is tested against scipy in test_comminution_travel.py)
    from jaxcave import comminution as cm

    model, _ = cm.fit_r50(cm.travel_data())
    # report CSVs hold 15 significant digits (docs/cli.md)
    assert float(rows[0]["alpha_mm_per_m"]) == pytest.approx(
        float(model.alpha), rel=5e-15
    )
    assert float(rows[0]["beta"]) == pytest.approx(float(model.beta), rel=5e-15)
    assert "alpha" in capsys.readouterr().out


def test_calibrate_travel_on_a_users_files(tmp_path, capsys):
    from jaxcave import comminution as cm, data

    # the user's file: the bundled tests without clay
    src = data.dataset_path("travel_distance_psd")
    lines = src.read_text().splitlines(keepends=True)
    user = tmp_path / "psd.csv"
    user.write_text("".join(x for x in lines if not x.startswith("clay")))
    out = tmp_path / "out"
    assert (
        _cli.main(["calibrate", "travel", "--data", str(user), "--out", str(out)]) == 0
    )
    rows = _read(out / "travel_r50_calibration.csv")
    full = cm.travel_data()
    keep = np.array([m != "clay" for m in full.material])
    sub = type(full)(
        tuple(m for m in full.material if m != "clay"),
        *(np.asarray(getattr(full, f.name))[keep]
          for f in dataclasses.fields(full)[1:]),
    )  # fmt: skip
    model, _ = cm.fit_r50(sub)
    assert float(rows[0]["alpha_mm_per_m"]) == pytest.approx(
        float(model.alpha), rel=5e-15
    )
    # a material the materials table does not know: one line, exit 2
    bad = tmp_path / "bad.csv"
    bad.write_text(src.read_text().replace("clay,", "shale,"))
    rc = _cli.main(["calibrate", "travel", "--data", str(bad), "--out", str(out)])
    assert rc == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'shale'" in err and "bad.csv" in err


def test_version(capsys):
    from importlib import metadata

    with pytest.raises(SystemExit) as e:
        _cli.main(["--version"])
    assert e.value.code == 0
    out = capsys.readouterr().out
    assert out.startswith(f"jaxcave {metadata.version('jaxcave')} (jax ")


def test_datasets_lists_bundled_data(capsys):
    assert _cli.main(["datasets"]) == 0
    assert "stress_static_physical_models" in capsys.readouterr().out


def _every_command(parser, path=()):
    import argparse

    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    if not subs:
        yield path, parser
    for a in subs:
        for name, sp in a.choices.items():
            yield from _every_command(sp, (*path, name))


def test_every_command_has_quiet_verbose_and_shows_defaults():
    commands = dict(_every_command(_cli._parser()))
    assert ("calibrate", "stress") in commands and ("run",) in commands
    for path, p in commands.items():
        opts = p._option_string_actions
        assert "-q" in opts and "-v" in opts, path
        text = p.format_help()
        for a in p._actions:
            if a.option_strings and a.default not in (None, False, "==SUPPRESS=="):
                # each default is stated in the help (ours or the option's own)
                assert str(a.default) in text, (path, a.dest, a.default)
    assert "--backend" in commands[("run",)]._option_string_actions


def test_quiet_prints_nothing_and_travel_csv_says_converged(tmp_path, capsys):
    assert _cli.main(["calibrate", "travel", "-q", "--out", str(tmp_path)]) == 0
    out = capsys.readouterr()
    assert out.out == ""
    rows = _read(tmp_path / "travel_r50_calibration.csv")
    assert rows[0]["converged"] in ("0", "1")


def test_a_fit_that_does_not_converge_says_so(tmp_path, capsys, monkeypatch):
    """Every calibration command states a fit that stopped before its tolerances
    on one warning line, and writes converged = 0 in its CSV."""
    import equinox as eqx

    from jaxcave import comminution as cm, stress
    from jaxcave.data import load_stress_static_models

    real = cm.fit_r50

    def stuck_r50(*a, **k):
        model, fit = real(*a, **k)
        return model, eqx.tree_at(lambda f: f.converged, fit, False)

    monkeypatch.setattr(cm, "fit_r50", stuck_r50)
    assert _cli.main(["calibrate", "travel", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert "jaxcave: warning: the R50 fit did not converge" in err
    assert _read(tmp_path / "travel_r50_calibration.csv")[0]["converged"] == "0"

    model = load_stress_static_models()[3]

    def stuck_stress(m, **k):
        return stress.StaticCalibration(
            m, (2, 2, 2), stress.CAStressParams(0.5, m.s_mean, m.s_std), 0.4, 0.05,
            False, 200, "Fit DID NOT CONVERGE after 200 steps", 0.0,
        )  # fmt: skip

    monkeypatch.setattr(stress, "calibrate_static_model", stuck_stress)
    monkeypatch.setattr(
        "jaxcave.data.load_stress_static_models", lambda path=None: [model]
    )
    assert _cli.main(["calibrate", "stress", "--out", str(tmp_path)]) == 0
    err = capsys.readouterr().err
    assert f"warning: the fit of test {model.test} did not converge" in err
    row = _read(tmp_path / "stress_static_calibration.csv")[0]
    assert row["converged"] == "0" and row["lm_steps"] == "200"


def test_negative_f_statistic_is_reported_as_zero_with_the_reason():
    from types import SimpleNamespace

    from jaxcave.comminution._fit import FTest
    from jaxcave.comminution._lab_tests import BCCMComparison

    fit0 = SimpleNamespace(mse_percent2=1.0)
    fit1 = SimpleNamespace(mse_percent2=1.0 + 1e-9)
    res = BCCMComparison(fit0, fit1, FTest(-9e-6, 4.1, 1.0 + 1e-9, 1, 40), 0.0, 0.0)
    clipped, notes = _cli._clip_f("A", res)
    assert clipped.ftest.f_value == 0.0 and clipped.ftest.p_value == 1.0
    assert len(notes) == 1 and "F = -9e-06 < 0 reported as 0" in notes[0]
    same, none = _cli._clip_f("A", clipped)
    assert same is clipped and none == []


@pytest.mark.slow
def test_calibrate_stress_one_set_up(tmp_path, capsys):
    from jaxcave import data

    lines = data.dataset_path("stress_static_physical_models").read_text().splitlines()
    head = next(x for x in lines if x.startswith("test,"))
    one = tmp_path / "one.csv"
    one.write_text(head + "\n" + next(x for x in lines if x.startswith("4,")) + "\n")
    argv = ["calibrate", "stress", "--data", str(one), "--replicates", "2"]
    assert _cli.main([*argv, "--out", str(tmp_path)]) == 0
    row = _read(tmp_path / "stress_static_calibration.csv")[0]
    assert row["converged"] == "1"
