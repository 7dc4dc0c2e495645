"""Draw-schedule optimisation by stochastic gradients of the expected outcome.

:func:`optimize_schedule` maximises the expected value of an objective of the flow
(by default :class:`MetalValue`: the discounted value of metal drawn minus a
dilution penalty) over the tonnes of each drawpoint in each period. Each step runs a
fresh ensemble (new keys: the schedule is not fitted to one set of random numbers)
under the Bernoulli cell count, estimates the gradient with
:func:`jaxcave.flow.schedule_grad` (per-period objective terms: the causal, lower-
variance form), takes an optax step and projects the schedule back onto the
constraints: tonnes in ``[0, max_rate]`` and, with ``fixed_production``, each
period's total equal to the starting schedule's (the Euclidean projection onto a box
cut by a hyperplane, found by bisection on the hyperplane's multiplier).

The ``jaxcave optimize`` command (:mod:`jaxcave.runner._optimize`) runs it on a
scenario, with checkpoints through ``on_step`` / ``resume_from``
(:class:`OptimiserState`: step ``s`` draws its keys from ``fold_in(key, s)`` only,
so a resumed run repeats the uninterrupted one bit for bit). HOD limits and the
uniformity band are not constraints of this optimiser.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from tqdm import tqdm

from .. import flow

__all__ = [
    "MetalValue",
    "OptimiserState",
    "ScheduleOptimisation",
    "evaluate_schedule",
    "optimize_schedule",
    "project_schedule",
]


class MetalValue(eqx.Module):
    """Objective per period: value of the metal drawn minus a dilution penalty,
    discounted (currency units; one value per period, their sum is the objective).

    ``value_p = (price * grade_unit * sum_d tonnes_pd * grade_pd - dilution_penalty
    * diluent tonnes_p) / (1 + discount_rate)^p``.

    Args:
        grade: name of the block model attribute holding the grade.
        price: value per tonne of metal.
        grade_unit: tonnes of metal per tonne of rock per unit of grade (0.01
            for a grade in %).
        discount_rate: per period, >= 0.
        dilution_penalty: cost per tonne of diluent drawn, >= 0.
        diluent: material ids counted as diluent.
    """

    grade: str = eqx.field(static=True)
    price: float = eqx.field(static=True)
    grade_unit: float = eqx.field(static=True, default=0.01)
    discount_rate: float = eqx.field(static=True, default=0.0)
    dilution_penalty: float = eqx.field(static=True, default=0.0)
    diluent: tuple[int, ...] = eqx.field(static=True, default=())

    def __check_init__(self):
        for name in ("price", "grade_unit", "discount_rate", "dilution_penalty"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(
                    f"MetalValue.{name}={v!r}: expected a finite value >= 0"
                )

    def __call__(self, state: flow.FlowState, history) -> jax.Array:
        names = state.geometry.attribute_names
        if self.grade not in names:
            raise ValueError(
                f"MetalValue.grade={self.grade!r}: not an attribute of the block "
                f"model (attributes: {list(names)})"
            )
        a = names.index(self.grade)
        t = history.tonnes  # (P, D)
        g = jnp.where(t > 0, history.attributes[..., a], 0.0)
        metal = jnp.sum(t * g, axis=-1) * self.grade_unit
        dil = jnp.zeros_like(metal)
        for m in self.diluent:
            dil = dil + jnp.sum(history.tonnes_by_material[..., m], axis=-1)
        P = t.shape[0]
        disc = (1.0 + self.discount_rate) ** -jnp.arange(P, dtype=t.dtype)
        return (self.price * metal - self.dilution_penalty * dil) * disc


@dataclasses.dataclass(frozen=True)
class ScheduleOptimisation:
    """What :func:`optimize_schedule` returns.

    Attributes:
        schedule: the optimised tonnes ``(P, D)`` (numpy).
        initial: the starting schedule after projection ``(P, D)``.
        objective: ensemble mean objective at each step's schedule ``(steps,)``
            (each on its own fresh keys).
        objective_se: its standard error ``(steps,)``.
        grad_norm: norm of the gradient estimate at each step ``(steps,)``.
    """

    schedule: np.ndarray
    initial: np.ndarray
    objective: np.ndarray
    objective_se: np.ndarray
    grad_norm: np.ndarray


@dataclasses.dataclass(frozen=True)
class OptimiserState:
    """Where :func:`optimize_schedule` stands after ``step`` steps (what a
    checkpoint holds).

    Attributes:
        step: steps done.
        schedule: the projected tonnes after them ``(P, D)`` (numpy float).
        opt_state: the optax state (a pytree of arrays).
        initial: the projected starting schedule ``(P, D)``.
        objective, objective_se, grad_norm: per step done ``(step,)``.
    """

    step: int
    schedule: np.ndarray
    opt_state: object
    initial: np.ndarray
    objective: np.ndarray
    objective_se: np.ndarray
    grad_norm: np.ndarray


def project_schedule(y, upper, totals=None, iters: int = 100):
    """Euclidean projection of tonnes ``y`` (P, D) onto ``0 <= t <= upper`` and,
    with ``totals`` (P,), ``sum_d t_pd = totals_p``.

    The projection is ``clip(y - lam_p, 0, upper)`` with the multiplier ``lam_p``
    that meets the total (the sum is monotone in it: bisection, ``iters`` halvings
    of the bracket); a total above ``sum_d upper`` cannot be met and raises."""
    y = np.asarray(y, float)
    up = np.broadcast_to(np.asarray(upper, float), y.shape)
    if totals is None:
        return np.clip(y, 0.0, up)
    totals = np.asarray(totals, float)
    cap = up.sum(axis=1)
    bad = totals > cap * (1 + 1e-12)
    if np.any(bad):
        p = int(np.argmax(bad))
        raise ValueError(
            f"fixed production: period {p} needs {totals[p]!r} t but the maximum "
            f"rates allow {cap[p]!r} t; expected max_rate summing to at least the "
            "period's tonnes"
        )
    lo = (y - up).min(axis=1) - 1.0
    hi = y.max(axis=1) + 1.0
    for _ in range(iters):
        mid = 0.5 * (lo + hi)
        s = np.clip(y - mid[:, None], 0.0, up).sum(axis=1)
        big = s > totals  # too much drawn: raise the multiplier
        lo = np.where(big, mid, lo)
        hi = np.where(big, hi, mid)
    t = np.clip(y - 0.5 * (lo + hi)[:, None], 0.0, up)
    # the bisection leaves a residual of the bracket's width: put it where there is
    # room, so the totals hold to rounding
    for p in range(t.shape[0]):
        r = totals[p] - t[p].sum()
        room = np.where(r > 0, up[p] - t[p], t[p])
        if room.sum() > 0:
            t[p] += r * room / room.sum()
    return np.clip(t, 0.0, up)


def _bernoulli(params: flow.FlowParams) -> flow.FlowParams:
    # draw_count is static, which eqx.tree_at cannot replace: rebuild
    return flow.FlowParams(
        params.n,
        params.m,
        params.threshold,
        params.order,
        score=params.score,
        draw_count="bernoulli",
    )


def optimize_schedule(
    block_model: flow.BlockModel,
    drawpoints: flow.Drawpoints,
    schedule,
    params: flow.FlowParams,
    objective: Callable[[flow.FlowState, object], jax.Array],
    *,
    key: jax.Array,
    replicates: int = 200,
    steps: int = 30,
    learning_rate: float | None = None,
    max_rate=None,
    fixed_production: bool = True,
    optimizer: optax.GradientTransformation | None = None,
    backend: str = "jax",
    progress: bool | None = None,
    on_step: Callable[[OptimiserState], None] | None = None,
    resume_from: OptimiserState | None = None,
) -> ScheduleOptimisation:
    """Maximise ``E[objective]`` over the schedule's tonnes by projected stochastic
    gradient steps (module docstring).

    Args:
        block_model, drawpoints: as :func:`jaxcave.flow.simulate`.
        schedule: the starting tonnes ``(P, D)`` (or a mapping). Tonnes owed that
            are a whole number of cells give a zero gradient term (the count is
            certain there); start off such multiples.
        params: the flow rule; it is run with ``draw_count="bernoulli"``.
        objective: ``objective(state, history)`` of one replicate, to be
            maximised: a scalar or one value per period (``(P,)``, e.g.
            :class:`MetalValue`).
        key: random key; step s uses ``split(fold_in(key, s), replicates)``.
        replicates: ensemble size per step (>= 2).
        steps: gradient steps (>= 1).
        learning_rate: step size of the default optimiser, ``optax.adam``, in
            tonnes (default: a tenth of the lightest granular cell).
        max_rate: upper bound on tonnes per drawpoint per period: a scalar,
            ``(D,)`` or ``(P, D)`` (default: no bound beyond the period total
            with ``fixed_production``, else the starting schedule's largest
            value times 2).
        fixed_production: keep each period's total tonnes at the starting
            schedule's (default True).
        optimizer: an optax transformation instead of the default (it receives
            the gradient of the *negative* objective: optax minimises).
        backend: flow backend.
        progress: tqdm bar over steps.
        on_step: called with the :class:`OptimiserState` after every step (e.g.
            to write a checkpoint every K steps).
        resume_from: a state an earlier call with the same arguments handed to
            ``on_step``: the steps continue from it, with the same result as
            the uninterrupted call.

    Returns:
        :class:`ScheduleOptimisation`; evaluate ``schedule`` on fresh keys to
        compare it with the start (the step means are on the keys that moved it).
    """
    params = _bernoulli(params)
    t0 = flow.make_schedule(drawpoints, schedule)
    if int(replicates) < 2:
        raise ValueError(f"replicates={replicates!r}: expected an integer >= 2")
    if int(steps) < 1:
        raise ValueError(f"steps={steps!r}: expected an integer >= 1")
    totals = t0.sum(axis=1) if fixed_production else None
    if max_rate is None:
        upper = (
            np.broadcast_to(totals[:, None], t0.shape)
            if fixed_production
            else np.full(t0.shape, 2.0 * float(t0.max()))
        )
    else:
        upper = np.asarray(max_rate, float)
        try:
            upper = np.broadcast_to(upper, t0.shape)
        except ValueError:
            raise ValueError(
                f"max_rate: shape {upper.shape} does not broadcast to the "
                f"schedule's {t0.shape} (scalar, (D,) or (P, D) tonnes)"
            ) from None
        if np.any(~np.isfinite(upper) | (upper < 0)):
            raise ValueError("max_rate: expected finite tonnes >= 0 per period")
    if optimizer is None:
        if learning_rate is None:
            gran = np.asarray(block_model.granular)
            learning_rate = 0.1 * float(np.asarray(block_model.cell_tonnes)[gran].min())
        optimizer = optax.adam(float(learning_rate))
    t = project_schedule(t0, upper, totals)
    initial = t.copy()
    x = jnp.asarray(t)
    with jax.numpy_dtype_promotion("standard"):
        opt_state = optimizer.init(x)
    means, ses, norms = [], [], []
    first = 0
    if resume_from is not None:
        r = resume_from
        if not (0 <= r.step <= int(steps)) or np.shape(r.schedule) != t0.shape:
            raise ValueError(
                f"resume_from: step {r.step} of schedule shape "
                f"{np.shape(r.schedule)}; expected a step in 0..{int(steps)} of a "
                f"{t0.shape} schedule"
            )
        if not np.array_equal(r.initial, initial):
            raise ValueError(
                "resume_from: its starting schedule differs from this call's; "
                "expected a state of a call with the same schedule and limits"
            )
        first, x = int(r.step), jnp.asarray(r.schedule)
        opt_state = jax.tree.unflatten(
            jax.tree.structure(opt_state),
            [jnp.asarray(v) for v in jax.tree.leaves(r.opt_state)],
        )
        means, ses = list(r.objective), list(r.objective_se)
        norms = list(r.grad_norm)
    for s in tqdm(
        range(first, int(steps)),
        desc="schedule steps",
        initial=first,
        total=int(steps),
        disable=None if progress is None else not progress,
    ):
        keys = jax.random.split(jax.random.fold_in(key, s), int(replicates))
        vals, scores = _run(
            objective, params, keys, block_model, drawpoints, np.asarray(x), backend
        )
        _, g, _ = flow.schedule_score_estimate(vals, scores)
        tot = np.asarray(vals).reshape(vals.shape[0], -1).sum(axis=1)
        means.append(float(tot.mean()))
        ses.append(float(tot.std(ddof=1) / np.sqrt(tot.size)))
        norms.append(float(jnp.linalg.norm(g)))
        # optax minimises: the gradient of the negative objective
        # optax mixes Python floats with its int32 step count: not valid under
        # strict dtype promotion, so its update runs under the standard rules
        with jax.numpy_dtype_promotion("standard"):
            updates, opt_state = optimizer.update(-g, opt_state, x)
            x = optax.apply_updates(x, updates)
        x = jnp.asarray(project_schedule(np.asarray(x), upper, totals))
        if on_step is not None:
            on_step(
                OptimiserState(
                    step=s + 1,
                    schedule=np.asarray(x),
                    opt_state=opt_state,
                    initial=initial,
                    objective=np.asarray(means),
                    objective_se=np.asarray(ses),
                    grad_norm=np.asarray(norms),
                )
            )
    return ScheduleOptimisation(
        schedule=np.asarray(x),
        initial=initial,
        objective=np.asarray(means),
        objective_se=np.asarray(ses),
        grad_norm=np.asarray(norms),
    )


def _run(objective, params, keys, block_model, drawpoints, sched, backend):
    """Per-replicate objective values ((R,) or (R, P)) and schedule scores."""
    st, h = flow.simulate_ensemble(
        block_model, drawpoints, sched, params, keys=keys, progress=False,
        backend=backend,
    )  # fmt: skip
    vals = jax.vmap(objective, in_axes=(flow.replicate_axes(st), 0))(st, h)
    return vals, h.schedule_score


def evaluate_schedule(
    block_model: flow.BlockModel,
    drawpoints: flow.Drawpoints,
    schedule,
    params: flow.FlowParams,
    objective: Callable[[flow.FlowState, object], jax.Array],
    *,
    keys: jax.Array,
    backend: str = "jax",
) -> tuple[np.ndarray, float, float]:
    """Objective of ``schedule`` on the replicates of ``keys`` (e.g. keys the
    optimisation never saw), with ``params`` as given: ``draw_count="bernoulli"``
    as :func:`optimize_schedule` runs it, or the default count, as a planner's
    run of the schedule draws it (the Bernoulli count's rounding noise is part
    of what an optimisation under it sees). Returns ``(values (R,), mean,
    standard error)``, a per-period objective summed over periods."""
    sched = flow.make_schedule(drawpoints, schedule)
    vals, _ = _run(objective, params, keys, block_model, drawpoints, sched, backend)
    v = np.asarray(vals).reshape(keys.shape[0], -1).sum(axis=1)
    return v, float(v.mean()), float(v.std(ddof=1) / np.sqrt(v.size))
