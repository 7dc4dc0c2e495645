"""Particle size distributions on a sieve series (Paper 2, section 2).

Convention used throughout :mod:`jaxcave.comminution`: a sieve series
``x_1 > x_2 > ... > x_n`` (mm, top size first) gives ``n`` size intervals. Interval
``i < n`` holds the mass passing ``x_i`` and retained on ``x_{i+1}``; the last
interval is the pan (everything passing ``x_n``). The cumulative passing at ``x_i``
is therefore ``P(x_i) = sum_{k >= i} f_k`` and ``P(x_1) = 1``.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike, Float

from .._validate import check as _check, is_concrete as _is_concrete

#: Tolerance on ``sum(fractions) == 1`` and on negative fractions (mass fraction).
FRACTION_TOL = 1e-6
#: Hardin's cut-off size for the relative breakage (mm), Paper 2 Eq. 2.
HARDIN_CUTOFF_MM = 0.074


def _safe_div(num, den):
    """num / den with finite gradients where ``den == 0`` (double-where trick)."""
    ok = den != 0
    den_safe = jnp.where(ok, den, jnp.ones_like(den))
    return jnp.where(ok, num / den_safe, jnp.zeros_like(num))


def check_sizes(sizes, name: str = "sizes") -> None:
    """Raise ``ValueError`` unless ``sizes`` is a 1-D, finite, positive, strictly
    decreasing sieve series (skipped for traced values)."""
    if not _is_concrete(sizes):
        return
    s = np.asarray(sizes)
    if s.ndim != 1 or s.shape[0] < 2:
        raise ValueError(f"{name} must be 1-D with at least 2 sieves, got {s.shape}")
    if not np.all(np.isfinite(s)):
        raise ValueError(f"{name} contains NaN or inf: {s}")
    if np.any(s <= 0):
        raise ValueError(f"{name} must be positive (mm), got {s}")
    if np.any(np.diff(s) >= 0):
        raise ValueError(
            f"{name} must be strictly decreasing (top size first), got {s}"
        )


def _check_fractions(fractions, n: int) -> None:
    if not _is_concrete(fractions):
        return
    f = np.asarray(fractions)
    if f.shape != (n,):
        raise ValueError(f"fractions must have shape ({n},) like sizes, got {f.shape}")
    if not np.all(np.isfinite(f)):
        raise ValueError(f"fractions contains NaN or inf: {f}")
    if np.any(f < -FRACTION_TOL):
        raise ValueError(f"fractions must be non-negative, got min {f.min():.3g}")
    if abs(f.sum() - 1.0) > FRACTION_TOL:
        raise ValueError(
            f"fractions must sum to 1 within {FRACTION_TOL:g}, got {f.sum():.9g}"
        )


def check_fractions(fractions, n: int, name: str = "fractions"):
    """Retained fractions ``(n,)``: finite, >= 0 and summing to 1 (within
    ``FRACTION_TOL``). Eager for concrete values, ``equinox.error_if`` under jit
    (use the returned value)."""
    if np.shape(fractions) != (n,):
        raise ValueError(
            f"{name} must have shape ({n},) like sizes, got {np.shape(fractions)}"
        )
    f = _check(fractions, lambda v: ~(v >= -FRACTION_TOL) | ~(v < float("inf")),
               name, "finite retained fractions >= 0")  # fmt: skip
    return _check(
        f, lambda v: ~(abs(v.sum() - 1.0) <= FRACTION_TOL), name,
        f"retained fractions summing to 1 within {FRACTION_TOL:g}",
    )  # fmt: skip


def check_passing(passing, name: str = "passing"):
    """Cumulative passing (top sieve first): finite, in [0, 1], non-increasing
    as the size decreases. Eager, or ``equinox.error_if`` under jit."""
    p = _check(
        passing, lambda v: ~((v >= -FRACTION_TOL) & (v <= 1 + FRACTION_TOL)), name,
        "finite passing fractions in [0, 1]",
    )  # fmt: skip
    if np.ndim(passing) != 1:
        raise ValueError(f"{name} must be 1-D, got shape {np.shape(passing)}")
    return _check(
        p, lambda v: (v[1:] - v[:-1] > FRACTION_TOL).any(), name,
        "passing that does not increase as the size decreases (top sieve first)",
    )  # fmt: skip


class PSD(eqx.Module):
    """A particle size distribution: retained mass fractions on a sieve series.

    Attributes:
        sizes: ``(n,)`` sieve sizes in mm, strictly decreasing (top size first).
        fractions: ``(n,)`` retained mass fractions, non-negative, summing to 1
            (tolerance ``FRACTION_TOL``); the last entry is the pan.
    """

    sizes: Float[Array, " n"]
    fractions: Float[Array, " n"]

    def __check_init__(self):
        check_sizes(self.sizes)
        _check_fractions(self.fractions, jnp.shape(self.sizes)[0])

    @classmethod
    def from_passing(cls, sizes: ArrayLike, passing: ArrayLike) -> PSD:
        """Build from cumulative passing fractions at each sieve (``passing[0]`` is
        the passing at the top size; anything above it is lumped into interval 1)."""
        sizes = jnp.asarray(sizes)
        passing = jnp.asarray(passing, dtype=sizes.dtype)
        if _is_concrete(passing):
            p = np.asarray(passing)
            if not np.all(np.isfinite(p)):
                raise ValueError(f"passing contains NaN or inf: {p}")
            if np.any(np.diff(p) > FRACTION_TOL):
                raise ValueError(f"passing must not increase as size decreases: {p}")
            if np.any((p < -FRACTION_TOL) | (p > 1 + FRACTION_TOL)):
                raise ValueError(f"passing must lie in [0, 1], got {p}")
        return cls(sizes, passing_to_fractions(passing))

    @property
    def n(self) -> int:
        return self.sizes.shape[0]

    def passing(self) -> Float[Array, " n"]:
        """Cumulative passing fraction at each sieve size (``passing()[0] == 1``)."""
        return fractions_to_passing(self.fractions)

    def percentile(self, p: ArrayLike) -> Array:
        """Size ``d_p`` (mm) passing fraction ``p``; see :func:`percentile`."""
        return percentile(self.sizes, self.passing(), p)

    def d(self, percent: float) -> Array:
        """Shorthand: ``psd.d(50)`` is d50 in mm."""
        return self.percentile(jnp.asarray(percent / 100.0, self.sizes.dtype))

    def uniformity(self) -> Array:
        """Coefficient of uniformity ``Cu = d60 / d10``."""
        return self.d(60) / self.d(10)

    def curvature(self) -> Array:
        """Coefficient of curvature ``Cc = d30^2 / (d10 d60)``."""
        return self.d(30) ** 2 / (self.d(10) * self.d(60))


def fractions_to_passing(fractions: ArrayLike) -> Array:
    """Retained fractions (top first) -> cumulative passing at each sieve."""
    f = jnp.asarray(fractions)
    return jnp.cumsum(f[::-1])[::-1]


def passing_to_fractions(passing: ArrayLike) -> Array:
    """Cumulative passing at each sieve (top first) -> retained fractions.

    The mass above the top sieve, ``1 - passing[0]``, is lumped into interval 1.
    ``passing`` must lie in [0, 1] and not increase as the size decreases
    (:func:`check_passing`), so that every fraction is >= 0.
    """
    p = jnp.asarray(check_passing(passing))
    return jnp.concatenate([(1.0 - p[1:2]).astype(p.dtype), p[1:-1] - p[2:], p[-1:]])


def percentile(sizes: ArrayLike, passing: ArrayLike, p: ArrayLike) -> Array:
    """Percentile size ``d_p`` (mm) by linear interpolation of passing vs log size.

    Below the smallest sieve the last segment is extrapolated linearly in log size
    (a stated assumption; the pan has no lower size). Differentiable in ``passing``
    and ``p``; zero-width segments (equal passing) get zero weight, not NaN.

    Args:
        sizes: ``(n,)`` sieve sizes, mm, decreasing.
        passing: ``(n,)`` cumulative passing at those sizes, non-increasing.
        p: passing fraction(s) in (0, 1], any shape (1.5 is refused, not
            extrapolated; ``psd.d(50)`` takes percent).

    Returns:
        ``d_p`` in mm, shape of ``p``.
    """
    sizes = jnp.asarray(sizes)
    passing = jnp.asarray(passing, sizes.dtype)
    p = _check(p, lambda v: ~((v > 0) & (v <= 1)), "p",
               "a passing fraction in (0, 1]")  # fmt: skip
    p = jnp.asarray(p, sizes.dtype)
    # ascending order for searching
    xp = passing[::-1]
    lx = jnp.log(sizes[::-1])
    n = xp.shape[0]

    def one(q):
        # segment k spans (xp[k], xp[k+1]); choose the last k with xp[k] <= q
        k = jnp.clip(jnp.sum(xp[1:] < q), 0, n - 2)
        x0, x1 = xp[k], xp[k + 1]
        w = _safe_div(q - x0, x1 - x0)
        return jnp.exp(lx[k] + w * (lx[k + 1] - lx[k]))

    flat = jnp.ravel(p)
    return jax.vmap(one)(flat).reshape(p.shape)


def _upper_area(sizes, passing, cutoff):
    """Integral of ``1 - P`` over ``log10 x`` from ``cutoff`` to the top size, with P
    piecewise linear in log size and P(cutoff) = 0 if the pan sieve is above the
    cut-off (pan mass spread log-uniformly down to the cut-off: an assumption)."""
    u = jnp.log10(sizes[::-1])
    P = passing[::-1]
    uc = jnp.log10(jnp.asarray(cutoff, sizes.dtype))
    # prepend the anchor (cutoff, 0) when the smallest sieve is above the cut-off
    u_full = jnp.concatenate([uc[None], u])
    P_full = jnp.concatenate([jnp.zeros((1,), P.dtype), P])
    above = u[0] > uc
    u_full = jnp.where(above, u_full, jnp.concatenate([u[:1], u]))
    P_full = jnp.where(above, P_full, jnp.concatenate([P[:1], P]))
    # clip knots to the cut-off; interpolate P at the clipped knots (exact for
    # piecewise-linear P, so the trapezoid rule below is exact)
    uk = jnp.maximum(u_full, uc)
    Pk = jnp.interp(uk, u_full, P_full)
    g = 1.0 - Pk
    return jnp.sum(0.5 * (g[1:] + g[:-1]) * (uk[1:] - uk[:-1]))


def hardin_relative_breakage(
    before: PSD, after: PSD, cutoff_mm: float = HARDIN_CUTOFF_MM
) -> Array:
    """Hardin's relative breakage ``Br = Bt / Bp`` (Paper 2 Eq. 2).

    ``Bp`` is the area between the initial passing curve (on a log10 size axis) and
    ``P = 1`` above the 0.074 mm cut-off; ``Bt`` is the area between the initial and
    final curves over the same range. Both PSDs must share a sieve series.
    """
    _same_sieves(before, after)
    bp = _upper_area(before.sizes, before.passing(), cutoff_mm)
    bt = bp - _upper_area(after.sizes, after.passing(), cutoff_mm)
    return bt / bp


def marsal_breakage(before: PSD, after: PSD) -> Array:
    """Marsal's breakage ``Bg = sum (w_before - w_after)`` over intervals where the
    retained fraction decreased (Paper 2 Eq. 1), as a mass fraction (x100 for %)."""
    _same_sieves(before, after)
    return jnp.sum(jnp.maximum(before.fractions - after.fractions, 0.0))


def _same_sieves(a: PSD, b: PSD) -> None:
    if a.n != b.n:
        raise ValueError(f"PSDs must share a sieve series, got {a.n} and {b.n} sieves")
    if _is_concrete(a.sizes) and _is_concrete(b.sizes):
        if not np.allclose(np.asarray(a.sizes), np.asarray(b.sizes), rtol=1e-12):
            raise ValueError("PSDs must share a sieve series (sizes differ)")
