"""``flow.simulate_ensemble`` sharded over several (forced host) devices equals the
unsharded run on one device, and the runner writes the same report either way."""

import json
import os
import pathlib
import subprocess
import sys
import textwrap

import jax
import pytest

from jaxcave import flow

ROOT = pathlib.Path(__file__).resolve().parents[1]

MODEL = textwrap.dedent(
    """
    import numpy as np
    from jaxcave import flow

    def model():
        rng = np.random.default_rng(3)
        nx, ny, nz = 7, 6, 8
        mat = rng.integers(0, 2, (nx, ny, nz)).astype(np.int32)
        bm = flow.BlockModel(
            mat, rng.uniform(1800, 3000, mat.shape), rng.uniform(0.05, 1.0, mat.shape),
            attributes={"cu": rng.random(mat.shape)},
        )
        dps = flow.Drawpoints(["a", "b", "c"], [(1, 1, 0), [(4, 3, 0), (5, 3, 0)],
                                                (2, 4, 0)])
        sched = rng.uniform(50, 400, (3, 3))
        return bm, dps, sched, flow.FlowParams(n=3.0, m=0.4)
    """
)


def _model():
    ns = {}
    exec(MODEL, ns)  # the same model in this process and in the subprocess
    return ns["model"]()


def test_bad_mesh():
    # one device = the plain vmapped call: tests/test_flow_simulate.py's ensemble
    # tests (replicates equal single runs) run through it with mesh=None
    from jax.sharding import Mesh

    bm, dps, sched, prm = _model()
    keys = jax.random.split(jax.random.key(1), 3)
    with pytest.raises(ValueError, match="one axis named 'replicate'"):
        flow.simulate_ensemble(
            bm, dps, sched, prm, keys=keys, progress=False,
            mesh=Mesh(jax.devices()[:1], ("x",)),
        )  # fmt: skip
    with pytest.raises(ValueError, match="at least one replicate"):
        flow.simulate_ensemble(bm, dps, sched, prm, keys=keys[:0], progress=False)


SCRIPT = textwrap.dedent(
    """
    import sys, jax
    import numpy as np
    from jaxcave import _cli
    _cli._set_cpu_devices(4)  # what `jaxcave run --cpu-devices 4` does first
    jax.config.update("jax_enable_x64", True)
    jax.config.update("jax_numpy_dtype_promotion", "strict")
    assert jax.device_count() == 4, jax.devices()
    from jaxcave import flow, runner
    from jaxcave.parallel import replicate_mesh

    # the scenario's own inputs, so the runner below reuses the compiled step
    inp = runner.build_inputs(runner.load_scenario(sys.argv[1]))
    args = (inp.block_model, inp.drawpoints, inp.schedule, inp.params)
    keys = jax.random.split(jax.random.key(0), 6)   # 6 = 4 + 2: padding needed
    one = replicate_mesh(jax.devices()[:1])
    ref = flow.simulate_ensemble(*args, keys=keys, progress=False, mesh=one)
    out = flow.simulate_ensemble(*args, keys=keys, progress=False)
    flat = jax.tree_util.tree_leaves_with_path
    refs = {jax.tree_util.keystr(p): v for p, v in flat(ref)}
    for path, x in flat(out):
        y = refs[jax.tree_util.keystr(path)]
        assert x.shape == y.shape, (path, x.shape, y.shape)
        assert len(x.sharding.device_set) == 4, (path, x.sharding)
        x, y = np.asarray(x), np.asarray(y)
        if x.dtype.kind in "biu":
            assert np.array_equal(x, y), path
        else:
            # floats: the same sums, possibly vectorised differently per device
            np.testing.assert_allclose(x, y, rtol=4 * np.finfo(x.dtype).eps, atol=0)
    assert len(ref[0].grid.sharding.device_set) == 1
    # resuming from states (e.g. a checkpoint) on 4 devices: the same run
    P = inp.schedule.shape[0]
    cap = flow.log_capacity_for(inp.block_model, inp.schedule)  # the whole run's
    st0 = flow.init_state(inp.block_model, inp.drawpoints, log_capacity=cap)
    st0 = jax.tree.map(lambda x: np.broadcast_to(x, (6, *x.shape)), st0)
    half, h1 = flow.simulate_ensemble(*args[:2], inp.schedule[: P // 2], args[3],
                                      keys=keys, states=st0, progress=False)
    st2, h2 = flow.simulate_ensemble(*args[:2], inp.schedule[P // 2 :], args[3],
                                     keys=keys, states=jax.device_get(half),
                                     progress=False)
    assert np.array_equal(np.asarray(st2.log_marker), np.asarray(out[0].log_marker))
    assert np.array_equal(np.concatenate([np.asarray(h1.cells), np.asarray(h2.cells)],
                                         axis=1), np.asarray(out[1].cells))
    # the runner, --replicates 6, on the 4 devices: report compared by the parent
    rc = _cli.main(["run", sys.argv[1], "--out", sys.argv[2], "--replicates", "6",
                    "--no-progress", "--cpu-devices", "4"])
    assert rc == 0, rc
    print("OK")
    """
)


# slow: two runs of the demo compiled at once (89 s in the 2-worker suite); the
# default run keeps the library's sharded ensemble against the unsharded one
# (tests/test_parallel.py) and --cpu-devices's refusal after jax started (below)
@pytest.mark.slow
def test_four_forced_host_devices_equal_one_device(tmp_path, quiet_demo):
    from jaxcave import _cli, runner

    toml = quiet_demo
    env = dict(os.environ)
    env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.Popen(
        [sys.executable, "-c", SCRIPT, str(toml), str(tmp_path / "four")],
        env=env,
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # meanwhile, the same scenario on this process's single device
    assert jax.device_count() == 1
    rc = _cli.main(
        ["run", str(toml), "--out", str(tmp_path / "one"), "--replicates", "6",
         "--no-progress"]
    )  # fmt: skip
    assert rc == 0
    stdout, stderr = proc.communicate(timeout=300)
    assert proc.returncode == 0, stderr[-3000:]
    assert "OK" in stdout
    for name in (runner.REPORT, runner.REPLICATE_REPORT):
        a = (tmp_path / "one" / name).read_text()
        b = (tmp_path / "four" / name).read_text()
        assert a == b, name
    summary = json.loads((tmp_path / "four" / runner.SUMMARY).read_text())
    assert summary["n_devices"] == 4


def test_cpu_devices_after_jax_started_is_a_clear_error(tmp_path, capsys):
    from jaxcave import _cli, runner

    assert jax.device_count() == 1
    rc = _cli.main(
        ["run", str(runner.bundled_scenario_path()), "--out", str(tmp_path / "o"),
         "--cpu-devices", "3"]
    )  # fmt: skip
    assert rc == 2
    err = capsys.readouterr().err
    assert "--cpu-devices 3" in err and "1 CPU device" in err
    assert not (tmp_path / "o").exists()
