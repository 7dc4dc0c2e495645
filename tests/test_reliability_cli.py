"""The output contract and the checkpoints, as a user meets them on the command line.

Each test plays one fault: a folder jaxcave did not write, a planted link, two runs
on one target, a target that cannot be made, a full disk, a killed or interrupted
run, a damaged checkpoint. Each checks the exit status, exactly one stderr line
without a traceback, that no user file is lost and that nothing half-written looks
complete. Process-level behaviour (locks between processes, signals, broken pipes)
runs the real command in a subprocess.
"""

import errno
import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from jaxcave import _cli, flow
from jaxcave._fs import MANIFEST, OutputFolder, lock_path
from jaxcave.runner._checkpoint import FILE, MAGIC, Checkpoint, checkpoint_dir

ROOT = Path(__file__).resolve().parents[1]


def _jaxcave(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(ROOT), JAX_PLATFORMS="cpu")
    return subprocess.Popen(
        [sys.executable, "-m", "jaxcave", *map(str, args)],
        env=env,
        stdout=kw.pop("stdout", subprocess.PIPE),
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )


def _one_line(err: str) -> str:
    lines = [x for x in err.strip().splitlines() if not x.startswith("jaxcave: note:")]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    return lines[0]


def _run(capsys, *argv):
    rc = _cli.main([str(a) for a in argv])
    return rc, capsys.readouterr().err


def _siblings(path: Path) -> list[str]:
    return sorted(p.name for p in path.parent.iterdir())


def _no_simulation(monkeypatch):
    def boom(*a, **k):
        raise AssertionError("simulated although the target was refused")

    monkeypatch.setattr(flow, "simulate", boom)
    monkeypatch.setattr(flow, "simulate_ensemble", boom)


# ------------------------------------------------------------ foreign folders


def test_folder_with_a_summary_is_not_taken_for_a_run(
    quiet_demo, tmp_path, capsys, monkeypatch
):
    d = tmp_path / "d"
    d.mkdir()
    (d / "summary.json").write_text('{"jaxcave_run": true}')
    (d / "keep").write_text("mine")
    _no_simulation(monkeypatch)
    rc, err = _run(capsys, "run", quiet_demo, "--out", d, "--no-progress")
    assert rc == 2
    line = _one_line(err)
    assert str(d) in line and "manifest" in line and "--force" in line
    assert (d / "keep").read_text() == "mine"
    assert (d / "summary.json").read_text() == '{"jaxcave_run": true}'
    assert _siblings(d) == ["d", "sc"]  # no partial folder, no lock left


def test_force_moves_a_foreign_folder_aside_and_deletes_nothing(
    quiet_demo, tmp_path, capsys
):
    d = tmp_path / "d"
    d.mkdir()
    (d / "keep").write_text("mine")
    rc, err = _run(capsys, "run", quiet_demo, "--out", d, "--no-progress", "--force")
    assert rc == 0, err
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("d.replaced-")]
    assert len(aside) == 1 and (aside[0] / "keep").read_text() == "mine"
    assert "moved the earlier contents" in err
    assert (d / MANIFEST).is_file() and (d / "drawpoint_report.csv").is_file()


def test_out_in_the_scenario_folder_is_refused_even_with_force(
    quiet_demo, capsys, monkeypatch
):
    sc = quiet_demo.parent
    (sc / "summary.json").write_text('{"jaxcave_run": true}')
    before = sorted(p.name for p in sc.iterdir())
    _no_simulation(monkeypatch)
    for extra in ([], ["--force"]):
        rc, err = _run(capsys, "run", quiet_demo, "--out", sc, "--no-progress", *extra)
        assert rc == 2
        assert "holds the scenario's input" in _one_line(err)
        assert sorted(p.name for p in sc.iterdir()) == before


def test_rerun_replaces_only_an_unchanged_earlier_output(quiet_demo, tmp_path, capsys):
    out = tmp_path / "out"
    argv = ("run", quiet_demo, "--out", out, "--no-progress")
    assert _run(capsys, *argv)[0] == 0
    man = json.loads((out / MANIFEST).read_text())
    assert "drawpoint_report.csv" in man["files"] and "summary.json" in man["files"]
    # unchanged: replaced, nothing of the old run left beside it
    assert _run(capsys, *argv)[0] == 0
    assert _siblings(out) == ["out", "sc"]
    # a file the user added is never deleted: refused
    (out / "notes.txt").write_text("my notes")
    rc, err = _run(capsys, *argv)
    assert rc == 2 and "'notes.txt'" in _one_line(err)
    assert (out / "notes.txt").read_text() == "my notes"
    (out / "notes.txt").unlink()
    # a report the user edited is not jaxcave's any more: refused
    with open(out / "drawpoint_report.csv", "a") as f:
        f.write("# checked by me\n")
    rc, err = _run(capsys, *argv)
    assert rc == 2 and "was changed" in _one_line(err)
    assert (out / "drawpoint_report.csv").read_text().endswith("# checked by me\n")


def test_output_folders_honour_the_umask(quiet_demo, tmp_path, capsys):
    out = tmp_path / "o" / "out"
    old = os.umask(0o022)
    try:
        assert _run(capsys, "run", quiet_demo, "--out", out, "--no-progress")[0] == 0
    finally:
        os.umask(old)
    assert out.stat().st_mode & 0o777 == 0o755
    assert (out / "drawpoint_report.csv").stat().st_mode & 0o777 == 0o644
    assert (out / MANIFEST).stat().st_mode & 0o777 == 0o644


# ------------------------------------------------------ targets that cannot be


@pytest.mark.parametrize("where", ["under a file", "proc"])
def test_unwritable_target_is_found_before_simulating(
    quiet_demo, tmp_path, capsys, monkeypatch, where
):
    if where == "under a file":
        f = tmp_path / "afile"
        f.write_text("x")
        out = f / "out"
    else:
        out = Path("/proc/jaxcave-test/out")
    _no_simulation(monkeypatch)
    rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress")
    assert rc == 2
    line = _one_line(err)
    assert str(out) in line and ".partial" not in line


def test_no_space_left_names_the_file(quiet_demo, tmp_path, capsys, monkeypatch):
    def full(path, columns):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("jaxcave.runner._outputs.write_csv", full)
    out = tmp_path / "out"
    rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress")
    assert rc == 2
    line = _one_line(err)
    assert str(out / "drawpoint_report") in line and ".csv:" in line
    assert "No space left on device" in line
    assert _siblings(out) == ["sc"]  # no out, no partial, no lock


def test_stale_partials_of_killed_runs_are_cleaned(quiet_demo, tmp_path, capsys):
    out = tmp_path / "out"
    ours = tmp_path / ".out.partial-dead0001"
    ours.mkdir()
    (ours / ".jaxcave-partial").write_text("pid 1\n")
    (ours / "drawpoint_report.csv").write_text("half")
    foreign = tmp_path / ".out.partial-user"
    foreign.mkdir()
    (foreign / "data").write_text("not ours")
    rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress")
    assert rc == 0, err
    assert not ours.exists() and "interrupted run" in err
    assert (foreign / "data").read_text() == "not ours" and "no jaxcave marker" in err


# -------------------------------------------------------------------- locks


def test_second_run_on_a_locked_target_is_refused(quiet_demo, tmp_path):
    out = tmp_path / "out"
    with OutputFolder(out):  # a first run holds the target
        p = _jaxcave("run", quiet_demo, "--out", out, "--no-progress")
        _, err = p.communicate(timeout=120)
        assert p.returncode == 2
        line = _one_line(err)
        assert str(lock_path(out)) in line and "locked" in line
        assert not out.exists()
    assert not lock_path(out).exists()  # released by the holder


def test_lock_covers_the_checkpoint(quiet_demo, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    ck = checkpoint_dir(out)
    with OutputFolder(out):
        rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress",
                       "--checkpoint-every", "2")  # fmt: skip
        assert rc == 2 and "locked" in _one_line(err)
        assert not ck.exists()


# -------------------------------------------------- signals and broken pipes


def test_broken_pipe_exits_quietly():
    p = _jaxcave("datasets", "-v")
    p.stdout.close()  # the reader has gone before the first line
    _, err = p.communicate(timeout=60)
    assert err == "" and p.returncode == 141


def test_ctrl_c_cleans_up_and_exits_130(quiet_demo, tmp_path):
    out = tmp_path / "out"
    # long enough to be interrupted while simulating
    p = _jaxcave("run", quiet_demo, "--out", out, "--no-progress",
                 "--replicates", "16")  # fmt: skip
    deadline = time.time() + 120
    while not list(tmp_path.glob(".out.partial-*")) and time.time() < deadline:
        time.sleep(0.05)
    assert list(tmp_path.glob(".out.partial-*")), "the run never started"
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 130, err
    assert "interrupted" in _one_line(err)
    assert _siblings(out) == ["sc"]  # no output, no partial, no lock


def test_sigterm_cleans_up(quiet_demo, tmp_path):
    out = tmp_path / "out"
    p = _jaxcave("run", quiet_demo, "--out", out, "--no-progress",
                 "--replicates", "16")  # fmt: skip
    deadline = time.time() + 120
    while not list(tmp_path.glob(".out.partial-*")) and time.time() < deadline:
        time.sleep(0.05)
    time.sleep(0.5)
    p.send_signal(signal.SIGTERM)
    _, err = p.communicate(timeout=120)
    assert p.returncode == 143, err
    assert _siblings(out) == ["sc"]


def test_seed_beyond_64_bits_is_a_usage_error(quiet_demo, capsys):
    with pytest.raises(SystemExit) as e:
        _cli.main(["run", str(quiet_demo), "--out", "x", "--seed", str(2**64)])
    assert e.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and "expected an integer <=" in err


# ---------------------------------------------------------------- checkpoints


def test_checkpoint_folder_that_is_a_link_is_refused(quiet_demo, tmp_path, capsys):
    out = tmp_path / "out"
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    checkpoint_dir(out).symlink_to(elsewhere)
    rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress",
                   "--checkpoint-every", "2")  # fmt: skip
    assert rc == 2
    assert str(checkpoint_dir(out)) in _one_line(err) and "link" in err
    assert list(elsewhere.iterdir()) == [] and not out.exists()


def test_planted_links_in_the_checkpoint_are_never_followed(
    quiet_demo, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "out"
    ck = checkpoint_dir(out)
    ck.mkdir()
    victim = tmp_path / "victim"
    victim.write_text("precious")
    # the old fixed temporary names, and the checkpoint's own name
    for name in ("state.tmp.npz", "meta.tmp.json", FILE):
        (ck / name).symlink_to(victim)
    _interrupt_after(monkeypatch, 1)
    rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress",
                   "--replicates", "1", "--checkpoint-every", "2")  # fmt: skip
    assert rc == 130
    assert victim.read_text() == "precious"
    assert (ck / FILE).is_file() and not (ck / FILE).is_symlink()


def _interrupt_after(monkeypatch, n):
    real = flow.simulate
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) > n:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(flow, "simulate", flaky)


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """A scenario and a checkpoint after 2 of its 6 periods."""
    from conftest import copy_quiet_demo

    base = tmp_path_factory.mktemp("ck")
    toml = copy_quiet_demo(base)
    out = base / "out"
    mp = pytest.MonkeyPatch()
    _interrupt_after(mp, 1)
    try:
        rc = _cli.main(["run", str(toml), "--out", str(out), "--no-progress",
                        "--replicates", "1", "--checkpoint-every", "2"])  # fmt: skip
    finally:
        mp.undo()
    assert rc == 130
    return toml, out


def _rewrite(path: Path, header: dict | None = None, leaves=None):
    """Re-sign a checkpoint with a new header or leaves (a valid checksum: only
    the content checks can catch what is wrong)."""
    ck = Checkpoint(path.parent.parent / path.parent.name[1:-11], 1, {})
    h = ck.header() if header is None else header
    raw = path.read_bytes()
    import hashlib
    import struct

    n = struct.unpack("<Q", raw[len(MAGIC) : len(MAGIC) + 8])[0]
    payload = raw[len(MAGIC) + 8 + n : -32]
    if leaves is not None:
        payload = b"".join(np.asarray(x, order="C").tobytes() for x in leaves)
    blob = json.dumps(h).encode()
    body = MAGIC + struct.pack("<Q", len(blob)) + blob + payload
    path.write_bytes(body + hashlib.sha256(body).digest())


def _leaves(path: Path) -> list[np.ndarray]:
    raw = path.read_bytes()
    import struct

    n = struct.unpack("<Q", raw[len(MAGIC) : len(MAGIC) + 8])[0]
    h = json.loads(raw[len(MAGIC) + 8 : len(MAGIC) + 8 + n])
    off, out = len(MAGIC) + 8 + n, []
    for s in h["leaves"]:
        dt = np.dtype(s["dtype"])
        k = int(np.prod(s["shape"])) * dt.itemsize
        out.append(np.frombuffer(raw, dt, k // dt.itemsize, off).reshape(s["shape"]))
        off += k
    return [x.copy() for x in out], h


def _nan_in_density(path):
    leaves, h = _leaves(path)
    i = next(k for k, s in enumerate(h["leaves"]) if s["dtype"] == "<f8")
    leaves[i + 0].reshape(-1)[5] = np.nan  # parcel_density (first float leaf)
    _rewrite(path, h, leaves)


def _duplicate_marker(path):
    leaves, h = _leaves(path)
    g = leaves[0].reshape(-1)  # the grid
    cells = np.flatnonzero(g >= 0)
    g[cells[1]] = g[cells[0]]
    _rewrite(path, h, leaves)


def _header_edit(**kw):
    def edit(path):
        h = _leaves(path)[1]
        for k, v in kw.items():
            if v is None:
                h.pop(k)
            else:
                h[k] = v
        _rewrite(path, h)

    return edit


def _identity_without(key):
    def edit(path):
        h = _leaves(path)[1]
        h["identity"].pop(key)
        _rewrite(path, h)

    return edit


DAMAGE = {
    "truncated": lambda p: p.write_bytes(p.read_bytes()[: p.stat().st_size // 2]),
    "zero bytes": lambda p: p.write_bytes(b""),
    "random bytes": lambda p: p.write_bytes(np.random.default_rng(0).bytes(4096)),
    "one byte flipped": lambda p: p.write_bytes(
        (lambda b: b[:200] + bytes([b[200] ^ 1]) + b[201:])(p.read_bytes())
    ),
    "NaN in a state array": _nan_in_density,
    "a parcel twice": _duplicate_marker,
    "periods_done missing": _header_edit(periods_done=None),
    "periods_done negative": _header_edit(periods_done=-1),
    "periods_done too large": _header_edit(periods_done=7),
    # the header says 4 periods, the state is after 2: out of step
    "header and state out of step": _header_edit(periods_done=4),
    # an older jaxcave did not record the kind of run
    "identity without the kind of run": _identity_without("run"),
}


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_checkpoint_is_refused_naming_the_file(
    interrupted, tmp_path, capsys, damage
):
    toml, out0 = interrupted
    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    f = checkpoint_dir(out) / FILE
    DAMAGE[damage](f)
    rc, err = _run(capsys, "run", toml, "--out", out, "--no-progress", "--replicates",
                   "1", "--checkpoint-every", "2", "--resume")  # fmt: skip
    assert rc == 2, err
    line = _one_line(err)
    assert str(f) in line, line
    assert not out.exists()
    assert f.exists()  # the evidence is kept


def test_checkpoint_of_the_old_two_file_format_is_refused(
    interrupted, tmp_path, capsys
):
    toml, _ = interrupted
    out = tmp_path / "out"
    ck = checkpoint_dir(out)
    ck.mkdir()
    (ck / "meta.json").write_text('{"format": 1, "periods_done": 2}')
    (ck / "state.npz").write_bytes(b"PK")
    rc, err = _run(capsys, "run", toml, "--out", out, "--no-progress", "--replicates",
                   "1", "--checkpoint-every", "2", "--resume")  # fmt: skip
    assert rc == 2 and "format 1" in _one_line(err) and "meta.json" in err


def test_intact_checkpoint_resumes(interrupted, tmp_path, capsys):
    toml, out0 = interrupted
    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    rc, err = _run(capsys, "run", toml, "--out", out, "--no-progress", "--replicates",
                   "1", "--checkpoint-every", "2", "--resume")  # fmt: skip
    assert rc == 0, err
    assert not checkpoint_dir(out).exists()


# ------------------------------------- one output contract for every command


def _bccm_data(tmp_path):
    from test_comminution_lab_tests import _rows, _synthetic, _write

    sizes, feed, p, pred = _synthetic("B")
    return _write(tmp_path / "b.csv", _rows("B", sizes, feed, p, pred))


# the command line, and the function doing the work (which must not run when the
# target is refused)
COMMANDS = {
    "run": (lambda tp, sc: ["run", sc, "--no-progress"],
            "jaxcave.runner._run.simulate_scenario"),
    "demo": (lambda tp, sc: ["demo", "--no-progress"],
             "jaxcave.runner._run.simulate_scenario"),
    "mine-scale": (lambda tp, sc: ["mine-scale"],
                   "jaxcave.scenarios._el_salvador._run_mine_scale"),
    "calibrate stress": (lambda tp, sc: ["calibrate", "stress"],
                         "jaxcave.stress.calibrate_static_models"),
    "calibrate bccm": (lambda tp, sc: ["calibrate", "bccm", "--data", _bccm_data(tp)],
                       "jaxcave.comminution.compare_bccm_models"),
    "calibrate travel": (lambda tp, sc: ["calibrate", "travel"],
                         "jaxcave.comminution.fit_r50"),
    "optimize": (lambda tp, sc: ["optimize", sc, "--no-progress"],
                 "jaxcave.runner._optimize.optimize_inputs"),
}  # fmt: skip


@pytest.mark.parametrize("command", list(COMMANDS))
def test_every_command_refuses_a_foreign_or_locked_folder_before_working(
    quiet_demo, tmp_path, capsys, monkeypatch, command
):
    argv, work = COMMANDS[command]

    def boom(*a, **k):
        raise AssertionError(f"{command} worked although its target was refused")

    monkeypatch.setattr(work, boom)
    d = tmp_path / "d"
    d.mkdir()
    (d / "keep").write_text("mine")
    rc, err = _run(capsys, *argv(tmp_path, quiet_demo), "--out", d)
    assert rc == 2
    line = _one_line(err)
    assert str(d) in line and "not an unchanged jaxcave output" in line
    assert sorted(p.name for p in d.iterdir()) == ["keep"]
    # a locked target: refused naming the lock
    out = tmp_path / "o"
    with OutputFolder(out):
        rc, err = _run(capsys, *argv(tmp_path, quiet_demo), "--out", out)
    assert rc == 2 and str(lock_path(out)) in _one_line(err)
    assert not out.exists()


def test_calibrate_output_is_atomic_replaceable_and_forceable(tmp_path, capsys):
    out = tmp_path / "cal"
    argv = ("calibrate", "travel", "--out", out)
    assert _run(capsys, *argv)[0] == 0
    assert sorted(p.name for p in out.iterdir()) == [
        MANIFEST,
        "travel_r50_calibration.csv",
    ]
    assert _run(capsys, *argv)[0] == 0  # its own unchanged output: replaced
    (out / "mine.txt").write_text("x")
    assert _run(capsys, *argv)[0] == 2
    rc, err = _run(capsys, *argv, "--force")
    assert rc == 0 and "moved the earlier contents" in err
    (aside,) = [p for p in tmp_path.iterdir() if ".replaced-" in p.name]
    assert (aside / "mine.txt").read_text() == "x"


def test_mine_scale_writes_through_the_contract(tmp_path, monkeypatch):
    from jaxcave import scenarios

    seen = {}

    def fake(scale, replicates, key, out_dir, *rest):
        seen["dir"] = Path(out_dir)
        assert Path(out_dir).name.startswith(".ms.partial-")  # the stage
        (Path(out_dir) / "dilution.csv").write_text("a\n1\n")
        return {"paths": {"dilution": str(Path(out_dir) / "dilution.csv")}}

    monkeypatch.setattr("jaxcave.scenarios._el_salvador._run_mine_scale", fake)
    out = tmp_path / "ms"
    s = scenarios.run_mine_scale(out_dir=out, verbose=False)
    assert s["paths"]["dilution"] == str(out / "dilution.csv")
    assert (out / "dilution.csv").read_text() == "a\n1\n" and (out / MANIFEST).exists()
    assert not seen["dir"].exists()
    s = scenarios.run_mine_scale(out_dir=out, verbose=False)  # replaced: ours


@pytest.mark.slow
def test_mine_scale_small_run_end_to_end(tmp_path):
    from jaxcave.scenarios import run_mine_scale

    out = tmp_path / "ms"
    s = run_mine_scale(scale=0.1, replicates=1, periods=2, compare_uncoupled=False,
                       verbose=False, out_dir=out, workers=1)  # fmt: skip
    man = json.loads((out / MANIFEST).read_text())
    assert {Path(p).name for p in s["paths"].values()} == set(man["files"])
    assert _siblings(out) == ["ms"]


def test_kill_9_leaves_nothing_complete_and_the_next_run_cleans_up(
    quiet_demo, tmp_path, capsys
):
    out = tmp_path / "out"
    p = _jaxcave("run", quiet_demo, "--out", out, "--no-progress",
                 "--replicates", "16")  # fmt: skip
    deadline = time.time() + 120
    while not list(tmp_path.glob(".out.partial-*")) and time.time() < deadline:
        time.sleep(0.05)
    p.kill()
    p.communicate(timeout=60)
    left = list(tmp_path.glob(".out.partial-*"))
    assert len(left) == 1 and not out.exists()  # nothing that looks complete
    assert lock_path(out).exists()  # stale: the kernel released its flock
    rc, err = _run(capsys, "run", quiet_demo, "--out", out, "--no-progress",
                   "--replicates", "1")  # fmt: skip
    assert rc == 0, err
    assert "interrupted run" in err and not left[0].exists()
    assert _siblings(out) == ["out", "sc"]


# ------------------------------------------------------- the mechanism itself


def _ours(tmp_path, name="out"):
    with OutputFolder(tmp_path / name) as f:
        (f.stage / "a.csv").write_text("1\n")
        (f.stage / "sub").mkdir()
        (f.stage / "sub" / "b.png").write_bytes(b"png")
        return f.commit()


def test_manifest_matching_is_exact(tmp_path):
    from jaxcave._fs import folder_matches_manifest

    out = _ours(tmp_path)
    assert folder_matches_manifest(out) == (True, "")
    cases = [
        (lambda: (out / "sub" / "extra").mkdir(), "folder"),
        (lambda: (out / "link").symlink_to(tmp_path), "'link'"),
        (lambda: (out / "sub" / "b.png").unlink(), "missing"),
        (lambda: (out / "a.csv").write_text("2\n"), "changed"),
    ]
    for make, why in cases:
        out = _ours(tmp_path, "o2")
        make()
        ok, msg = folder_matches_manifest(out)
        assert not ok and why in msg, (why, msg)
        shutil.rmtree(out)


def test_a_changed_file_of_an_earlier_run_is_kept_when_replacing(tmp_path, capsys):
    out = _ours(tmp_path)
    with OutputFolder(out) as f:  # vetted: unchanged, so it will be replaced
        (out / "a.csv").write_text("edited meanwhile\n")  # a change during the run
        (f.stage / "new.csv").write_text("x\n")
        with pytest.raises(ValueError, match="changed"):
            f.commit()  # re-vetted under the lock: refused, nothing deleted
    assert (out / "a.csv").read_text() == "edited meanwhile\n"
    assert _siblings(out) == ["out"]


@pytest.mark.parametrize("kind", ["link", "foreign"])
def test_a_lock_file_jaxcave_did_not_make_is_refused(tmp_path, kind):
    out = tmp_path / "out"
    if kind == "link":
        victim = tmp_path / "victim"
        victim.write_text("precious")
        lock_path(out).symlink_to(victim)
    else:
        lock_path(out).write_text("someone else's file\n")
    with pytest.raises(ValueError, match="lock"):
        OutputFolder(out).open()
    if kind == "link":
        assert victim.read_text() == "precious"
    else:
        assert lock_path(out).read_text() == "someone else's file\n"
    assert not out.exists()


def test_checkpoint_write_error_names_the_file_and_leaves_no_temporary(
    tmp_path, monkeypatch
):
    ck = Checkpoint(tmp_path / "out", 1, {"periods": 3})

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr("jaxcave.runner._checkpoint.os.replace", full)
    with pytest.raises(ValueError, match="No space left") as e:
        ck.save([np.arange(3)], 1)
    assert str(ck.path) in str(e.value)
    assert list(ck.dir.iterdir()) == []
