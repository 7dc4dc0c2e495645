"""Cost of the jit checks of a flow period (``equinox.error_if`` on the tonnes, the
exponents and the extraction log), against the same period traced without them
(``jaxcave._validate.jit_checks(False)``), in the same process.

python benchmarks/jit_checks.py          # 40 x 40 x 60 cells, 9 drawpoints

Prints compile time separately, then the median wall time of a period with and
without the checks over alternating repeats (the load of a shared machine drifts)
and their ratio. float64.
"""

from __future__ import annotations

import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

jax.config.update("jax_enable_x64", True)

from jaxcave import flow  # noqa: E402
from jaxcave._validate import jit_checks  # noqa: E402


def model(nx=40, ny=40, nz=60):
    rng = np.random.default_rng(0)
    mat = (rng.random((nx, ny, nz)) > 0.7).astype(np.int32)
    bm = flow.BlockModel(mat, np.full(mat.shape, 2600.0), np.full(mat.shape, 0.4),
                         cell_size=2.0, n_materials=2)  # fmt: skip
    pts = [(i, j, 0) for i in (8, 20, 32) for j in (8, 20, 32)]
    dps = flow.Drawpoints([f"d{k}" for k in range(len(pts))], pts)
    return bm, dps


def main(repeats: int = 7) -> None:
    bm, dps = model()
    params = flow.FlowParams(4.0, 0.0)
    key = jax.random.key(0)
    tonnes = jnp.full((len(dps),), 20.8 * 30)  # 30 cells per drawpoint
    st = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(
        bm, np.tile(np.asarray(tonnes), (repeats * 2 + 2, 1))))  # fmt: skip

    def make():
        return eqx.filter_jit(lambda s, t: flow.run_period(s, t, params, key=key))

    fns = {}
    for name, on in (("checks on", True), ("checks off", False)):
        with jit_checks(on):
            f = make()
            t0 = time.perf_counter()
            jax.block_until_ready(f(st, tonnes))
            print(f"{name}: compile + first period {time.perf_counter() - t0:.2f} s")
        fns[name] = f
    times = {k: [] for k in fns}
    for _ in range(repeats):
        for name, f in fns.items():
            t0 = time.perf_counter()
            jax.block_until_ready(f(st, tonnes))
            times[name].append(time.perf_counter() - t0)
    med = {k: float(np.median(v)) for k, v in times.items()}
    for k, v in med.items():
        print(f"{k}: median period {v * 1e3:.1f} ms over {repeats} repeats")
    print(f"ratio on/off: {med['checks on'] / med['checks off']:.3f}")


if __name__ == "__main__":
    main()
