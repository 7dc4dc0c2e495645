"""Gradients of expected flow outputs with respect to the draw schedule.

Under ``FlowParams(draw_count="bernoulli")`` (:mod:`jaxcave.flow._count`) the cells
drawpoint d draws in period p are ``N = floor(x) + Bernoulli(frac)``, ``x`` its
tonnes owed over its next cell's tonnes: a random whole number whose mean is the
tonnes. The expected outcome is then a continuous, piecewise-smooth function of the
schedule ``t`` (tonnes, (P, D)), and by the score-function identity

    d E[L] / d t_pd = E[L * d/dt_pd log P(trajectory)] = E[L * S_pd],

where only the count of period p at drawpoint d depends on ``t_pd`` directly (the
kernel's moves, the next cell's tonnes and the carried tonnes are functions of the
run so far), so ``S_pd`` is that count's own score, recorded per period as
``PeriodRecord.schedule_score``.

Causality (less variance, still unbiased): a count cannot change what was drawn
before it, and its score has mean 0 given the run so far, so when the loss is a sum
of per-period terms ``L = sum_q l_q`` the term of ``S_pd`` is ``sum_{q >= p} l_q``
(the "reward to go") instead of the whole sum. :func:`schedule_grad` uses it when the
loss returns one value per period.

As in :func:`jaxcave.flow.expected_grad` each replicate's term is centred on the
leave-one-out mean of the others (a baseline independent of the replicate: unbiased).
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from ._model import BlockModel, Drawpoints, FlowParams, make_schedule
from ._state import FlowState

__all__ = ["schedule_grad", "schedule_score_estimate"]


def schedule_score_estimate(losses, scores, *, baseline: str = "loo"):
    """Score-function estimate of d E[L] / d t from replicate losses and scores.

    Args:
        losses: per-replicate loss ``(R,)``, or per-replicate and period ``(R,
            P)`` terms whose sum over periods is the loss (then the score of
            period p multiplies the terms of periods p onwards only: module
            docstring).
        scores: ``PeriodRecord.schedule_score`` of each replicate, ``(R, P, D)``
            (runs made with ``FlowParams(draw_count="bernoulli")``; otherwise
            they are 0, and so would the estimate be).
        baseline: ``"loo"`` (leave-one-out mean of the other replicates;
            default) or ``"none"``.

    Returns:
        ``(mean_loss, grad, stderr)``: the ensemble mean of the loss (), the
        gradient ``d E[L] / d t`` in loss units per tonne ``(P, D)`` and its
        standard error ``(P, D)`` (sample standard deviation of the replicate
        terms / sqrt(R)).
    """
    L = jnp.asarray(losses)
    S = jnp.asarray(scores)
    if S.ndim != 3 or L.shape not in ((S.shape[0],), S.shape[:2]):
        raise ValueError(
            f"schedule_score_estimate: expected scores (R, P, D) and losses (R,) "
            f"or (R, P), got scores {S.shape} and losses {L.shape}"
        )
    R = S.shape[0]
    if R < 2:
        raise ValueError(
            f"schedule_score_estimate: need at least 2 replicates for the baseline "
            f"and the standard error, got {R}"
        )
    L = L.astype(S.dtype)
    if L.ndim == 1:
        total = L
        togo = jnp.broadcast_to(L[:, None], S.shape[:2])
    else:
        total = jnp.sum(L, axis=1)
        # the terms of periods p onwards: a reversed cumulative sum
        togo = jnp.flip(jnp.cumsum(jnp.flip(L, axis=1), axis=1), axis=1)
    if baseline == "loo":
        b = (jnp.sum(togo, axis=0, keepdims=True) - togo) / (R - 1)
    elif baseline == "none":
        b = jnp.zeros_like(togo)
    else:
        raise ValueError(f"baseline={baseline!r}: expected 'loo' or 'none'")
    terms = (togo - b)[:, :, None] * S
    grad = jnp.mean(terms, axis=0)
    se = jnp.std(terms, axis=0, ddof=1) / np.sqrt(R)
    return jnp.mean(total), grad, se


def schedule_grad(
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
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Mean loss and an unbiased estimate of its gradient in the schedule's tonnes.

    Runs one replicate per key (:func:`simulate_ensemble`) under the Bernoulli
    count, evaluates ``loss(final_state, history)`` per replicate and combines it
    with each replicate's ``history.schedule_score``
    (:func:`schedule_score_estimate`).

    Args:
        loss: ``loss(state, history)`` of one replicate: a scalar, or ``(P,)``
            per-period terms whose sum is the loss (lower variance: module
            docstring). It must depend on the schedule only through the run.
        params: the rule, with ``draw_count="bernoulli"`` (the gradient is of the
            expected outcome under that count; the default count's outcomes are
            step functions of the tonnes).
        keys: ``(R,)`` keys, R >= 2 (hundreds to thousands: the standard error
            is returned).
        block_model, drawpoints: as :func:`simulate`.
        states: resume from these batched states (leading axis R, e.g. from
            :func:`batch_states` or an earlier ensemble); the gradient is then of
            the expectation given them, in the tonnes of the remaining schedule.
        schedule: tonnes ``(P, D)`` (or a mapping, :func:`make_schedule`) where
            the gradient is taken. At tonnes owed that are a whole number of cells
            the count is certain and that period's term is 0 (the expected loss
            has a kink there).
        backend: ``"jax"``, ``"native"`` or ``"auto"`` (the count is drawn before
            either kernel, the same in both).
        batch_size: run the replicates in batches of this many (memory).
        vmap_loss: apply ``loss`` with ``jax.vmap`` (default); ``False`` calls it
            once per replicate in Python.
        baseline: ``"loo"`` (default) or ``"none"``.

    Returns:
        ``(mean_loss, grad, stderr)``: the mean loss (summed over periods for a
        per-period loss), ``d E[loss] / d t`` in loss units per tonne ``(P, D)``
        and its standard error ``(P, D)``.
    """
    from ._grad import ensemble_losses

    if params.draw_count != "bernoulli":
        raise ValueError(
            f"schedule_grad: params.draw_count={params.draw_count!r}; expected "
            "'bernoulli' (the gradient is of the expected outcome under the "
            "Bernoulli cell count: pass FlowParams(..., draw_count='bernoulli'))"
        )
    sched = make_schedule(drawpoints, schedule)
    losses, scores = [], []
    for _, _, hist, lo in ensemble_losses(
        loss, params, keys, block_model, drawpoints, sched, states=states,
        batch_size=batch_size, vmap_loss=vmap_loss, backend=backend,
    ):  # fmt: skip
        if lo.shape[1:] not in ((), (sched.shape[0],)):
            raise ValueError(
                f"schedule_grad: loss returned shape {lo.shape[1:]} per replicate; "
                f"expected () or one value per period ({sched.shape[0]},)"
            )
        losses.append(lo)
        scores.append(hist.schedule_score)
    return schedule_score_estimate(
        jnp.concatenate(losses), jnp.concatenate(scores), baseline=baseline
    )
