"""Cell-size scaling of the flow rule's distance exponent n.

The thesis scales the automaton in d50 units: n is calibrated for a cell of a given
size in d50 (3-10 for 2 m cells, Paper 5; here 5 d50 for the Paper 3 model). One
void step moves the void one cell up and a lateral offset with variance
``sigma2(n)`` cells^2 per axis, ``sigma2(n) = (2 a + 4 b) / (1 + 4 a + 4 b)`` with
``a = 2^(-n/2)``, ``b = 3^(-n/2)`` (Eq. 4, m = 0; exact). After rising ``h`` the
lateral spread is ``c^2 (h / c) sigma2 = c h sigma2``, so the kinematic width
``w ~ sqrt(B h)`` (Nedderman, with B proportional to d50: Paper 3's
``w = 3.42 sqrt(h)`` in d50 units) is kept when

    sigma2(n') c' / d50' = sigma2(n) c / d50.

:func:`scale_n` solves this for n' (sigma2 falls monotonically from 2/3 at n = 0
to 0). The threshold (Eqs. 2-3) is a count of cells in a 3x3x2 neighbourhood and
is kept. It needs a drawpoint footprint of at least ``threshold`` cells.
"""

from __future__ import annotations

import numpy as np

__all__ = ["lateral_variance", "scale_n"]


def lateral_variance(n) -> np.ndarray:
    """Per-axis lateral variance of one void step (cells^2), Eq. 4 with m = 0."""
    n = np.asarray(n, float)
    a, b = 2.0 ** (-n / 2), 3.0 ** (-n / 2)
    return (2 * a + 4 * b) / (1 + 4 * a + 4 * b)


def scale_n(
    n: float, cell_from_m: float, d50_from_m: float, cell_to_m: float, d50_to_m: float
) -> float:
    """n for cells of ``cell_to_m`` in material of ``d50_to_m`` that keeps the
    lateral spread in d50 units of ``n`` calibrated at ``cell_from_m``,
    ``d50_from_m`` (module docstring). Raises ``ValueError`` when no n >= 0 can
    spread that much (the new cell is too small in d50 units)."""
    for name, v in (
        ("cell_from_m", cell_from_m),
        ("d50_from_m", d50_from_m),
        ("cell_to_m", cell_to_m),
        ("d50_to_m", d50_to_m),
        ("n", n + 1.0),
    ):
        if not (np.isfinite(v) and v > 0):
            raise ValueError(f"scale_n: {name}={v!r}: expected a finite value > 0")
    target = float(lateral_variance(n)) * (cell_from_m / d50_from_m)
    target /= cell_to_m / d50_to_m
    if target >= float(lateral_variance(0.0)):
        raise ValueError(
            f"scale_n: a lateral variance of {target:.3f} cells^2 per step is needed "
            "but Eq. 4 gives at most 2/3 (n = 0): the new cell is too small in "
            "d50 units for this spread"
        )
    lo, hi = 0.0, 200.0
    for _ in range(200):  # bisection: sigma2 is monotone in n
        mid = 0.5 * (lo + hi)
        if lateral_variance(mid) > target:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
