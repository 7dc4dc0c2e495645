"""Replicate ensembles sharded over devices vs the same ensemble on one device.

python benchmarks/flow_sharded.py                 # CPU: 2 forced host devices
python benchmarks/flow_sharded.py --devices 4 -R 16
python benchmarks/flow_sharded.py --small

On a CPU, ``--devices D`` forces D host devices (XLA_FLAGS, set before jax is
imported), so the sharded ensemble runs one device program per core; on a machine
with several GPUs the real devices are used and ``--devices`` is ignored. Both runs
use ``jaxcave.flow.simulate_ensemble`` with the same keys, in the same process: the
baseline on a mesh of the first device only, then on a mesh of all devices. Compile
time (the first run's excess over the second, identical run) is reported
separately from the run time (the second run). The extraction logs of the two runs
are compared (they must be identical).
"""

from __future__ import annotations

import argparse
import os
import sys
import time


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--devices", type=int, default=2, help="forced CPU devices")
    ap.add_argument("-R", "--replicates", type=int, default=8)
    ap.add_argument("--small", action="store_true")
    args = ap.parse_args()
    if "jax" in sys.modules:  # pragma: no cover - the flag must precede the import
        raise RuntimeError("import this script before jax")
    flags = os.environ.get("XLA_FLAGS", "")
    os.environ["XLA_FLAGS"] = (
        f"{flags} --xla_force_host_platform_device_count={args.devices}"
    )
    import jax
    import jax.numpy as jnp
    import numpy as np

    from jaxcave import flow
    from jaxcave.parallel import replicate_mesh

    if args.small:
        shape, n_dp, cells, periods = (30, 30, 60), 4, 100, 2
    else:
        shape, n_dp, cells, periods = (40, 40, 100), 9, 400, 4
    nx, ny, nz = shape
    bm = flow.BlockModel(np.zeros(shape, np.int32), 2700.0, 0.7, cell_size=2.0)
    xs = np.linspace(6, nx - 7, 3).round().astype(int)
    cells_ = [(int(x), int(y), 0) for x in xs for y in xs][:n_dp]
    dps = flow.Drawpoints([f"DP{i}" for i in range(len(cells_))], cells_)
    t_cell = float(bm.cell_tonnes[0, 0, 0])
    sched = np.full((periods, len(dps)), cells / periods * t_cell)
    params = flow.FlowParams(4.0, 0.0)
    R = args.replicates
    keys = jax.random.split(jax.random.key(0), R)
    devs = jax.devices()
    print(
        f"jax {jax.__version__}, {len(devs)} {jax.default_backend()} device(s); "
        f"grid {shape}, {len(dps)} drawpoints, {cells} cells each over {periods} "
        f"periods, R = {R} replicates"
    )
    results = {}
    for label, mesh in (
        ("1 device", replicate_mesh(devs[:1])),
        (f"{len(devs)} devices", replicate_mesh(devs)),
    ):
        times = []
        for _ in range(2):  # the first run traces and compiles, the second reuses
            t0 = time.perf_counter()
            st, h = flow.simulate_ensemble(
                bm, dps, sched, params, keys=keys, mesh=mesh, progress=False
            )
            jax.block_until_ready(h)
            times.append(time.perf_counter() - t0)
        t_run, t_compile = times[1], times[0] - times[1]
        moves = int(jnp.sum(h.moves))
        results[label] = (t_run, np.asarray(st.log_marker))
        print(
            f"  {label:<10} compile {t_compile:6.2f} s  run "
            f"{t_run:7.2f} s  {moves / t_run / 1e6:6.2f} Mmoves/s  "
            f"ratio to 1 device {results['1 device'][0] / t_run:5.2f}"
        )
    (t1, m1), (tn, mn) = results.values()
    print(f"  extraction logs identical: {bool(np.array_equal(m1, mn))}")


if __name__ == "__main__":
    main()
