"""Checkpointed runs: an interrupted run resumed from its checkpoint writes exactly
the report of the uninterrupted run; a checkpoint of another run is refused."""

import shutil

import pytest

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
    real = getattr(flow, name)
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(flow, name, flaky)
    rc = _cli.main([*base, "--out", str(out), "--checkpoint-every", "2"])
    assert rc == 130 and not out.exists()
    ck = checkpoint_dir(out)
    meta = _header(out)
    assert meta["periods_done"] == 2 and meta["identity"]["replicates"] == replicates
    monkeypatch.setattr(flow, name, real)

    # another seed may not resume this checkpoint
    rc = _cli.main([*base, "--out", str(out), "--resume", "--seed", "5",
                    "--checkpoint-every", "2"])  # fmt: skip
    assert rc == 2 and not out.exists()

    calls.clear()
    monkeypatch.setattr(flow, name, _counting(real, calls))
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
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    out = tmp_path / "out"
    monkeypatch.setattr(coupled, "simulate_coupled_ensemble", flaky)
    assert _cli.main([*base, "--out", str(out), "--checkpoint-every", "2"]) == 130
    monkeypatch.setattr(coupled, "simulate_coupled_ensemble", real)
    assert _header(out)["periods_done"] == 2
    calls.clear()
    monkeypatch.setattr(coupled, "simulate_coupled_ensemble", _counting(real, calls))
    rc = _cli.main([*base, "--out", str(out), "--checkpoint-every", "2", "--resume"])
    assert rc == 0, capsys.readouterr().err
    assert len(calls) == 2  # periods 2-3 and 4-5: 0-1 came from the checkpoint
    # the report holds tonnes, dilution, BCCM d10/d50/d80 and stress-time
    assert _reports(out) == _reports(whole)
    assert not checkpoint_dir(out).exists()
