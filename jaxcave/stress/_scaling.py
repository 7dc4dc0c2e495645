"""Cell-size scaling of the CA stress parameters (E, E_min(h), R).

The CA passes a fraction ``E`` of a cell's load to the level below per cell layer,
so E is a per-layer quantity and cannot be reused unchanged on another cell size.
For a laterally uniform column (walls renormalised, so the 9 weights sum to 1) the
base stress of ``N = H / c`` layers of cell size ``c`` is exactly

    sigma_base = rho g c E (1 - E^N) / (1 - E),

and its deep-column limit is ``rho g L`` with the transmission length
``L = c E / (1 - E)`` (the CA's counterpart of Janssen's ``R_h / (K mu_w)``). The
rule keeps L fixed in the column's own length units:

    (1 - E') / E' = (c' / (lambda_L c)) (1 - E) / E,

``c`` the cell size E was calibrated at, ``c'`` the new one, ``lambda_L`` the
geometric scale between the calibrated column and the target (1 for the same
column at a finer or coarser grid; 200 from the 1:200 Paper 3/4 physical model to
its mine, since Janssen's length scales with the hydraulic radius). E' stays in
(0, 1) for every cell size, the deep-column base stress is the same exactly, and a
finite column's differs only through ``E^N`` (0.1 % for the 2.5 m physical-model
column between 1 and 2 cm cells; tested). E_min(h) is a per-layer E in the moving
zone and follows the same rule, its knot heights scale by lambda_L.

R weights the moving targets of a cell's 9 against the stagnant ones. It has no
exact rule: read as a per-layer factor (kept per unit height, ``R^(c'/c)``) or as a
within-layer weight ratio (kept unchanged), the moving-zone base stress of the same
column refined from 2 to 1 cm cells moves by +20 % and -18 % (tests). The rule used
here is the geometric mean of the two readings, ``R' = R^sqrt(c' / (lambda_L c))``,
which holds that refinement within 1 %; it is an empirical rule (measured on one
column shape, with E and E_min scaled), and it fails (+39 %) when the moving zone is
only 2 cells wide: the zone must span several cells for any R to carry over.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp

__all__ = ["scale_E", "scale_R", "scale_coupling", "transmission_length"]


def _ratio(cell_from_m, cell_to_m, length_scale):
    for name, v in (
        ("cell_from_m", cell_from_m),
        ("cell_to_m", cell_to_m),
        ("length_scale", length_scale),
    ):
        if not float(v) > 0:
            raise ValueError(f"{name}={v!r}: expected a length ratio or size > 0")
    return float(cell_to_m) / (float(cell_from_m) * float(length_scale))


def transmission_length(E, cell_m):
    """CA transmission length ``L = c E / (1 - E)`` (m): the deep-column base
    stress is ``rho g L``."""
    E = jnp.asarray(E)
    return cell_m * E / (1 - E)


def scale_E(E, cell_from_m: float, cell_to_m: float, length_scale: float = 1.0):
    """E (or E_min values) calibrated on cells of ``cell_from_m`` for cells of
    ``cell_to_m`` in a column ``length_scale`` times larger (module docstring)."""
    E = jnp.asarray(E)
    k = _ratio(cell_from_m, cell_to_m, length_scale)
    return 1.0 / (1.0 + k * (1.0 - E) / E)


def scale_R(R, cell_from_m: float, cell_to_m: float, length_scale: float = 1.0):
    """R calibrated on cells of ``cell_from_m`` for cells of ``cell_to_m`` in a
    column ``length_scale`` times larger: ``R ** sqrt(c' / (lambda_L c))``, an
    empirical rule (module docstring)."""
    R = jnp.asarray(R)
    return R ** (_ratio(cell_from_m, cell_to_m, length_scale) ** 0.5)


def scale_coupling(
    coupling, cell_from_m: float, cell_to_m: float, length_scale: float = 1.0
):
    """A :class:`jaxcave.coupled.StressCoupling` (or anything with fields ``E``,
    ``R`` and a ``PiecewiseLinear`` ``E_min``) moved to another cell size and
    geometric scale: E and the E_min values by :func:`scale_E`, R by
    :func:`scale_R`, the E_min knot heights times ``length_scale``. s (an exponent
    over cell-unit distances) is kept."""
    E_min = coupling.E_min
    return eqx.tree_at(
        lambda c: (c.E, c.R, c.E_min.knots_x, c.E_min.values),
        coupling,
        (
            scale_E(coupling.E, cell_from_m, cell_to_m, length_scale),
            scale_R(coupling.R, cell_from_m, cell_to_m, length_scale),
            E_min.knots_x * length_scale,
            scale_E(E_min.values, cell_from_m, cell_to_m, length_scale),
        ),
    )
