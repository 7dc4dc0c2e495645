"""Schedule optimisation by projected stochastic gradients (jaxcave.planning).

A case with a known optimum: two isolated one-cell-wide columns (every void climbs
straight up), rich ore above drawpoint a, lean ore above b, a fixed production per
period and a maximum rate per drawpoint. The value per tonne drawn at a is twice
b's, so the optimum draws a at its maximum rate. Checked: the constraints hold
exactly, tonnes move from b to a, and on keys the optimisation never saw the
optimised schedule's objective beats the start's by more than K_SE standard errors
of the paired difference (fixed keys: deterministic; a correct optimiser that did
not improve would pass with probability 3e-5).
"""

import jax
import numpy as np
import pytest

from jaxcave import flow, planning

K_SE = 4.0
BACKEND = "native" if flow.native_available() else "jax"


def _case():
    mat = np.zeros((5, 3, 12), np.int32)
    cave = np.zeros(mat.shape, bool)
    cu = np.zeros(mat.shape)
    cu[1, 1, :], cu[3, 1, :] = 2.0, 1.0  # % Cu: rich above a, lean above b
    cave[1, 1, :] = cave[3, 1, :] = True
    bm = flow.BlockModel(
        mat, 2500.0, 1.0, cave=cave, attributes={"cu": cu}, cell_size=2.0
    )
    dps = flow.Drawpoints(["a", "b"], [(1, 1, 0), (3, 1, 0)])
    return bm, dps, float(bm.cell_tonnes[1, 1, 0])


OBJ = planning.MetalValue("cu", price=1000.0, grade_unit=0.01, discount_rate=0.1)


def test_optimize_schedule_moves_tonnes_to_the_richer_drawpoint():
    bm, dps, c = _case()
    start = np.full((3, 2), 1.25 * c)  # off whole cells: the count is random
    res = planning.optimize_schedule(
        bm, dps, start, flow.FlowParams(1.0), OBJ, key=jax.random.key(0),
        replicates=100, steps=20, max_rate=2.0 * c, learning_rate=0.5 * c,
        backend=BACKEND, progress=False,
    )  # fmt: skip
    t = res.schedule
    np.testing.assert_allclose(t.sum(axis=1), start.sum(axis=1), rtol=1e-12)
    assert np.all(t >= 0) and np.all(t <= 2.0 * c * (1 + 1e-12))
    assert t[:, 0].sum() - start[:, 0].sum() > 0.5 * c, t / c
    assert res.objective.shape == (20,) and np.all(res.objective_se > 0)
    # fresh keys, paired: the same keys for both schedules
    keys = jax.random.split(jax.random.key(99), 500)
    bern = flow.FlowParams(1.0, draw_count="bernoulli")
    v0, m0, _ = planning.evaluate_schedule(bm, dps, res.initial, bern, OBJ,
                                           keys=keys, backend=BACKEND)  # fmt: skip
    v1, m1, _ = planning.evaluate_schedule(bm, dps, t, bern, OBJ, keys=keys,
                                           backend=BACKEND)  # fmt: skip
    d = v1 - v0
    assert d.mean() > K_SE * d.std(ddof=1) / np.sqrt(d.size), (m0, m1)


def test_projection_is_the_euclidean_projection():
    rng = np.random.default_rng(0)
    P, D = 4, 5
    up = rng.uniform(1.0, 3.0, (P, D))
    totals = rng.uniform(0.2, 0.9, P) * up.sum(axis=1)
    y = rng.normal(1.0, 2.0, (P, D))
    x = planning.project_schedule(y, up, totals)
    np.testing.assert_allclose(x.sum(axis=1), totals, rtol=1e-12)
    assert np.all(x >= 0) and np.all(x <= up)
    # the variational inequality of a projection onto a convex set:
    # <y - x, z - x> <= 0 for every feasible z (feasible points: projections of
    # random points)
    for _ in range(200):
        z = planning.project_schedule(rng.normal(1.0, 3.0, (P, D)), up, totals)
        assert np.sum((y - x) * (z - x)) <= 1e-9
    # a box alone: clipping
    np.testing.assert_array_equal(planning.project_schedule(y, up), np.clip(y, 0.0, up))


def test_bad_inputs_name_the_field():
    bm, dps, c = _case()
    start = np.full((2, 2), 1.25 * c)
    kw = dict(key=jax.random.key(0), backend=BACKEND, progress=False)
    with pytest.raises(ValueError, match="fixed production: period 0"):
        planning.optimize_schedule(bm, dps, start, flow.FlowParams(), OBJ,
                                   max_rate=c, **kw)  # fmt: skip
    with pytest.raises(ValueError, match="replicates=1"):
        planning.optimize_schedule(bm, dps, start, flow.FlowParams(), OBJ,
                                   replicates=1, **kw)  # fmt: skip
    with pytest.raises(ValueError, match="max_rate: shape"):
        planning.optimize_schedule(bm, dps, start, flow.FlowParams(), OBJ,
                                   max_rate=np.ones(3), **kw)  # fmt: skip
    with pytest.raises(ValueError, match="MetalValue.price=-1.0"):
        planning.MetalValue("cu", price=-1.0)
    with pytest.raises(ValueError, match="MetalValue.grade='zn'"):
        planning.optimize_schedule(bm, dps, start, flow.FlowParams(),
                                   planning.MetalValue("zn", 1.0), steps=1,
                                   replicates=2, **kw)  # fmt: skip
