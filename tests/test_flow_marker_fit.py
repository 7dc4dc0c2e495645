"""Fit of n to a marker trial on a synthetic mine whose markers were produced by the
model itself with a known n (= 4).

Needs ``jaxcave.flow.expected_grad`` (the flow's score-function gradient estimator,
built with the flow calibration); skipped where it is not installed.
"""

import jax
import numpy as np
import pytest

from jaxcave import flow
from jaxcave.flow import _marker_fit as F, _markers as M

needs_estimator = pytest.mark.skipif(
    not hasattr(flow, "expected_grad"),
    reason="needs jaxcave.flow.expected_grad (the flow's gradient estimator)",
)


@needs_estimator
@pytest.mark.slow
def test_fit_recovers_the_known_n_within_its_standard_error():
    nx, ny, nz = 9, 5, 12
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), 2000.0, 0.3, cell_size=1.0)
    dps = flow.Drawpoints(["a", "b"], [(2, 2, 0), (6, 2, 0)])
    sched = np.full((6, 2), 60.0)
    cells = [(i, j, k) for i in range(nx) for j in range(ny) for k in range(1, nz)]
    cid = np.array([(i * ny + j) * nz + k for i, j, k in cells])
    truth, _ = flow.simulate(
        bm, dps, sched, flow.FlowParams(4.0), key=jax.random.key(100), progress=False
    )
    obs = M.synthetic_recoveries(truth, cid)
    fit = F.fit_recoveries(
        bm, dps, sched, cid, obs, keys=jax.random.split(jax.random.key(7), 64), n0=2.0
    )
    assert np.isfinite(fit.n_se) and fit.n_se < 1.5  # informative, not vacuous
    assert abs(fit.n - 4.0) < 2 * fit.n_se, (fit.n, fit.n_se)
    assert fit.converged and fit.threshold == 1


@pytest.mark.skipif(hasattr(flow, "expected_grad"), reason="the estimator is installed")
def test_without_the_estimator_the_fit_says_so():
    bm = flow.BlockModel(np.zeros((3, 3, 4), int), 2000.0, 0.3)
    dps = flow.Drawpoints(["a"], [(1, 1, 0)])
    obs = M._Observed(np.zeros(1, bool), np.full(1, -1), np.full(1, np.nan))
    with pytest.raises(ImportError, match="expected_grad"):
        F.fit_recoveries(
            bm,
            dps,
            np.ones((1, 1)),
            [5],
            obs,
            keys=jax.random.split(jax.random.key(0), 2),
        )
