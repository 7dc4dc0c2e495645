"""Calibrating the BCCM to confined-flow tests (Paper 1 Eqs. 8-9).

The fitted parameters are mapped to an unconstrained space so that every step of
Levenberg-Marquardt (:func:`jaxcave.calibration.least_squares`) is a valid model:

- ``S1E > 0`` (softplus), ``Z1``, ``Z2`` free;
- ``0 < alpha1 < 1`` (sigmoid), ``alpha2 > 0`` and ``alpha3 = alpha2 + gap`` with
  ``gap > 0`` (so ``alpha2 < alpha3`` always);
- non-normalized only: ``delta = t * max_delta(alpha1, sizes)`` with ``0 < t < 1``,
  which keeps every ``alpha_j = alpha1 (x_j/x_1)^-delta`` in (0, 1) (Eq. 7).
  ``t`` is a logit shifted and scaled to have unit slope at the start
  (:class:`_StartScaledLogit`): a plain sigmoid (or log) transform started at the
  normalized optimum ``t ~ 1e-3`` has slope ~1e-3 there, LM's damping then swamps
  that Jacobian column and delta does not move.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import scipy.stats
from jaxtyping import Array, ArrayLike

from jaxcave.calibration import (
    AbstractTransform,
    FitResult,
    Interval,
    Positive,
    least_squares,
    transforms_like,
)

from ._breakage import NonNormalizedBreakage, NormalizedBreakage, max_delta
from ._model import BCCM
from ._plug_flow import AbstractPlugFlowSolver, Expm
from ._psd import _is_concrete, check_sizes
from ._selection import SelectionFunction


class BCCMTestData(eqx.Module):
    """Confined-flow tests of one rock type: one feed, several pressures.

    Attributes:
        sizes: ``(n,)`` sieve sizes, mm, decreasing.
        feed: ``(n,)`` feed retained fractions.
        pressures_MPa: ``(m,)`` vertical pressures of the tests.
        measured: ``(m, n)`` measured product retained fractions.
        tau_day: residence time of the tests, days.
    """

    sizes: Array
    feed: Array
    pressures_MPa: Array
    measured: Array
    tau_day: Array

    def __check_init__(self):
        check_sizes(self.sizes)
        if _is_concrete(self.measured) and _is_concrete(self.pressures_MPa):
            m, n = np.shape(self.pressures_MPa)[0], np.shape(self.sizes)[0]
            if np.shape(self.measured) != (m, n):
                raise ValueError(
                    f"measured must have shape (len(pressures), len(sizes)) = "
                    f"{(m, n)}, got {np.shape(self.measured)}"
                )
            if not np.all(np.isfinite(np.asarray(self.measured))):
                raise ValueError("measured contains NaN or inf")

    @property
    def n_data(self) -> int:
        return int(np.prod(np.shape(self.measured)))


class _StartScaledLogit(AbstractTransform):
    """``0 < t < 1`` with ``dt/du = 1`` at ``u = 0``, i.e. at the start ``t0``.

    ``t = sigmoid(logit(t0) + u / (t0 (1 - t0)))``: an affine change of the logit
    coordinate, so still a smooth bijection onto (0, 1). Near ``t0 -> 0`` a plain
    logit (like a log) has slope ``t0``; LM's ``lambda I`` damping then treats the
    delta direction as ~1/t0^2 stiffer than it is and freezes it at the start.
    """

    t0: float = eqx.field(static=True)

    def _c(self):
        return float(np.log(self.t0) - np.log1p(-self.t0)), self.t0 * (1 - self.t0)

    def to_constrained(self, u):
        c, s = self._c()
        return jax.nn.sigmoid(c + u / s)

    def to_unconstrained(self, x):
        c, s = self._c()
        x = jnp.asarray(x)
        return (jnp.log(x) - jnp.log1p(-x) - c) * s


class _Theta(eqx.Module):
    S1E: Array
    Z1: Array
    Z2: Array
    alpha1: Array
    alpha2: Array
    gap: Array
    t: Array | None


def _to_model(theta: _Theta, sizes) -> BCCM:
    sel = SelectionFunction(theta.S1E, theta.Z1, theta.Z2)
    a3 = theta.alpha2 + theta.gap
    if theta.t is None:
        br = NormalizedBreakage(theta.alpha1, theta.alpha2, a3)
    else:
        delta = theta.t * max_delta(theta.alpha1, sizes)
        br = NonNormalizedBreakage(theta.alpha1, theta.alpha2, a3, delta)
    return BCCM(sel, br)


def _from_model(model: BCCM, sizes, normalized: bool) -> _Theta:
    s, br = model.selection, model.breakage
    dtype = jnp.asarray(sizes).dtype

    def a(v):
        return jnp.asarray(v, dtype)

    t = None
    if not normalized:
        delta = a(getattr(br, "delta", 0.0))
        t = delta / max_delta(a(br.alpha1), sizes)
        # delta = 0 is the boundary of (0, 1): start just inside
        t = jnp.clip(t, 1e-3, 1 - 1e-3)
    return _Theta(
        a(s.S1E), a(s.Z1), a(s.Z2), a(br.alpha1), a(br.alpha2),
        a(br.alpha3) - a(br.alpha2), t,
    )  # fmt: skip


def bccm_predictions(
    model: BCCM, data: BCCMTestData, solver: AbstractPlugFlowSolver = Expm()
) -> Array:
    """Model product fractions ``(m, n)`` at every test pressure of ``data``."""

    def one(p):
        return model.fractions(data.sizes, data.feed, p, data.tau_day, solver)

    return jnp.stack(
        [one(data.pressures_MPa[k]) for k in range(data.measured.shape[0])]
    )


def bccm_residuals(
    model: BCCM, data: BCCMTestData, solver: AbstractPlugFlowSolver = Expm()
) -> Array:
    """``f_mod - f_exp`` over all sizes and pressures, flattened (Eq. 8)."""
    return jnp.ravel(bccm_predictions(model, data, solver) - data.measured)


def mse_percent2(residuals: ArrayLike) -> Array:
    """Mean square error in %^2 of mass fraction (as Paper 1 Table 4 reports)."""
    r = jnp.asarray(residuals)
    return jnp.mean((100.0 * r) ** 2)


@dataclasses.dataclass(frozen=True)
class BCCMFit:
    """A calibrated BCCM.

    Attributes:
        model: the fitted :class:`BCCM`.
        fit: the :class:`jaxcave.calibration.FitResult` (unconstrained details).
        mse_percent2: mean square error, %^2 (Table 4 units).
        n_data: number of fitted data points N.
        n_params: number of fitted parameters M (6 or 7).
    """

    model: BCCM
    fit: FitResult
    mse_percent2: float
    n_data: int
    n_params: int


def _theta_residuals(theta, args):
    # module level (not a closure), so repeated fits reuse the compiled solver
    data, solver = args
    return bccm_residuals(_to_model(theta, data.sizes), data, solver)


def fit_bccm(
    data: BCCMTestData,
    start: BCCM,
    *,
    normalized: bool = True,
    solver: AbstractPlugFlowSolver = Expm(),
    max_steps: int = 300,
    rtol: float = 1e-10,
    atol: float = 1e-12,
) -> BCCMFit:
    """Least-squares BCCM calibration (Paper 1 Eq. 8) by Levenberg-Marquardt.

    Args:
        data: the tests of one rock type.
        start: starting model (its parameters must be strictly valid).
        normalized: fit the 6-parameter normalized model (Eq. 5) or the
            7-parameter non-normalized one (Eqs. 6-7).
        solver: plug-flow solver used inside the fit.

    Returns:
        A :class:`BCCMFit`.
    """
    theta0 = _from_model(start, data.sizes, normalized)
    extra = {}
    if not normalized:
        extra["t"] = _StartScaledLogit(float(np.asarray(theta0.t)))
    transforms = transforms_like(
        theta0, S1E=Positive(), alpha1=Interval(0.0, 1.0), alpha2=Positive(),
        gap=Positive(),
        **extra,
    )  # fmt: skip

    fit = least_squares(
        _theta_residuals,
        theta0,
        transforms,
        (data, solver),
        rtol=rtol,
        atol=atol,
        max_steps=max_steps,
    )
    model = _to_model(fit.params, data.sizes)
    r = bccm_residuals(model, data, solver)
    return BCCMFit(
        model=model,
        fit=fit,
        mse_percent2=float(mse_percent2(r)),
        n_data=data.n_data,
        n_params=6 if normalized else 7,
    )


@dataclasses.dataclass(frozen=True)
class FTest:
    """Result of the nested-model F test (Paper 1 Eq. 9)."""

    f_value: float
    f_critical: float
    p_value: float
    dof_num: int
    dof_den: int

    @property
    def reject_restricted(self) -> bool:
        """True when the extra parameter (delta) is significant."""
        return self.f_value > self.f_critical


def f_test(
    mse_restricted: float,
    mse_full: float,
    n_data: int,
    n_params_full: int,
    n_conditions: int = 1,
    alpha: float = 0.05,
) -> FTest:
    """F test of Paper 1 Eq. 9: ``F = ((MSE_0 - MSE_1)/k) / (MSE_1/(N - M))``.

    Args:
        mse_restricted: MSE of the normalized fit (``delta = 0``).
        mse_full: MSE of the non-normalized fit (``delta > 0``).
        n_data: N, number of data points.
        n_params_full: M, parameters of the full model (7).
        n_conditions: k, number of restrictions (1: ``delta = 0``).
        alpha: false-rejection probability (0.05 in the thesis).

    Returns:
        :class:`FTest` with the critical value ``F_{1-alpha}(k, N - M)``.
    """
    dof = n_data - n_params_full
    if dof < 1:
        raise ValueError(
            f"need n_data > n_params_full, got N={n_data}, M={n_params_full}"
        )
    if n_conditions < 1:
        raise ValueError(f"n_conditions must be >= 1, got {n_conditions}")
    if not (mse_full > 0 and np.isfinite(mse_restricted)):
        raise ValueError(f"MSEs must be finite and mse_full > 0, got {mse_full}")
    f = ((mse_restricted - mse_full) / n_conditions) / (mse_full / dof)
    crit = float(scipy.stats.f.ppf(1.0 - alpha, n_conditions, dof))
    p = float(scipy.stats.f.sf(f, n_conditions, dof))
    return FTest(float(f), crit, p, n_conditions, dof)


def implied_denominator_dof(
    f_critical: float,
    n_conditions: int = 1,
    alpha: float = 0.05,
    decimals: int = 2,
    max_dof: int = 1000,
) -> list[int]:
    """Denominator degrees of freedom ``N - M`` whose F quantile rounds to the
    tabulated ``f_critical`` (to ``decimals``)."""
    dofs = np.arange(1, max_dof + 1)
    q = scipy.stats.f.ppf(1.0 - alpha, n_conditions, dofs)
    return [int(d) for d in dofs[np.round(q, decimals) == round(f_critical, decimals)]]
