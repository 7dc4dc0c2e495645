"""The Block Caving Comminution Model (BCCM, Paper 1 Eqs. 1-7) as one pytree."""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._validate import check, jit_checks_enabled
from ._breakage import AbstractBreakage, NonNormalizedBreakage
from ._plug_flow import AbstractPlugFlowSolver, Expm, pan_as_sink, rate_matrix
from ._psd import PSD, _is_concrete, check_fractions, check_sizes
from ._selection import SelectionFunction


def check_residence_time(tau, name: str = "tau_day"):
    """``ValueError`` for a negative or NaN concrete ``tau``; ``eqx.error_if``
    inside jit (use the returned value)."""
    if _is_concrete(tau):
        t = np.asarray(tau)
        if not np.all(np.isfinite(t)) or np.any(t < 0):
            raise ValueError(f"{name} must be finite and >= 0 (days), got {tau}")
        return tau
    return eqx.error_if(tau, jnp.any(~(tau >= 0)), f"{name} must be >= 0")


class BCCM(eqx.Module):
    """Selection plus breakage function: everything the plug-flow solution needs.

    Attributes:
        selection: :class:`SelectionFunction` (Eq. 4).
        breakage: :class:`NormalizedBreakage` (Eq. 5) or
            :class:`NonNormalizedBreakage` (Eqs. 6-7).

    Example:
        >>> model = bccm_preset("A")
        >>> product = model(feed, sigma_v_MPa=3.0, tau_day=0.1)
    """

    selection: SelectionFunction
    breakage: AbstractBreakage

    def rates(self, sizes: ArrayLike, sigma_v_MPa: ArrayLike) -> Float[Array, " n"]:
        """Rates ``S_j`` (1/day) with the pan as the sink (rate 0)."""
        return pan_as_sink(self.selection(sizes, sigma_v_MPa))

    def rate_matrix(self, sizes: ArrayLike, sigma_v_MPa: ArrayLike) -> Array:
        """Lower-triangular ``K`` of Eq. 1 (1/day)."""
        return rate_matrix(self.rates(sizes, sigma_v_MPa), self.breakage.matrix(sizes))

    def fractions(
        self,
        sizes: ArrayLike,
        feed_fractions: ArrayLike,
        sigma_v_MPa: ArrayLike,
        tau_day: ArrayLike,
        solver: AbstractPlugFlowSolver = Expm(),
    ) -> Float[Array, " n"]:
        """Product retained fractions ``m_i(tau)`` (Eq. 2) on the arrays directly.

        Args:
            sizes: ``(n,)`` sieve sizes, mm, decreasing.
            feed_fractions: ``(n,)`` feed retained fractions (sum 1).
            sigma_v_MPa: mean vertical stress, MPa (scalar).
            tau_day: residence time, days (scalar, >= 0).
            solver: :class:`Expm` (default) or :class:`Reid`.
        """
        check_sizes(sizes)
        sizes = jnp.asarray(sizes)
        tau_day = check_residence_time(tau_day)
        sigma_v_MPa = check(
            sigma_v_MPa, lambda v: ~((v >= 0) & (v < float("inf"))), "sigma_v_MPa",
            "a finite compressive stress >= 0 (MPa)",
        )  # fmt: skip
        feed_fractions = check_fractions(
            feed_fractions, sizes.shape[0], "feed_fractions"
        )
        S = self.rates(sizes, sigma_v_MPa)
        b = self.breakage.matrix(sizes)
        m0 = jnp.asarray(feed_fractions, sizes.dtype)
        m = solver(S, b, m0, jnp.asarray(tau_day, sizes.dtype))
        # e.g. rate x time beyond the solver's range: an error, not NaN fractions
        return check(
            m, lambda v: ~(abs(v) < float("inf")), "BCCM.fractions",
            "a finite solution at this sigma_v_MPa and tau_day (beyond the "
            "solver's range: Expm(max_squarings=...) larger)",
        )  # fmt: skip

    def __call__(
        self,
        feed: PSD,
        sigma_v_MPa: ArrayLike,
        tau_day: ArrayLike,
        solver: AbstractPlugFlowSolver = Expm(),
    ) -> PSD:
        """The product :class:`PSD` after plug flow for ``tau_day`` days at
        ``sigma_v_MPa`` (Paper 1 Eqs. 2-3)."""
        check_sizes(feed.sizes, "feed.sizes")
        if isinstance(self.breakage, NonNormalizedBreakage):
            self.breakage.check_sizes(feed.sizes)
        check_residence_time(tau_day)
        dtype = feed.sizes.dtype
        # arrays, not Python floats, so that filter_jit traces (no recompiles)
        sigma_v_MPa = jnp.asarray(sigma_v_MPa, dtype)
        tau_day = jnp.asarray(tau_day, dtype)
        m = _fractions_jit(
            self, feed.sizes, feed.fractions, sigma_v_MPa, tau_day, solver,
            jit_checks_enabled(),
        )  # fmt: skip
        return PSD(feed.sizes, m)


@eqx.filter_jit
def _fractions_jit(model, sizes, feed_fractions, sigma_v_MPa, tau_day, solver, checks):
    # ``checks`` (static) keys the compiled function on the check switch: a trace
    # made with the checks on is not reused inside a fit, which traces without
    del checks
    return model.fractions(sizes, feed_fractions, sigma_v_MPa, tau_day, solver)


def product_grid(
    model: BCCM,
    sizes: ArrayLike,
    feed_fractions: ArrayLike,
    sigma_v_MPa: ArrayLike,
    tau_day: ArrayLike,
    solver: AbstractPlugFlowSolver = Expm(),
) -> Array:
    """Product fractions vmapped over paired stress and residence-time arrays.

    ``sigma_v_MPa`` and ``tau_day`` of shape ``(p,)`` give ``(p, n)``: the per-cell
    use inside a flow simulator.
    """

    def one(s, t):
        return model.fractions(sizes, feed_fractions, s, t, solver)

    return jax.vmap(one)(jnp.asarray(sigma_v_MPa), jnp.asarray(tau_day))
