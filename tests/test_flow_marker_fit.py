"""Fit of n to a marker trial on a synthetic mine whose markers were produced by the
model itself with a known n (= 4).

Run in the sweep order, where the fit was documented (docs/cave.md): n = 3.70 +- 0.50
on 2026-12-22 (native kernel, 384 s on the shared, loaded 2-core machine). In the
default,
sequential order the same fit (64 replicates, native kernel) did not resolve the
slope: dE[S]/dn = -0.0088 +- 0.027 at n = 2 and -0.0089 +- 0.021 at n = 5, and the
Newton steps oscillated between the two (measured 2026-12-22 on the shared 2-core
machine); that order needs more replicates or a steeper statistic, an open item.

The fit's Newton steps take E[S] and dE[S]/dn from ``flow.expected_grad`` (which
switches the score on for its runs). The check can fail: the fitted n must lie
within 2 of its own standard errors of the truth, with a standard error below 1.5
(so a fit stuck at its start n0 = 2, or run off to the bounds, fails), and the fit
must have converged at threshold 1.
"""

import jax
import numpy as np
import pytest

from jaxcave import flow
from jaxcave.flow import _marker_fit as F, _markers as M

#: the native kernel where it is built (the same law, tests/test_flow_order.py)
BACKEND = "native" if flow.native_available() else "jax"


def _trial(order="sequential"):
    nx, ny, nz = 9, 5, 12
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), 2000.0, 0.3, cell_size=1.0)
    dps = flow.Drawpoints(["a", "b"], [(2, 2, 0), (6, 2, 0)])
    sched = np.full((6, 2), 60.0)
    cells = [(i, j, k) for i in range(nx) for j in range(ny) for k in range(1, nz)]
    cid = np.array([(i * ny + j) * nz + k for i, j, k in cells])
    truth, _ = flow.simulate(
        bm, dps, sched, flow.FlowParams(4.0, order=order), key=jax.random.key(100),
        progress=False,
    )  # fmt: skip
    return bm, dps, sched, cid, M.synthetic_recoveries(truth, cid)


@pytest.mark.slow  # minutes on a loaded 2-core machine (about 75 s unloaded)
def test_fit_recovers_the_known_n_within_its_standard_error():
    bm, dps, sched, cid, obs = _trial("sweep")
    fit = F.fit_recoveries(
        bm, dps, sched, cid, obs, keys=jax.random.split(jax.random.key(7), 64),
        n0=2.0, backend=BACKEND, order="sweep",
    )  # fmt: skip
    assert np.isfinite(fit.n_se) and fit.n_se < 1.5  # informative, not vacuous
    assert abs(fit.n - 4.0) < 2 * fit.n_se, (fit.n, fit.n_se)
    assert fit.converged and fit.threshold == 1
    # the fit moved from its start, by Newton steps on a falling E[S]
    assert len(fit.history) >= 2 and all(h[3] < 0 for h in fit.history)
