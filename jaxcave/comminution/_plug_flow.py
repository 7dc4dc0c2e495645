"""Plug-flow solution of the BCCM population balance (Paper 1 Eqs. 1-3).

The batch balance ``dm_i/dt = -S_i m_i + sum_{j<i} b_ij S_j m_j`` (Eq. 1) is linear
with a lower-triangular rate matrix ``K = b diag(S) - diag(S)``; under the plug-flow
assumption the product at residence time ``tau`` is ``m(tau) = expm(K tau) m(0)``.

Two independent solvers:

- :class:`Expm`: the matrix exponential (Pade, scaling and squaring).
- :class:`Reid`: Reid's closed form ``m_i = sum_j A_ij exp(-S_j tau)`` (Eqs. 2-3).
  Its coefficients divide by ``S_i - S_j``, which vanish or nearly vanish when two
  intervals share a rate (they do: ``S`` is quadratic in log size, so sizes either
  side of the hump have equal rates, and a Jordan block appears when rates are
  exactly equal). ``m(tau)`` is an *entire* function of the rates, so the
  singularities of the closed form are removable. We evaluate the closed form at
  complex rates ``S + z c`` on a circle ``|z| = rho / tau`` around the real rates
  (``c_j`` distinct, spread over [-1/2, 1/2]) and average: by the mean-value
  property of analytic functions the average equals ``m(tau)`` at ``z = 0``, and
  the trapezoidal rule on the circle converges geometrically (error about
  ``rho^Q / Q!`` for ``Q`` points). Points are placed off the real axis, where the
  poles of the closed form lie, so no denominator is smaller than
  ``rho sin(pi/Q) |c_i - c_j| / tau``. This is the contour trick Kassam & Trefethen
  (2005) use for phi-functions; it needs complex arithmetic (float64/complex128 to
  reach 1e-10).

The last interval is the pan (the sink): it has no finer interval to break into, so
its rate is set to zero.
"""

from __future__ import annotations

import abc
import math

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, ArrayLike, Float


def pan_as_sink(S: ArrayLike) -> Array:
    """Rates with the pan's (last entry) set to zero."""
    S = jnp.asarray(S)
    return S.at[-1].set(jnp.zeros((), S.dtype))


def rate_matrix(S: ArrayLike, b: ArrayLike) -> Float[Array, "n n"]:
    """Lower-triangular rate matrix ``K = b diag(S) - diag(S)`` of Eq. 1 (1/day).

    Args:
        S: ``(n,)`` breakage rates (1/day); the pan's rate is zeroed.
        b: ``(n, n)`` strictly lower breakage matrix, columns summing to 1.
    """
    S = pan_as_sink(S)
    b = jnp.asarray(b, S.dtype)
    return b * S[None, :] - jnp.diag(S)


class AbstractPlugFlowSolver(eqx.Module):
    """A way to evaluate ``m(tau)`` from rates, breakage matrix and feed."""

    @abc.abstractmethod
    def __call__(self, S: Array, b: Array, m0: Array, tau: Array) -> Array:
        """Product mass fractions ``(n,)`` after residence time ``tau`` (days)."""


class Expm(AbstractPlugFlowSolver):
    """``m(tau) = expm(K tau) m0`` (JAX's Pade scaling-and-squaring expm).

    Attributes:
        max_squarings: the most squarings the scaling may need (static): the
            solution is defined up to ``|K tau|_1`` of about ``5.4 * 2^max_squarings``
            (24: about 9e7, e.g. rates of 64 /day for 1e6 days; JAX's default of
            16 gave NaN from about 3.5e5, i.e. 30 MPa for 1e4 days). Beyond it the
            result is NaN, which :meth:`BCCM.fractions` reports as an error. Under
            ``vmap`` every squaring is computed, so a larger value costs time.
    """

    max_squarings: int = eqx.field(static=True, default=24)

    def __call__(self, S, b, m0, tau):
        K = rate_matrix(S, b)
        tau = jnp.asarray(tau, K.dtype)
        E = jax.scipy.linalg.expm(K * tau, max_squarings=self.max_squarings)
        return E @ jnp.asarray(m0, K.dtype)


def reid_coefficients(S: Array, b: Array, m0: Array) -> Array:
    """Reid's ``A_ij`` (Paper 1 Eq. 3) for *distinct* rates (real or complex).

    ``A_ij = sum_{k=j}^{i-1} b_ik S_k A_kj / (S_i - S_j)`` for ``i > j`` and
    ``A_ii = m0_i - sum_{k<i} A_ik``. Divides by ``S_i - S_j``: see :class:`Reid`.
    """
    n = S.shape[0]
    idx = jnp.arange(n)

    def row(i, A):
        c = b[i] * S  # b_ik S_k, zero for k >= i
        num = c @ A
        den = S[i] - S
        lower = idx < i
        den = jnp.where(lower, den, jnp.ones_like(den))
        r = jnp.where(lower, num / den, jnp.zeros_like(num))
        diag = m0[i] - jnp.sum(r)
        r = jnp.where(idx == i, diag, r)
        return A.at[i].set(r)

    A0 = jnp.zeros((n, n), S.dtype)
    return jax.lax.fori_loop(0, n, row, A0)


def reid_solution(S: Array, b: Array, m0: Array, tau: Array) -> Array:
    """The plain Reid closed form ``m_i = sum_j A_ij exp(-S_j tau)`` (Eq. 2).

    Correct only for well-separated rates; use :class:`Reid` in general.
    """
    A = reid_coefficients(S, b, m0)
    return A @ jnp.exp(-S * tau)


class Reid(AbstractPlugFlowSolver):
    """Reid's closed form, made safe for equal or nearly equal rates by averaging it
    over a circle of complex rate perturbations (see the module docstring).

    Attributes:
        points: number ``Q`` of points on the circle (static).
        rho: radius of the circle in units of ``1/tau`` (static).
    """

    points: int = eqx.field(static=True, default=48)
    rho: float = eqx.field(static=True, default=4.0)

    def __check_init__(self):
        if self.points < 4:
            raise ValueError(f"Reid.points must be >= 4, got {self.points}")
        if not self.rho > 0:
            raise ValueError(f"Reid.rho must be > 0, got {self.rho}")

    def __call__(self, S, b, m0, tau):
        S = pan_as_sink(S)
        real = S.dtype
        cplx = jnp.complex128 if real == jnp.float64 else jnp.complex64
        n = S.shape[0]
        tau = jnp.asarray(tau, real)
        # tau = 0 would put the circle at infinity; m(0) = m0 is handled by where
        tau_safe = jnp.where(tau > 0, tau, jnp.ones_like(tau))
        c = (jnp.arange(n, dtype=real) / max(n - 1, 1) - 0.5).astype(cplx)
        q = jnp.arange(self.points, dtype=real)
        theta = 2.0 * math.pi * (q + 0.5) / self.points
        z = (self.rho / tau_safe).astype(cplx) * jnp.exp(1j * theta.astype(cplx))
        b_c = jnp.asarray(b, real).astype(cplx)
        m0_c = jnp.asarray(m0, real).astype(cplx)
        S_c = S.astype(cplx)

        def at(zq):
            Sq = S_c + zq * c
            return reid_solution(Sq, b_c, m0_c, tau_safe.astype(cplx))

        m = jnp.mean(jax.vmap(at)(z), axis=0).real
        return jnp.where(tau > 0, m, jnp.asarray(m0, real))
