"""Gradient-based fitting of parameter pytrees, with constraint transforms.

Two drivers share one parametrisation (``_Problem``):

- :func:`least_squares`: Levenberg-Marquardt (optimistix) on a residual vector,
  the natural choice for the thesis's sum-of-squares calibrations (Paper 1 Eq. 8,
  Paper 4 Eq. 6).
- :func:`minimise`: any optax optimiser on a scalar loss, with a loss history.

Both return a :class:`FitResult` that says whether the fit converged; one that did
not also raises a :class:`ConvergenceWarning` so it cannot pass unnoticed.

Trial steps and the library's checks. jaxcave's models check their values inside
``jit`` (``equinox.error_if``, :mod:`jaxcave._validate`), which is what a user
calling them wants, but an optimiser probes: a trial step may land where a model is
not defined (e.g. a BCCM rate so large that the plug-flow solution overflows), and a
check raised there would abort the whole fit. So both drivers trace the objective
with the traced checks off (:func:`jaxcave.jit_checks`) and treat a trial point
whose residuals or loss are not finite as a failed step: ``least_squares`` replaces
its non-finite residuals by a finite penalty far above the starting residuals, so
Levenberg-Marquardt rejects the step and shortens its trust region; ``minimise``
goes back to the last good point and halves its step. The start and the final
solution are evaluated eagerly with every check on: a fit that starts or ends where
the model is not valid raises :class:`InvalidFitError` naming the parameters.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx

from .._validate import jit_checks
from ._transforms import constrain, fixed_mask, unconstrain


class ConvergenceWarning(UserWarning):
    """A fit stopped without meeting its convergence criterion."""


class InvalidFitError(ValueError):
    """A fit started or ended at parameters where the model is not valid (its
    residuals or loss are not finite, or one of its checks fails)."""


#: Non-finite residuals of a trial point become this many times
#: ``1 + ||r_start||`` (each), so the trial loss is at least 1e6 times the
#: starting loss (and every accepted loss is below that): LM rejects the step.
PENALTY_FACTOR = 1e3


class FitResult(eqx.Module):
    """Outcome of a fit.

    Attributes:
        params: fitted parameters, constrained, same structure as the start.
        loss: final sum of squared residuals (``least_squares``) or scalar loss.
        n_steps: optimiser steps taken.
        converged: whether the stopping criterion was met.
        message: the solver's reason for stopping.
        history: loss per step (``minimise``), or ``None``.
    """

    params: Any
    loss: float
    n_steps: int
    converged: bool
    message: str
    history: np.ndarray | None = None

    def report(self) -> str:
        """A one-paragraph human-readable summary."""
        state = "converged" if self.converged else "DID NOT CONVERGE"
        return (
            f"Fit {state} after {self.n_steps} steps: loss = {self.loss:.6g}. "
            f"Solver: {self.message}"
        )


class _Problem(eqx.Module):
    """Fitted (unconstrained) leaves, the held ones, and the way back."""

    transforms: Any
    static: Any

    def params(self, diff):
        return constrain(eqx.combine(diff, self.static), self.transforms)


class _Reparametrised(eqx.Module):
    """``residuals`` in the unconstrained coordinates.

    A module rather than a closure: optimistix compiles per distinct function, and a
    fresh closure per call would re-trace every fit; this one compares equal across
    calls with the same ``residuals`` and transforms, so repeated fits (multi-start,
    bootstrap, sweeps) reuse the compiled solver.
    """

    residuals: Callable
    problem: _Problem

    def __call__(self, diff, args):
        return self.residuals(self.problem.params(diff), args)


# trial points of the running least-squares solve that were penalised (counted
# on the host by a callback: optimistix keeps no history of rejected steps)
_PENALISED = [0]


def _count_penalised(bad) -> None:
    if bad:
        _PENALISED[0] += 1


class _Penalised(eqx.Module):
    """``fn`` with non-finite residuals replaced by the penalty carried in
    ``args = (args, penalty)`` (an array, so a new penalty does not recompile)."""

    fn: _Reparametrised

    def __call__(self, diff, args):
        args, penalty = args
        r = jnp.asarray(self.fn(diff, args))
        ok = jnp.isfinite(r)
        jax.debug.callback(_count_penalised, ~jnp.all(ok))
        return jnp.where(ok, r, penalty.astype(r.dtype))


#: Relative length of the downhill probe step of :func:`_at_edge`.
EDGE_PROBE = 1e-6


def _at_edge(objective, diff, args) -> bool:
    """Whether a step of ``EDGE_PROBE * (1 + |diff|)`` down the gradient of the
    scalar ``objective`` from ``diff`` (unconstrained) leaves the region where it
    is finite: the solver stopped at the edge of the model's range (its trial
    steps beyond were rejected until they were too short to matter), not at a
    minimum."""
    with jit_checks(False):
        g = _grad_jit(objective, diff, args)
        flat_g = jnp.concatenate([jnp.ravel(x) for x in jax.tree.leaves(g)])
        norm = jnp.sqrt(jnp.sum(flat_g**2))
        if not (bool(jnp.isfinite(norm)) and float(norm) > 0):
            return False
        size = jnp.sqrt(sum(jnp.sum(x**2) for x in jax.tree.leaves(diff)))
        h = EDGE_PROBE * (1.0 + size) / norm
        probe = jax.tree.map(lambda x, gx: x - h.astype(x.dtype) * gx, diff, g)
        return not bool(jnp.isfinite(_value_jit(objective, probe, args)))


class _SumSquares(eqx.Module):
    fn: _Reparametrised

    def __call__(self, diff, args):
        return 0.5 * jnp.sum(jnp.asarray(self.fn(diff, args)) ** 2)


@eqx.filter_jit
def _grad_jit(objective, diff, args):
    return jax.grad(objective)(diff, args)


@eqx.filter_jit
def _value_jit(objective, diff, args):
    return objective(diff, args)


_EDGE_MESSAGE = (
    "stopped at the edge of the region where the model is finite (a step of "
    f"{EDGE_PROBE:g} relative downhill is not; trial steps beyond were rejected): "
    "not a minimum; try another start, bounds or parametrisation"
)


def _describe(params) -> str:
    """``path=value`` for the leaves of ``params`` (short), for messages."""
    parts = []
    for path, x in jax.tree_util.tree_flatten_with_path(params)[0]:
        a = np.asarray(x)
        v = f"{a.item():.6g}" if a.size == 1 else f"array{a.shape}"
        parts.append(f"{jax.tree_util.keystr(path) or 'params'}={v}")
    text = ", ".join(parts)
    return text if len(text) <= 300 else text[:297] + "..."


def _checked(evaluate, problem: _Problem, diff, where: str, what: str):
    """``evaluate()`` eagerly with every check on; :class:`InvalidFitError` when a
    check fails or the value is not finite (``where``: "start" or "end")."""
    params = problem.params(diff)
    verb = "starts" if where == "start" else "ended"
    try:
        with jit_checks(True):
            value = jnp.asarray(evaluate())
    except (ValueError, RuntimeError) as e:
        why = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InvalidFitError(
            f"the fit {verb} where the model is not valid ({why}); parameters: "
            f"{_describe(params)}"
        ) from None
    if not bool(jnp.all(jnp.isfinite(value))):
        raise InvalidFitError(
            f"the fit {verb} where the {what} is not finite; parameters: "
            f"{_describe(params)}"
        )
    return value


def _setup(params0, transforms):
    u0 = unconstrain(params0, transforms)
    u0 = jax.tree_util.tree_map(jnp.asarray, u0)
    diff0, static = eqx.partition(u0, fixed_mask(transforms))
    if not jax.tree_util.tree_leaves(diff0):
        raise ValueError("nothing to fit: every parameter is Fixed")
    return diff0, _Problem(transforms, static)


def _finish(result: FitResult) -> FitResult:
    if not result.converged:
        warnings.warn(result.report(), ConvergenceWarning, stacklevel=3)
    return result


def least_squares(
    residuals: Callable[[Any, Any], jax.Array],
    params0,
    transforms,
    args=None,
    *,
    rtol: float = 1e-8,
    atol: float = 1e-8,
    max_steps: int = 200,
    solver: optx.AbstractLeastSquaresSolver | None = None,
) -> FitResult:
    """Minimise ``sum(residuals(params, args)**2)`` by Levenberg-Marquardt.

    Args:
        residuals: ``(params, args) -> 1-D array``; pure and differentiable.
        params0: starting parameters (strictly inside their constraints).
        transforms: a tree of transforms matching ``params0``
            (see :func:`transforms_like`); :class:`Fixed` leaves are not fitted.
        args: data passed through to ``residuals``.
        rtol, atol: optimistix step/function tolerances.
        max_steps: the most iterations before giving up (reported, not raised).
        solver: an optimistix least-squares solver to use instead of
            ``LevenbergMarquardt(rtol, atol)``.

    Returns:
        A :class:`FitResult`. Raises :class:`InvalidFitError` when the start or
        the solution is not a valid model (module docstring); a trial step
        there is rejected instead.
    """
    diff0, problem = _setup(params0, transforms)
    fn = _Reparametrised(residuals, problem)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol) if solver is None else solver
    r0 = _checked(lambda: fn(diff0, args), problem, diff0, "start", "residual vector")
    penalty = PENALTY_FACTOR * (1.0 + jnp.sqrt(jnp.sum(r0**2)))
    # traced without the library's checks: a trial step where the model is not
    # defined is a rejected step (the penalty), not an aborted fit
    _PENALISED[0] = 0
    with jit_checks(False):
        sol = optx.least_squares(
            _Penalised(fn), solver, diff0, args=(args, penalty),
            max_steps=max_steps, throw=False,
        )  # fmt: skip
    jax.effects_barrier()  # every callback of the solve has run
    penalised = _PENALISED[0]
    final = _checked(
        lambda: fn(sol.value, args), problem, sol.value, "end", "residual vector"
    )
    converged = bool(sol.result == optx.RESULTS.successful)
    message = "successful" if converged else str(optx.RESULTS[sol.result])
    if penalised and converged and _at_edge(_SumSquares(fn), sol.value, args):
        converged, message = False, _EDGE_MESSAGE
    if penalised:
        message += f" ({penalised} trial points outside the model's range rejected)"
    return _finish(
        FitResult(
            params=problem.params(sol.value),
            loss=float(jnp.sum(final**2)),
            n_steps=int(sol.stats["num_steps"]),
            converged=converged,
            message=message,
        )
    )


def minimise(
    loss: Callable[[Any, Any], jax.Array],
    params0,
    transforms,
    args=None,
    *,
    optimiser: optax.GradientTransformation | None = None,
    steps: int = 500,
    rtol: float = 1e-6,
    gtol: float = 1e-8,
    atol: float = 0.0,
) -> FitResult:
    """Minimise a scalar ``loss(params, args)`` with an optax optimiser.

    Runs ``steps`` iterations inside one compiled ``lax.scan`` and records the loss
    at every step. Converged means the loss changed by less than ``rtol`` (relative)
    over the last tenth of the run, or the gradient norm fell below ``gtol``, or the
    loss itself fell below ``atol`` (for losses whose optimum is zero).

    Args:
        loss: ``(params, args) -> scalar``; pure and differentiable.
        params0, transforms, args: as for :func:`least_squares`.
        optimiser: an optax transformation (default ``optax.adam(1e-2)``).
        steps: number of iterations.
        rtol, gtol, atol: convergence thresholds (see above).

    Returns:
        A :class:`FitResult` with ``history`` the loss per step (of the last
        point where the loss and its gradient were finite). Raises
        :class:`InvalidFitError` when the start, or both the final point and the
        last good one, are not a valid model (module docstring).
    """
    if steps < 10:
        raise ValueError(f"steps: expected >= 10, got {steps}")
    diff0, problem = _setup(params0, transforms)
    optimiser = _DEFAULT_OPTIMISER if optimiser is None else optimiser
    fn = _Reparametrised(loss, problem)
    _checked(lambda: fn(diff0, args), problem, diff0, "start", "loss")
    # optax's own bias correction mixes a Python float with an int32 step count,
    # which strict dtype promotion rejects; the update itself is dtype-preserving.
    # Traced without the library's checks: a step into a region where the model
    # is not defined is undone (module docstring), not an aborted fit.
    with jax.numpy_dtype_promotion("standard"), jit_checks(False):
        diff, last_good, values, gnorms, rejected = _minimise_scan(
            fn, optimiser, steps, diff0, args
        )
    rejected = int(rejected)
    try:
        final = float(_checked(lambda: fn(diff, args), problem, diff, "end", "loss"))
    except InvalidFitError:
        # the last update left the valid region: the last point evaluated there
        diff = last_good
        final = float(_checked(lambda: fn(diff, args), problem, diff, "end", "loss"))
    history = np.asarray(values)
    window = history[-max(steps // 10, 2) :]
    change = abs(window[-1] - window[0]) / max(abs(final), 1e-300)
    converged = bool(change < rtol or float(gnorms[-1]) < gtol or final < atol)
    message = (
        f"relative loss change {change:.3g} over the last {len(window)} steps, "
        f"gradient norm {float(gnorms[-1]):.3g}"
    )
    if rejected and converged and _at_edge(fn, diff, args):
        converged, message = False, _EDGE_MESSAGE
    if rejected:
        message += f" ({rejected} steps outside the model's range undone)"
    return _finish(
        FitResult(
            params=problem.params(diff),
            loss=final,
            n_steps=steps,
            converged=converged,
            message=message,
            history=history,
        )
    )


# one default instance, so repeated calls with the default reuse the compiled scan
_DEFAULT_OPTIMISER = optax.adam(1e-2)


def _select(ok, a, b):
    return jax.tree.map(lambda x, y: jnp.where(ok, x, y), a, b)


@eqx.filter_jit
def _minimise_scan(fn, optimiser, steps, diff, args):
    """``steps`` optimiser steps. A point whose loss or gradient is not finite is
    not taken: the next point is the last good one plus half the step that led
    away from it (halved again while it fails, doubled back towards the full step
    after each good point), and the optimiser state is left as it was there.

    Returns the final point, the last good point, per step the loss of the last
    good point and its gradient norm, and the number of points not taken."""
    value_and_grad = jax.value_and_grad(fn)
    v0 = jnp.asarray(fn(diff, args))
    zero = jax.tree.map(jnp.zeros_like, diff)

    def step(carry, _):
        x, state, good, good_step, good_v, good_g, scale, n_bad = carry
        value, grad = value_and_grad(x, args)
        ok = jnp.isfinite(value) & jnp.all(
            jnp.stack([jnp.all(jnp.isfinite(g)) for g in jax.tree.leaves(grad)])
        )
        # a NaN gradient must not reach the optimiser's state, even discarded
        grad = _select(ok, grad, zero)
        updates, new_state = optimiser.update(grad, state, x)
        state = _select(ok, new_state, state)
        good = _select(ok, x, good)
        good_step = _select(ok, updates, good_step)
        good_v = jnp.where(ok, value, good_v)
        good_g = jnp.where(ok, optax.tree.norm(grad), good_g)
        one = jnp.ones_like(scale)
        scale = jnp.where(ok, jnp.minimum(2.0 * scale, one), 0.5 * scale)
        x = jax.tree.map(lambda g, u: g + scale.astype(g.dtype) * u, good, good_step)
        n_bad = n_bad + jnp.where(ok, 0, 1)
        carry = (x, state, good, good_step, good_v, good_g, scale, n_bad)
        return carry, (good_v, good_g)

    init = (diff, optimiser.init(diff), diff, zero, v0, jnp.zeros_like(v0),
            jnp.ones_like(v0), jnp.zeros((), jnp.int32))  # fmt: skip
    carry, (values, gnorms) = jax.lax.scan(step, init, None, length=steps)
    x, good, n_bad = carry[0], carry[2], carry[-1]
    return x, good, values, gnorms, n_bad


def common_random_normals(key: jax.Array, shape: tuple[int, ...], n: int) -> jax.Array:
    """``n`` standard-normal draws of ``shape``, fixed by ``key``.

    For reparameterised Monte Carlo losses (``s = mu + sigma * eps``): drawing eps
    once and reusing it at every iteration (common random numbers) makes the loss a
    smooth deterministic function of the parameters, so its gradient is exact for
    that sample and the optimiser does not chase noise.
    """
    return jax.random.normal(key, (n, *shape))
