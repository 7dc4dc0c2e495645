"""Unbiased gradients of expected flow outputs: the score-function estimator.

Every output of the automaton is piecewise constant in the rule's parameters (a small
change of n or m changes no random choice until one flips), so its pathwise
derivative is 0 almost everywhere: ``jax.grad`` through the kernel raises
:class:`~jaxcave.flow.PathwiseGradientError` instead of returning that 0. What a
calibration needs is the derivative of the *expected* output, and that is

    d/dtheta E[L] = E[L * d/dtheta log P(trajectory)]

(the likelihood-ratio, or score-function, identity). The trajectory's probability is
the product of Eq. 4's probabilities over every random choice the rule makes, so
its log-derivative is the sum over choices of closed forms,

    d/dn log p_j = -ln d_j + sum_k p_k ln d_k,
    d/dm log p_j = -ln d50_j + sum_k p_k ln d50_k,

which both kernels accumulate as ``FlowState.score`` (float (2,)). The threshold
(Eqs. 2-3) is deterministic given the grid and contributes nothing; being an
integer it has no gradient (search it).

The estimator averages ``(L_i - b_i) * score_i`` over replicates with the baseline
``b_i`` the mean loss of the *other* replicates (leave-one-out): ``b_i`` does not
depend on replicate ``i``, so the estimate stays unbiased, and subtracting it
removes most of the variance that ``L * score`` has when the loss is far from 0.
"""

from __future__ import annotations

from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import BlockModel, Drawpoints, FlowParams
from ._state import FlowState, replicate, replicate_axes

__all__ = ["expected_grad", "score_function_estimate", "with_score"]


def score_function_estimate(losses, scores, *, baseline: str = "loo"):
    """Score-function estimate of d E[L] / d(n, m) from replicate losses and scores.

    Args:
        losses: per-replicate loss, ``(R,)``.
        scores: per-replicate score ``(R, 2)`` (``FlowState.score`` of each
            replicate, minus the score of the starting state if the run resumed
            from one), columns ``[d/dn, d/dm] log P``. The runs must have been
            made with ``FlowParams(..., score=True)`` (:func:`with_score`): with
            the default ``score=False`` the score stays 0 and so would the
            estimate.
        baseline: ``"loo"`` (leave-one-out mean of the other replicates' losses;
            default) or ``"none"`` (plain ``L * score``, higher variance).

    Returns:
        ``(mean_loss, grad, stderr)``: the ensemble mean loss (), the gradient
        estimate ``(2,)`` = ``[d/dn, d/dm] E[L]`` and its standard error ``(2,)``
        (sample standard deviation of the per-replicate terms / sqrt(R)).
    """
    L = jnp.asarray(losses)
    S = jnp.asarray(scores)
    if L.ndim != 1 or S.shape != (L.shape[0], 2):
        raise ValueError(
            f"score_function_estimate: expected losses (R,) and scores (R, 2), got "
            f"{L.shape} and {S.shape}"
        )
    R = L.shape[0]
    if R < 2:
        raise ValueError(
            f"score_function_estimate: need at least 2 replicates for the baseline "
            f"and the standard error, got {R}"
        )
    L = L.astype(S.dtype)
    if baseline == "loo":
        b = (jnp.sum(L) - L) / (R - 1)
    elif baseline == "none":
        b = jnp.zeros_like(L)
    else:
        raise ValueError(f"baseline={baseline!r}: expected 'loo' or 'none'")
    terms = (L - b)[:, None] * S
    grad = jnp.mean(terms, axis=0)
    se = jnp.std(terms, axis=0, ddof=1) / np.sqrt(R)
    return jnp.mean(L), grad, se


def with_score(params: FlowParams) -> FlowParams:
    """``params`` with ``score=True`` (the same n, m, threshold, order and
    draw count).

    ``FlowParams.score`` defaults to False: runs that estimate no gradient skip
    the score's work. The estimators call this on the parameters they are given,
    so a caller never has to; a caller of :func:`score_function_estimate` on its
    own runs uses it (or passes ``score=True``) before simulating.
    """
    if params.score:
        return params
    # score is a static field, which eqx.tree_at cannot replace: rebuild
    return FlowParams(
        params.n,
        params.m,
        params.threshold,
        params.order,
        score=True,
        draw_count=params.draw_count,
    )


def _as_params(params: FlowParams, g) -> FlowParams:
    # tree_at: a gradient may be negative, which FlowParams' own checks reject
    return eqx.tree_at(lambda p: (p.n, p.m), params, (g[0], g[1]))


def _loss_of(loss, states, history, i):
    """``loss`` of replicate ``i`` of an ensemble's states and history."""
    one = jax.tree.map(lambda x: x[i], history)
    return jnp.asarray(loss(replicate(states, i), one))


def ensemble_losses(
    loss, params, keys, block_model, drawpoints, schedule, *, states=None,
    batch_size=None, vmap_loss=True, backend="jax",
):  # fmt: skip
    """The ensemble of an estimator, in batches of ``batch_size`` keys: yields
    ``(start states or None, final states, history, loss per replicate)`` per
    batch (``loss(state, history)`` of each replicate, vmapped or in a loop)."""
    from ._simulate import simulate_ensemble

    R = keys.shape[0]
    bs = R if batch_size is None else int(batch_size)
    if bs < 1:
        raise ValueError(f"batch_size={batch_size!r}: expected an integer >= 1")
    for a in range(0, R, bs):
        k = keys[a : a + bs]
        st0 = None if states is None else replicate(states, slice(a, a + bs))
        st, hist = simulate_ensemble(
            block_model, drawpoints, schedule, params, keys=k, states=st0,
            progress=False, backend=backend,
        )  # fmt: skip
        if vmap_loss:
            lo = jax.vmap(loss, in_axes=(replicate_axes(st), 0))(st, hist)
        else:
            lo = jnp.stack([_loss_of(loss, st, hist, i) for i in range(k.shape[0])])
        yield st0, st, hist, jnp.asarray(lo)


def expected_grad(
    loss: Callable[[FlowState, object], jax.Array],
    params: FlowParams,
    keys: jax.Array,
    block_model: BlockModel,
    drawpoints: Drawpoints,
    schedule,
    *,
    states: FlowState | None = None,
    backend: str = "jax",
    batch_size: int | None = None,
    vmap_loss: bool = True,
    baseline: str = "loo",
) -> tuple[jax.Array, FlowParams, FlowParams]:
    """Mean loss and an unbiased estimate of its gradient in ``FlowParams`` (n, m).

    Runs one replicate per key (:func:`simulate_ensemble`), evaluates
    ``loss(final_state, history)`` per replicate and combines it with each
    replicate's score (:func:`score_function_estimate`).

    Args:
        loss: ``loss(state, history) -> scalar`` of one replicate (its final
            :class:`FlowState` and :class:`PeriodRecord` history stacked over
            periods). It must depend on the parameters only through the run.
        params: the rule parameters where the gradient is taken. The runs
            accumulate the score whatever ``params.score`` says (it is switched
            on here: :func:`with_score`), so ``FlowParams(4.0, 0.0)`` works as
            it is; the returned pytrees carry ``score=True``.
        keys: ``(R,)`` keys, R >= 2 (a few hundred for a useful standard error).
        block_model, drawpoints, schedule: as :func:`simulate`.
        states: resume from these batched states (leading axis R); their score
            so far is subtracted (the expectation is conditional on them).
        backend: ``"jax"``, ``"native"`` or ``"auto"`` (both kernels accumulate the
            score of their own processing order).
        batch_size: run the replicates in batches of this many (memory).
        vmap_loss: apply ``loss`` with ``jax.vmap`` (default); ``False`` calls it
            once per replicate in Python (for losses written in numpy).
        baseline: ``"loo"`` (default) or ``"none"``.

    Returns:
        ``(mean_loss, grad, stderr)``: ``grad`` and ``stderr`` are ``FlowParams``
        pytrees whose ``n`` and ``m`` hold d E[loss]/dn, d E[loss]/dm and their
        standard errors (``threshold`` is copied: an integer has no gradient).
    """

    # the estimate is built from each replicate's score: switch it on whatever
    # the caller's parameters say (FlowParams defaults to score=False, which only
    # saves work; the trajectory is the same)
    params = with_score(params)
    losses, scores = [], []
    for st0, st, _, lo in ensemble_losses(
        loss, params, keys, block_model, drawpoints, schedule, states=states,
        batch_size=batch_size, vmap_loss=vmap_loss, backend=backend,
    ):  # fmt: skip
        sc = st.score if st0 is None else st.score - st0.score
        losses.append(lo.reshape(-1))
        scores.append(sc)
    mean, g, se = score_function_estimate(
        jnp.concatenate(losses), jnp.concatenate(scores), baseline=baseline
    )
    return mean, _as_params(params, g), _as_params(params, se)
