"""Checkpointed runs: an interrupted run resumed from its checkpoint writes exactly
the report of the uninterrupted run; a checkpoint of another run is refused, and so
is a coupled checkpoint whose coupled part (reports, readings, fragmentation
state) is damaged."""

import shutil

import pytest
from conftest import assert_damaged_resume_refused, interrupt_cli

from jaxcave import _cli, flow, runner
from jaxcave.runner._checkpoint import Checkpoint, checkpoint_dir


@pytest.fixture
def scenario(quiet_demo):
    return quiet_demo


def _reports(out):
    return {p.name: p.read_text() for p in out.iterdir() if p.name.endswith(".csv")}


@pytest.mark.parametrize("replicates", [1, 3])
def test_interrupted_run_resumes_bit_for_bit(
    scenario, tmp_path, monkeypatch, replicates
):
    base = ["run", str(scenario), "--replicates", str(replicates), "--no-progress"]
    whole = tmp_path / "whole"
    assert _cli.main([*base, "--out", str(whole)]) == 0

    # interrupt the chunked run in its second chunk (periods 2-3 of 6)
    out = tmp_path / "out"
    name = "simulate" if replicates == 1 else "simulate_ensemble"
    args = [*base, "--out", str(out), "--checkpoint-every", "2"]
    rc = interrupt_cli(args, flow, name)
    assert rc == 130 and not out.exists()
    ck = checkpoint_dir(out)
    meta = _header(out)
    assert meta["periods_done"] == 2 and meta["identity"]["replicates"] == replicates

    # another seed may not resume this checkpoint
    rc = _cli.main([*base, "--out", str(out), "--resume", "--seed", "5",
                    "--checkpoint-every", "2"])  # fmt: skip
    assert rc == 2 and not out.exists()

    calls = []
    monkeypatch.setattr(flow, name, _counting(getattr(flow, name), calls))
    rc = _cli.main([*base, "--out", str(out), "--resume", "--checkpoint-every", "2"])
    assert rc == 0
    assert len(calls) == 2  # periods 2-3 and 4-5 only: 0-1 came from the checkpoint
    assert _reports(out) == _reports(whole)  # byte for byte
    assert not ck.exists()  # removed once the outputs are complete


def _header(out):
    return Checkpoint(out, 1, {}).header()


def _counting(fn, calls):
    def wrapped(*a, **k):
        calls.append(1)
        return fn(*a, **k)

    return wrapped


def test_resume_without_checkpoint_is_refused(scenario, tmp_path, capsys):
    out = tmp_path / "out"
    assert _cli.main(["run", str(scenario), "--out", str(out), "--resume"]) == 2
    assert "no checkpoint" in capsys.readouterr().err
    assert not out.exists()


def test_coupled_run_resumes_bit_for_bit(tmp_path, monkeypatch, capsys):
    from jaxcave import coupled

    sc = tmp_path / "sc"
    shutil.copytree(runner.bundled_scenario_path().parent, sc)
    toml = sc / "demo_coupled.toml"
    base = ["run", str(toml), "--no-progress", "--workers", "1"]
    whole = tmp_path / "whole"
    assert _cli.main([*base, "--out", str(whole)]) == 0

    real = coupled.simulate_coupled_ensemble
    out = tmp_path / "out"
    args = [*base, "--out", str(out), "--checkpoint-every", "2"]
    assert interrupt_cli(args, coupled, "simulate_coupled_ensemble") == 130
    assert _header(out)["periods_done"] == 2
    calls = []
    monkeypatch.setattr(coupled, "simulate_coupled_ensemble", _counting(real, calls))
    rc = _cli.main([*base, "--out", str(out), "--checkpoint-every", "2", "--resume"])
    assert rc == 0, capsys.readouterr().err
    assert len(calls) == 2  # periods 2-3 and 4-5: 0-1 came from the checkpoint
    # the report holds tonnes, dilution, BCCM d10/d50/d80 and stress-time
    assert _reports(out) == _reports(whole)
    assert not checkpoint_dir(out).exists()


# ------------------------------------------------ a damaged coupled checkpoint


@pytest.fixture(scope="module")
def coupled_interrupted(tmp_path_factory):
    """The coupled demo (stress and fragmentation), one replicate, interrupted
    after its first chunk of 2 of 6 periods."""
    from jaxcave import coupled

    base = tmp_path_factory.mktemp("cck")
    sc = base / "sc"
    shutil.copytree(runner.bundled_scenario_path().parent, sc)
    toml = sc / "demo_coupled.toml"
    out = base / "out"
    args = [*_coupled_args(toml), "--out", str(out)]
    rc = interrupt_cli(args, coupled, "simulate_coupled_ensemble")
    assert rc == 130
    return toml, out


def _coupled_args(toml):
    return ["run", str(toml), "--no-progress", "--workers", "1", "--replicates",
            "1", "--checkpoint-every", "2"]  # fmt: skip


def _set(index, value):
    def edit(a, spec):
        a.reshape(-1)[index] = value
        return a

    return edit


def _reshape_report(a, spec):
    spec["shape"] = [1, a.size]  # one period of reports where there are two
    return a.reshape(1, -1)


# the coupled part of the checkpoint, each damage with what the message names
COUPLED_DAMAGE = {
    "inf in a BCCM report": (".frag_report['tonnes']", _set(0, float("inf")),
                             "frag_report['tonnes']: infinite"),
    "a report of the wrong length": (".frag_report['tonnes']", _reshape_report,
                                     "frag_report['tonnes']: shape (1,"),
    "a stress reading at another period": (".probes.period", _set(1, 5),
                                           "probes period"),
    "the initial d50 changed": (".frag_state.d50_initial", _set(0, 9.0),
                                "frag_state d50_initial: changed"),
    "NaN in the fragmentation state": (".frag_state.stress_time",
                                       _set(0, float("nan")),
                                       "frag_state.stress_time: not finite"),
    "a negative timing": (".timings['stress']", _set(0, -1.0), "timings: negative"),
}  # fmt: skip


@pytest.mark.parametrize("damage", list(COUPLED_DAMAGE))
def test_damaged_coupled_checkpoint_is_refused_naming_the_file(
    coupled_interrupted, tmp_path, capsys, damage
):
    toml, out0 = coupled_interrupted
    damage = COUPLED_DAMAGE[damage]
    assert_damaged_resume_refused(_coupled_args(toml), out0, tmp_path, capsys, damage)


def test_intact_coupled_checkpoint_resumes(coupled_interrupted, tmp_path, capsys):
    toml, out0 = coupled_interrupted
    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    assert _header(out)["identity"]["run"] == "coupled"
    assert _cli.main([*_coupled_args(toml), "--out", str(out), "--resume"]) == 0
    assert not checkpoint_dir(out).exists()
