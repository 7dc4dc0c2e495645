"""``FlowParams.score``: a period that skips the score makes the same trajectory.

The score (d/dn, d/dm log P of every random choice) is bookkeeping beside the rule:
it draws no random number and writes nothing the rule reads. So with
``score=False`` every field of the state and of the period records must be the
same, bit for bit, as with ``score=True`` under the same key, and only the score
is left as it was. Checked for both processing orders on both backends, with the
JAX sequential kernel's two paths (m = 0 with threshold 1; m > 0 with threshold
2) and the native sequential kernel's three (m > 0; m = 0, which without the score
reads only each move's proposed cell, with one d50 and with several, thresholds 1
and 2). ``score=False`` is the default; ``expected_grad`` switches the score on for
parameters without it, and gives what it gives for the same parameters with it.
"""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import test_flow_simulate as sim

from jaxcave import flow
from jaxcave.flow._model import FlowParams

needs_native = pytest.mark.skipif(
    not flow.native_available(), reason="the native flow kernel was not built"
)

CASES = [
    ("sequential", "jax", 0.0, 1, False),
    ("sequential", "jax", 1.0, 2, False),
    ("sweep", "jax", 1.0, 2, False),
    pytest.param("sequential", "native", 1.0, 2, False, marks=needs_native),
    pytest.param("sequential", "native", 0.0, 1, False, marks=needs_native),
    pytest.param("sequential", "native", 0.0, 2, False, marks=needs_native),
    pytest.param("sequential", "native", 0.0, 1, True, marks=needs_native),
    pytest.param("sweep", "native", 1.0, 2, False, marks=needs_native),
]


@pytest.mark.parametrize(("order", "backend", "m", "threshold", "one_d50"), CASES)
def test_score_false_is_the_same_trajectory(order, backend, m, threshold, one_d50):
    bm, dps, sched = sim._random_model(2, one_d50=one_d50)
    kw = dict(key=jax.random.key(4), progress=False, backend=backend)
    on = FlowParams(3.0, m, threshold, order=order, score=True)
    off = FlowParams(3.0, m, threshold, order=order)  # the default: no score
    assert off.score is False
    a_st, a_h = flow.simulate(bm, dps, sched, on, **kw)
    b_st, b_h = flow.simulate(bm, dps, sched, off, **kw)
    assert int(np.asarray(a_h.moves).sum()) > 0
    # the score was accumulated with it on (d/dn is nonzero whenever a move had
    # a choice; d/dm only with several d50), and left at the initial 0 with it off
    assert np.asarray(a_st.score)[0] != 0
    assert (np.asarray(a_st.score)[1] == 0) == (one_d50 and m == 0.0)
    np.testing.assert_array_equal(np.asarray(b_st.score), 0.0)
    same = lambda x, y: np.testing.assert_array_equal(np.asarray(x), np.asarray(y))  # noqa: E731
    a_rest = eqx.tree_at(lambda s: s.score, a_st, b_st.score)
    jax.tree.map(same, eqx.filter(a_rest, eqx.is_array), eqx.filter(b_st, eqx.is_array))
    jax.tree.map(same, a_h, b_h)


def test_score_option_is_validated_static_and_survives_rebuilds():
    with pytest.raises(ValueError, match=r"FlowParams.score='no'.*True or False"):
        FlowParams(4.0, 0.0, score="no")
    assert FlowParams(4.0, 0.0, score=np.bool_(False)).score is False
    p = FlowParams(3.0, 0.5, 2, order="sequential", score=False)
    assert jax.tree.leaves(p) == [p.n, p.m]  # static: not a leaf, not traced
    assert jax.jit(lambda q: q)(p).score is False
    q = eqx.tree_at(lambda q: q.n, p, jnp.asarray(5.0))
    assert (q.score, q.order, q.threshold) == (False, "sequential", 2)
    arr, static = eqx.partition(p, eqx.is_array)
    assert eqx.combine(arr, static).score is False


def test_expected_grad_switches_the_score_on():
    """Default parameters (no score) give the estimate of the same parameters with
    the score, exactly (the same keys, the same runs), and a nonzero d/dn: the
    score was accumulated, not left at 0."""
    bm, dps, sched = sim._random_model(0)
    keys = jax.random.split(jax.random.key(0), 4)
    loss = lambda st, h: jnp.sum(h.tonnes_by_material[:, :, 0])  # noqa: E731
    off = FlowParams(3.0, 0.5)
    assert off.score is False and flow.with_score(off).score is True
    assert flow.with_score(off).order == off.order == "sequential"
    a = flow.expected_grad(loss, off, keys, bm, dps, sched)
    b = flow.expected_grad(loss, FlowParams(3.0, 0.5, score=True), keys, bm, dps, sched)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert float(a[1].n) != 0.0 and float(a[2].n) > 0.0
