"""Gradient-based fitting of parameter pytrees, with constraint transforms.

Two drivers share one parametrisation (``_Problem``):

- :func:`least_squares`: Levenberg-Marquardt (optimistix) on a residual vector,
  the natural choice for the thesis's sum-of-squares calibrations (Paper 1 Eq. 8,
  Paper 4 Eq. 6).
- :func:`minimise`: any optax optimiser on a scalar loss, with a loss history.

Both return a :class:`FitResult` that says whether the fit converged; one that did
not also raises a :class:`ConvergenceWarning` so it cannot pass unnoticed.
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

from ._transforms import constrain, fixed_mask, unconstrain


class ConvergenceWarning(UserWarning):
    """A fit stopped without meeting its convergence criterion."""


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
        A :class:`FitResult`.
    """
    diff0, problem = _setup(params0, transforms)
    fn = _Reparametrised(residuals, problem)
    solver = optx.LevenbergMarquardt(rtol=rtol, atol=atol) if solver is None else solver
    sol = optx.least_squares(
        fn, solver, diff0, args=args, max_steps=max_steps, throw=False
    )
    final = jnp.asarray(fn(sol.value, args))
    converged = bool(sol.result == optx.RESULTS.successful)
    message = "successful" if converged else str(optx.RESULTS[sol.result])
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
        A :class:`FitResult` with ``history`` the loss per step.
    """
    if steps < 10:
        raise ValueError(f"steps: expected >= 10, got {steps}")
    diff0, problem = _setup(params0, transforms)
    optimiser = _DEFAULT_OPTIMISER if optimiser is None else optimiser
    # optax's own bias correction mixes a Python float with an int32 step count,
    # which strict dtype promotion rejects; the update itself is dtype-preserving.
    with jax.numpy_dtype_promotion("standard"):
        diff, values, gnorms = _minimise_scan(
            _Reparametrised(loss, problem), optimiser, steps, diff0, args
        )
    final = float(loss(problem.params(diff), args))
    history = np.asarray(values)
    window = history[-max(steps // 10, 2) :]
    change = abs(window[-1] - window[0]) / max(abs(final), 1e-300)
    converged = bool(change < rtol or float(gnorms[-1]) < gtol or final < atol)
    message = (
        f"relative loss change {change:.3g} over the last {len(window)} steps, "
        f"gradient norm {float(gnorms[-1]):.3g}"
    )
    if not np.isfinite(final):
        converged, message = False, "loss is not finite"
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


@eqx.filter_jit
def _minimise_scan(fn, optimiser, steps, diff, args):
    value_and_grad = jax.value_and_grad(fn)

    def step(carry, _):
        diff, state = carry
        value, grad = value_and_grad(diff, args)
        updates, state = optimiser.update(grad, state, diff)
        return (optax.apply_updates(diff, updates), state), (
            value,
            optax.tree.norm(grad),
        )

    (diff, _), (values, gnorms) = jax.lax.scan(
        step, (diff, optimiser.init(diff)), None, length=steps
    )
    return diff, values, gnorms


def common_random_normals(key: jax.Array, shape: tuple[int, ...], n: int) -> jax.Array:
    """``n`` standard-normal draws of ``shape``, fixed by ``key``.

    For reparameterised Monte Carlo losses (``s = mu + sigma * eps``): drawing eps
    once and reusing it at every iteration (common random numbers) makes the loss a
    smooth deterministic function of the parameters, so its gradient is exact for
    that sample and the optimiser does not chase noise.
    """
    return jax.random.normal(key, (n, *shape))
