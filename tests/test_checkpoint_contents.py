"""A flow-only checkpoint altered and re-signed (so only the content checks can
catch it) is refused on --resume with one line naming the file and the leaf:
NaN or inf in the history's d50 or attribute means at a period that drew, in
the score, or a trailing axis swapped."""

import hashlib
import json
import struct

import numpy as np
import pytest

from jaxcave import _cli, flow
from jaxcave.runner._checkpoint import MAGIC, checkpoint_dir


def _edit_leaf(path, name, edit):
    """Change the leaf whose path ends with ``name`` and re-sign the file."""
    raw = path.read_bytes()
    n = struct.unpack("<Q", raw[len(MAGIC) : len(MAGIC) + 8])[0]
    h = json.loads(raw[len(MAGIC) + 8 : len(MAGIC) + 8 + n])
    off, leaves = len(MAGIC) + 8 + n, []
    for s in h["leaves"]:
        dt = np.dtype(s["dtype"])
        k = int(np.prod(s["shape"])) * dt.itemsize
        leaves.append(
            np.frombuffer(raw, dt, k // dt.itemsize, off).reshape(s["shape"]).copy()
        )
        off += k
    hits = [i for i, s in enumerate(h["leaves"]) if s["path"].endswith(name)]
    assert len(hits) == 1, [s["path"] for s in h["leaves"]]
    (i,) = hits
    leaves[i] = edit(leaves[i], h["leaves"][i])
    blob = json.dumps(h).encode()
    body = MAGIC + struct.pack("<Q", len(blob)) + blob
    body += b"".join(np.asarray(x, order="C").tobytes() for x in leaves)
    path.write_bytes(body + hashlib.sha256(body).digest())


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """The report-only demo, one replicate, interrupted after 2 of 6 periods."""
    from conftest import copy_quiet_demo

    base = tmp_path_factory.mktemp("ckc")
    toml = copy_quiet_demo(base)
    out = base / "out"
    real, calls = flow.simulate, []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(flow, "simulate", flaky)
    try:
        rc = _cli.main([*_args(toml), "--out", str(out)])
    finally:
        mp.undo()
    assert rc == 130
    return toml, out


def _args(toml):
    return ["run", str(toml), "--no-progress", "--replicates", "1",
            "--checkpoint-every", "2"]  # fmt: skip


def _at_drawn(value):
    """Put ``value`` into the first entry of history d50 (or attributes): period
    0, drawpoint 0, which draws in the demo (120 t a period)."""

    def edit(a, spec):
        a.reshape(-1)[0] = value
        return a

    return edit


def _swap_trailing(a, spec):
    spec["shape"] = [*spec["shape"][:-2], spec["shape"][-1], spec["shape"][-2]]
    return np.ascontiguousarray(np.swapaxes(a, -1, -2))


DAMAGE = {
    "NaN in history d50 where it drew": (".d50", _at_drawn(float("nan")),
                                         "history d50: not finite"),
    "inf in history attributes": (".attributes", _at_drawn(float("inf")),
                                  "history attributes: not finite"),
    "NaN in history attributes where it drew": (
        ".attributes", _at_drawn(float("nan")), "history attributes: not finite"),
    "swapped trailing axes of history attributes": (
        ".attributes", _swap_trailing, "history attributes: shape (1, 2, 1, 4)"),
    "NaN in the score": (".score", _at_drawn(float("nan")), "state score: not finite"),
}  # fmt: skip


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_flow_checkpoint_is_refused_naming_file_and_leaf(
    interrupted, tmp_path, capsys, damage
):
    import shutil

    toml, out0 = interrupted
    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    f = checkpoint_dir(out) / "checkpoint.jxc"
    name, edit, what = DAMAGE[damage]
    _edit_leaf(f, name, edit)
    capsys.readouterr()
    rc = _cli.main([*_args(toml), "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    lines = [x for x in err.strip().splitlines() if not x.startswith("jaxcave: note")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(f) in lines[0] and "damaged checkpoint" in lines[0], lines[0]
    assert what in lines[0], lines[0]
    assert not out.exists() and f.exists()
