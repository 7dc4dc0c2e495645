"""Hang-up indicators of thesis section 3.3: the opening-to-fragment ratio D/d and
the drawbell-to-fragment volume ratio, as per-drawpoint risk levels.

Thresholds, and where they come from:

- ``D / d_max >= 5`` (:data:`ORE_PASS_RATIO`): the thesis (Paper 2, section 3.2)
  chose a largest fragment ``d100`` at least five times smaller than the opening
  ``D`` "to avoid hang-ups", a criterion "based on ore pass studies" [83], [241].
- ``D / d50 >= 5.92`` (:data:`KVAPIL_RATIO`): Kvapil's opening for continuous flow
  (thesis Eq. 2.1, ``a = sqrt(1.4 (5 d50)^2)``), for when only a d50 is known.
- The other D/d ratios of the thesis's Figure 3.9 ("various authors") and the
  hang-up frequency against the volume ratio of Figure 3.10 are figures whose
  values are not in the thesis text: no default thresholds are given for them;
  pass your own.
"""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from .._validate import check, check_positive
from ._ellipsoid import KVAPIL_WIDTH_PER_D50

__all__ = [
    "ORE_PASS_RATIO",
    "KVAPIL_RATIO",
    "opening_ratio",
    "drawbell_volume_ratio",
    "hangup_risk_level",
    "risk_names",
    "largest_fragment_m",
]

#: D/d100 below which hang-ups are expected (Paper 2 s3.2, after ore-pass studies).
ORE_PASS_RATIO = 5.0
#: D/d50 of Kvapil's continuous-flow opening (Eq. 2.1): sqrt(1.4) * 5.
KVAPIL_RATIO = KVAPIL_WIDTH_PER_D50


def opening_ratio(opening_width_m: ArrayLike, fragment_m: ArrayLike) -> Array:
    """``D / d``: opening width over a fragment size (thesis 3.3, Figure 3.9).

    Args:
        opening_width_m: drawpoint (or drawbell) opening width D, m (> 0).
        fragment_m: fragment size d, m (> 0; NaN passes through as "unknown", e.g.
            a period in which the drawpoint drew nothing).
    """
    D = jnp.asarray(check_positive(opening_width_m, "opening_width_m"))
    d = jnp.asarray(
        check(fragment_m, lambda v: ~((v > 0) | (v != v)), "fragment_m", "> 0 m")
    )
    return D / d


def drawbell_volume_ratio(drawbell_volume_m3: ArrayLike, fragment_m: ArrayLike):
    """Drawbell volume over fragment volume (thesis 3.3, Figure 3.10), the
    fragment taken as a cube of side d (the thesis does not say how the
    fragment volume is measured).

    Args:
        drawbell_volume_m3: m^3 (> 0).
        fragment_m: fragment size d, m (> 0, NaN passes through).
    """
    V = jnp.asarray(check_positive(drawbell_volume_m3, "drawbell_volume_m3"))
    d = jnp.asarray(
        check(fragment_m, lambda v: ~((v > 0) | (v != v)), "fragment_m", "> 0 m")
    )
    return V / d**3


def hangup_risk_level(ratio: ArrayLike, thresholds: Sequence[float]) -> Array:
    """Risk level of a ratio against increasing thresholds: the number of
    thresholds the ratio falls below (0: at or above every threshold, "low";
    ``len(thresholds)``: below all, "high"); -1 where the ratio is NaN.

    Args:
        ratio: D/d or volume ratios (any shape).
        thresholds: increasing, > 0 (e.g. ``(ORE_PASS_RATIO,)``).
    """
    th = np.asarray(thresholds, float)
    if th.ndim != 1 or th.size == 0 or not np.all(th > 0):
        raise ValueError(f"thresholds: expected numbers > 0, got {list(thresholds)}")
    if np.any(np.diff(th) <= 0):
        raise ValueError(f"thresholds: expected increasing, got {list(thresholds)}")
    r = jnp.asarray(ratio)
    level = jnp.sum(r[..., None] < jnp.asarray(th, r.dtype), axis=-1)
    return jnp.where(jnp.isnan(r), -1, level).astype(jnp.int32)


def risk_names(n_thresholds: int) -> tuple[str, ...]:
    """Names of levels 0..n: ``low`` ... ``high`` (``medium`` in between for two
    thresholds, ``elevated-k`` for more)."""
    if n_thresholds == 1:
        return ("low", "high")
    if n_thresholds == 2:
        return ("low", "medium", "high")
    return ("low", *(f"elevated-{k}" for k in range(1, n_thresholds)), "high")


def largest_fragment_m(
    fractions: ArrayLike, sizes_mm: ArrayLike, tail: float = 0.01
) -> Array:
    """The largest fragment of a sieve PSD, m: the upper edge of the coarsest
    class reached once more than ``tail`` of the mass is counted from the top.

    A PSD that reaches the top sieve has no upper edge; there the top sieve times
    the series ratio (one sieve step above) is used. ``tail`` (default 1 %, about
    the d99) keeps a vanishing tail of a fitted curve from setting the "largest"
    fragment; ``tail = 0`` takes the coarsest non-empty class.

    Args:
        fractions: retained mass fractions ``(..., n)`` on sieves ``sizes_mm``
            (decreasing), summing to 1 (or 0: nothing drawn, gives NaN).
        sizes_mm: the sieve series, mm, decreasing (n,).
        tail: mass fraction in [0, 1).
    """
    if not 0 <= tail < 1:
        raise ValueError(f"tail: expected a mass fraction in [0, 1), got {tail!r}")
    s = jnp.asarray(sizes_mm)
    f = jnp.asarray(fractions)
    if s.ndim != 1 or s.shape[0] < 2 or f.shape[-1] != s.shape[0]:
        raise ValueError(
            f"sizes_mm: expected (n,) sieves, n >= 2, matching fractions "
            f"{f.shape}, got {s.shape}"
        )
    upper = jnp.concatenate([s[:1] * (s[0] / s[1]), s[:-1]])  # class upper edges
    cum = jnp.cumsum(f, axis=-1)
    k = jnp.argmax(cum > tail, axis=-1)
    has = jnp.sum(f, axis=-1) > 0
    return jnp.where(has, upper[k] / 1000.0, jnp.nan)
