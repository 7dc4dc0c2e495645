"""``jaxcave optimize``: the [optimize] table's errors, the schedule writer, the
constraints, checkpoints and resume, and ``jaxcave run`` on the written schedule.

Small settings throughout (2-3 steps of 4 replicates): these check the plumbing
and the exact constraints, not the optimiser's gain (experiments/
schedule_optimisation.py measures that on held-out keys)."""

import shutil
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxcave import io, runner
from jaxcave._cli import main
from jaxcave.runner import _optimize

BUNDLED = runner.bundled_scenario_path().parent


def _copy(tmp_path, extra="", wide=False):
    """A copy of the bundled demo (figures and fields off, the native backend),
    with ``extra`` TOML appended; ``wide``: its schedule rewritten in MassFlow's
    wide form."""
    d = tmp_path / "scn"
    shutil.copytree(BUNDLED, d, ignore=shutil.ignore_patterns("_*"))
    text = (d / "demo.toml").read_text()
    text = text.replace("figures = true", "figures = false")
    text = text.replace("fields = true", "fields = false")
    # the compiled kernel: no XLA compilation of the flow, seconds not a minute
    text = text.replace("threshold = 1 ", 'backend = "native"\nthreshold = 1 ')
    if wide:
        s = io.read_schedule_csv(d / "schedule.csv")
        io.write_schedule_csv(d / "wide.csv", s.periods, s.drawpoints, s.tonnes,
                              s.days, form="wide")  # fmt: skip
        text = text.replace('schedule = "schedule.csv"', 'schedule = "wide.csv"')
    (d / "demo.toml").write_text(text + "\n" + extra)
    return d / "demo.toml"


@pytest.mark.parametrize(
    "table, field",
    [
        ("[optimize]\nprices = 3\n", "optimize.prices"),
        ("[optimize]\nprices = {CU_PCT = -1.0}\n", "optimize.prices.CU_PCT"),
        ('[optimize]\nprices = {CU_PCT = "a"}\n', "optimize.prices.CU_PCT"),
        ("[optimize]\ndiscount_rate = -0.1\n", "optimize.discount_rate"),
        ("[optimize]\ndilution_penalty = -5\n", "optimize.dilution_penalty"),
        ("[optimize]\nreplicates = 1\n", "optimize.replicates"),
        ("[optimize]\nsteps = 0\n", "optimize.steps"),
        ("[optimize]\nlearning_rate_t = 0\n", "optimize.learning_rate_t"),
        ("[optimize]\nprise = 1\n", "optimize.prise"),
    ],
)
def test_bad_optimize_table_is_one_line_naming_the_field(tmp_path, capsys, table,
                                                         field):  # fmt: skip
    path = _copy(tmp_path, table)
    assert main(["check", str(path)]) == 2  # refused when the scenario is read
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and f"field {field!r}" in err and "expected" in err


def test_unknown_grade_and_hod_limit_are_refused(tmp_path, capsys):
    path = _copy(tmp_path, "[optimize]\nprices = {AU_GPT = 50.0}\n")
    assert main(["optimize", str(path), "--out", str(tmp_path / "o"),
                 "--steps", "1", "--replicates", "2", "-q"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'optimize.prices.AU_GPT'" in err
    path = _copy(tmp_path / "b", "[draw_control]\nhod_limit_m = 6.0\n")
    assert main(["optimize", str(path), "--out", str(tmp_path / "o"),
                 "--steps", "1", "--replicates", "2", "-q"]) == 2  # fmt: skip
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "'draw_control.hod_limit_m'" in err
    assert not (tmp_path / "o").exists()


@pytest.mark.parametrize("form", ["long", "wide"])
def test_schedule_writer_round_trips_bit_for_bit(tmp_path, form):
    rng = np.random.default_rng(0)
    t = rng.uniform(0, 500, (3, 4))  # full-precision floats
    days = np.array([30.0, 31.0, 28.5])
    names = ["DP1", "DP2", "DP3", "DP4"]
    p = io.write_schedule_csv(tmp_path / "s.csv", ["1", "2", "3"], names, t, days,
                              form=form)  # fmt: skip
    back = io.read_schedule_csv(p, names)
    assert back.form == form and back.periods == ("1", "2", "3")
    assert np.array_equal(back.tonnes, t) and np.array_equal(back.days, days)


def test_constraints_exact_and_run_accepts_the_wide_schedule(tmp_path):
    jax.config.update("jax_enable_x64", True)
    path = _copy(tmp_path, "[draw_control]\nmax_rate_t = 185.0\n", wide=True)
    sc = runner.load_scenario(path)
    out = runner.optimize_scenario(sc, tmp_path / "opt", steps=3, replicates=4,
                                   progress=False)  # fmt: skip
    first = out.schedule_file.read_text().splitlines()[0]
    assert out.schedule_file.name == "wide.csv" and first.startswith("DPName,")
    back = io.read_schedule_csv(out.schedule_file, ["DP1", "DP2", "DP3", "DP4"])
    assert back.form == "wide" and np.array_equal(back.tonnes, out.result.schedule)
    t0 = runner.build_inputs(sc).schedule
    assert not np.array_equal(back.tonnes, t0)  # it moved
    # the box holds exactly; each period's total to float rounding of a sum of
    # four ~100 t terms (a few ulp of 500 t: 1e-12 relative)
    assert back.tonnes.min() >= 0.0 and back.tonnes.max() <= 185.0
    np.testing.assert_allclose(back.tonnes.sum(axis=1), t0.sum(axis=1),
                               rtol=1e-12, atol=0)  # fmt: skip
    # a copy of the scenario pointing at the written schedule runs
    shutil.copy(out.schedule_file, path.parent / "wide.csv")
    done = runner.run(runner.load_scenario(path), tmp_path / "run", replicates=1,
                      progress=False)  # fmt: skip
    assert (done / runner.REPORT).is_file()


def test_resume_equals_uninterrupted(tmp_path, monkeypatch):
    jax.config.update("jax_enable_x64", True)
    path = _copy(tmp_path)
    sc = runner.load_scenario(path)
    kw = dict(steps=3, replicates=4, seed=5, progress=False)
    whole = runner.optimize_scenario(sc, tmp_path / "whole", **kw)
    save = _optimize._save
    saved = []

    def save_then_stop(p, state, run):
        save(p, state, run)
        saved.append(state.step)
        if state.step == 2:
            raise KeyboardInterrupt

    monkeypatch.setattr(_optimize, "_save", save_then_stop)
    with pytest.raises(KeyboardInterrupt):
        runner.optimize_scenario(sc, tmp_path / "part", checkpoint_every=1, **kw)
    assert saved == [1, 2] and not (tmp_path / "part").exists()
    monkeypatch.setattr(_optimize, "_save", save)
    ck = _optimize.checkpoint_path(tmp_path / "part")
    assert ck.is_file()
    # another seed is another optimisation: refused, checkpoint kept
    with pytest.raises(ValueError, match="another optimisation"):
        runner.optimize_scenario(sc, tmp_path / "part", resume=True,
                                 **{**kw, "seed": 6})  # fmt: skip
    part = runner.optimize_scenario(sc, tmp_path / "part", resume=True, **kw)
    assert not ck.exists()
    for name in ("schedule.csv", _optimize.OPTIMIZE_STEPS, _optimize.SCHEDULE_CHANGE):
        assert (Path(part.folder) / name).read_bytes() == (
            Path(whole.folder) / name
        ).read_bytes()


def test_a_resplitting_strategy_is_noted(tmp_path):
    path = _copy(tmp_path, '[draw_control]\nstrategy = "uniform"\n')
    (note,) = _optimize.resplit_notes(runner.load_scenario(path))
    assert "re-splits" in note and 'strategy = "schedule"' in note
    plain = _copy(tmp_path / "p", "[draw_control]\nmax_rate_t = 185.0\n")
    assert _optimize.resplit_notes(runner.load_scenario(plain)) == []
