"""Checkpointed runs: an interrupted run resumed from its checkpoint writes exactly
the report of the uninterrupted run; a checkpoint of another run is refused, and so
is a coupled checkpoint whose coupled part (reports, readings, fragmentation
state) is damaged."""

import hashlib
import json
import shutil
import struct

import numpy as np
import pytest

from jaxcave import _cli, flow, runner
from jaxcave.runner._checkpoint import MAGIC, Checkpoint, checkpoint_dir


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
    real = coupled.simulate_coupled_ensemble
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(coupled, "simulate_coupled_ensemble", flaky)
    try:
        rc = _cli.main([*_coupled_args(toml), "--out", str(out)])
    finally:
        mp.undo()
    assert rc == 130
    return toml, out


def _coupled_args(toml):
    return ["run", str(toml), "--no-progress", "--workers", "1", "--replicates",
            "1", "--checkpoint-every", "2"]  # fmt: skip


def _edit_leaf(path, name, edit):
    """Change the leaf whose path ends with ``name`` (the header names every
    leaf) and re-sign the file, so that only the content checks can catch it."""
    raw = path.read_bytes()
    n = struct.unpack("<Q", raw[len(MAGIC) : len(MAGIC) + 8])[0]
    h = json.loads(raw[len(MAGIC) + 8 : len(MAGIC) + 8 + n])
    off, leaves = len(MAGIC) + 8 + n, []
    for s in h["leaves"]:
        dt = np.dtype(s["dtype"])
        k = int(np.prod(s["shape"])) * dt.itemsize
        leaves.append(np.frombuffer(raw, dt, k // dt.itemsize, off)
                      .reshape(s["shape"]).copy())  # fmt: skip
        off += k
    (i,) = [i for i, s in enumerate(h["leaves"]) if s["path"].endswith(name)]
    leaves[i] = edit(leaves[i], h["leaves"][i])
    blob = json.dumps(h).encode()
    body = MAGIC + struct.pack("<Q", len(blob)) + blob
    body += b"".join(np.asarray(x, order="C").tobytes() for x in leaves)
    path.write_bytes(body + hashlib.sha256(body).digest())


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
    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    f = checkpoint_dir(out) / "checkpoint.jxc"
    name, edit, what = COUPLED_DAMAGE[damage]
    _edit_leaf(f, name, edit)
    capsys.readouterr()
    rc = _cli.main([*_coupled_args(toml), "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    lines = [x for x in err.strip().splitlines() if not x.startswith("jaxcave: note")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(f) in lines[0] and "damaged checkpoint" in lines[0], lines[0]
    assert what in lines[0], lines[0]
    assert not out.exists() and f.exists()


def test_intact_coupled_checkpoint_resumes(coupled_interrupted, tmp_path, capsys):
    toml, out0 = coupled_interrupted
    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    assert _header(out)["identity"]["run"] == "coupled"
    assert _cli.main([*_coupled_args(toml), "--out", str(out), "--resume"]) == 0
    assert not checkpoint_dir(out).exists()
