"""Test configuration: float64 and strict dtype promotion for every test.

Following diffrax and equinox, the whole suite runs in float64 with
``jax_numpy_dtype_promotion="strict"`` so that accidental promotions (a Python
float64 constant meeting a float32 array, an int meeting a float) fail loudly.
"""

import jax

jax.config.update("jax_enable_x64", True)
jax.config.update("jax_numpy_dtype_promotion", "strict")


import pytest  # noqa: E402


def copy_quiet_demo(folder):
    """Copy the bundled scenario folder to ``folder / "sc"`` with figures and fields
    off (report-only runs); returns the path of its demo.toml."""
    import shutil

    from jaxcave import runner

    sc = folder / "sc"
    shutil.copytree(runner.bundled_scenario_path().parent, sc)
    toml = sc / "demo.toml"
    toml.write_text(
        toml.read_text()
        .replace("figures = true", "figures = false")
        .replace("fields = true", "fields = false")
    )
    return toml


@pytest.fixture
def quiet_demo(tmp_path):
    """The bundled scenario, report-only, in tmp_path (:func:`copy_quiet_demo`)."""
    return copy_quiet_demo(tmp_path)


# --------------------------------------------------------------- checkpoints


def interrupt_cli(args, module, attr, *, on_call=2):
    """Run ``jaxcave`` with ``args`` while ``module.attr`` raises KeyboardInterrupt on
    its ``on_call``-th call (a run stopped between two checkpointed chunks); returns
    the exit code (130 when interrupted)."""
    from jaxcave import _cli

    real, calls = getattr(module, attr), []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == on_call:
            raise KeyboardInterrupt
        return real(*a, **k)

    mp = pytest.MonkeyPatch()
    mp.setattr(module, attr, flaky)
    try:
        return _cli.main(list(args))
    finally:
        mp.undo()


def edit_checkpoint_leaf(path, name, edit):
    """Change the leaf of checkpoint ``path`` whose path ends with ``name`` (the
    header names every leaf) with ``edit(array, spec) -> array`` and re-sign the
    file, so that only the content checks can catch it."""
    import hashlib
    import json
    import struct

    import numpy as np

    from jaxcave.runner._checkpoint import MAGIC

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


def assert_damaged_resume_refused(args, out0, tmp_path, capsys, damage):
    """Copy the checkpoint of the interrupted run in ``out0``, damage one leaf
    (``damage = (leaf name, edit, what the message names)``) and resume with
    ``args``: one line naming the file, "damaged checkpoint" and what is wrong, exit
    code 2, no output folder written, the checkpoint kept."""
    import shutil

    from jaxcave import _cli
    from jaxcave.runner._checkpoint import checkpoint_dir

    out = tmp_path / "out"
    shutil.copytree(checkpoint_dir(out0), checkpoint_dir(out))
    f = checkpoint_dir(out) / "checkpoint.jxc"
    name, edit, what = damage
    edit_checkpoint_leaf(f, name, edit)
    capsys.readouterr()
    rc = _cli.main([*args, "--out", str(out), "--resume"])
    err = capsys.readouterr().err
    lines = [x for x in err.strip().splitlines() if not x.startswith("jaxcave: note")]
    assert rc == 2 and len(lines) == 1 and "Traceback" not in err, err
    assert str(f) in lines[0] and "damaged checkpoint" in lines[0], lines[0]
    assert what in lines[0], lines[0]
    assert not out.exists() and f.exists()


def coupling_section(psd: dict) -> str:
    """A ``[coupling]`` TOML section (30-day periods, stress every period, the
    fragmentation rule of the coupled tests) with ``psd = {material: (d10, d50)}``
    (d50 a value in m or a block-model column name)."""
    text = (
        "\n[coupling]\nperiod_days = 30\n\n[coupling.stress]\ninterval = 1\n\n"
        "[coupling.fragmentation]\nalpha = 0.002\nbeta = 1.0\nucs = 0.2\n"
    )
    for mat, (d10, d50) in psd.items():
        d50 = f'"{d50}"' if isinstance(d50, str) else d50
        text += f"\n[coupling.fragmentation.psd.{mat}]\nd10 = {d10}\nd50 = {d50}\n"
    return text
