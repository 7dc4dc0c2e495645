"""Opening width and flow-ellipsoid relations of thesis chapter 2 (Eqs. 2.1-2.4).

Each function transcribes one equation as printed in the thesis and checks its
arguments at the boundary (``ValueError`` naming the argument, the value and the
range for concrete values; ``equinox.error_if`` inside ``jit``). The thesis states
no calibration range for Eqs. 2.1, 2.2 and 2.4; the checks are then the domain on
which the formula is defined (sizes > 0, 0 < phi < 90 deg), and the docstrings say
so.
"""

from __future__ import annotations

import jax.numpy as jnp
from jax import Array
from jax.typing import ArrayLike

from .._validate import check, check_nonnegative, check_positive

__all__ = [
    "kvapil_opening_width",
    "KVAPIL_WIDTH_PER_D50",
    "ellipsoid_diameter",
    "friction_angle_from_cu",
    "interaction_diameter",
]

#: Eq. 2.1 written as a ratio: a / d50 = sqrt(1.4 * 5^2) = 5.916...
KVAPIL_WIDTH_PER_D50 = (1.4 * 25.0) ** 0.5


def kvapil_opening_width(d50_m: ArrayLike) -> Array:
    """Kvapil's square opening for continuous flow, thesis Eq. 2.1:
    ``a = sqrt(1.4 (5 d50)^2)``.

    Args:
        d50_m: mean fragment size d50, m (> 0; the thesis gives no other range).

    Returns:
        The side ``a`` of the square opening, m (``5.916 d50``). The thesis adds
        that a circular opening 15 % smaller in area flows as well.
    """
    d50 = jnp.asarray(check_positive(d50_m, "d50_m"))
    return jnp.sqrt(1.4 * (5.0 * d50) ** 2)


def ellipsoid_diameter(d80_m: ArrayLike, phi_deg: ArrayLike) -> Array:
    """Diameter of the movement ellipsoid (Susaeta), thesis Eq. 2.2:
    ``D = 5 d80 tg(phi)^-7``.

    Args:
        d80_m: fragment size that 80 % of the material is smaller than, m (> 0).
        phi_deg: internal (interlocking) friction angle, degrees, in (0, 90). The
            thesis states no calibration range; with Eq. 2.3 (``Cu >= 1``) phi
            lies in [30, 42.9) degrees. The relation is steep: ``tan(phi)^-7``
            is 47 at 30 deg and 1 at 45 deg.

    Returns:
        The ellipsoid diameter D, m.
    """
    d80 = jnp.asarray(check_positive(d80_m, "d80_m"))
    phi = jnp.asarray(
        check(phi_deg, lambda v: ~((v > 0) & (v < 90)), "phi_deg", "in (0, 90) deg")
    )
    return 5.0 * d80 * jnp.tan(jnp.deg2rad(phi)) ** -7


def friction_angle_from_cu(cu: ArrayLike) -> Array:
    """Interlocking friction angle from the coefficient of uniformity (Susaeta),
    thesis Eq. 2.3: ``phi = 100 Cu / (1 + 2.332 Cu)``, degrees.

    Args:
        cu: coefficient of uniformity ``d60 / d10`` (>= 1 by definition).

    Returns:
        phi in degrees (30 deg at Cu = 1, tending to 42.9 deg).
    """
    c = jnp.asarray(check(cu, lambda v: ~(v >= 1), "cu", ">= 1 (Cu = d60/d10)"))
    return 100.0 * c / (1.0 + 2.332 * c)


def interaction_diameter(drawpoint_spacing_m: ArrayLike, imz_diameter_m: ArrayLike):
    """Diameter of interaction of a drawbell, thesis Eq. 2.4:
    ``D_I = D_ps + D_IMZ``.

    Args:
        drawpoint_spacing_m: drawpoint spacing in the drawbell ``D_ps``, m (>= 0).
        imz_diameter_m: isolated movement zone diameter ``D_IMZ``, m (> 0).

    Returns:
        ``D_I``, m.
    """
    dps = jnp.asarray(check_nonnegative(drawpoint_spacing_m, "drawpoint_spacing_m"))
    imz = jnp.asarray(check_positive(imz_diameter_m, "imz_diameter_m"))
    return dps + imz
