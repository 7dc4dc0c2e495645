"""Travel-distance breakage (Paper 2; thesis General conclusions).

Two models of the tube tests of Paper 2 (gravel, concrete, clay drawn through
vertical PVC tubes at 20 cm/min; 6 m means twice through the 3 m tube):

- the d50 reduction ratio ``R50 = (d50_initial - d50_final) / d
  = alpha (sigma_v / UCS)^beta`` (General conclusions), with ``sigma_v`` the Janssen
  mean vertical stress at the bottom of the tube (Paper 2 Eq. 3, ``R_h = 0.0275 m``,
  ``k = 1 - sin(phi)``) and ``d`` the travel distance;
- a BCCM travel variant: the BCCM plug-flow solution with residence time
  proportional to the distance travelled, ``tau = d / v`` with ``v = 0.2 m/min``,
  and ``sigma_v`` from Janssen as above, started from a feed PSD *reconstructed*
  from the distance-0 percentiles (Table 2 gives only d10, d50, d80 and Cu).
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, ArrayLike

from jaxcave._validate import is_concrete
from jaxcave.calibration import FitResult, Positive, least_squares, transforms_like

from ._plug_flow import AbstractPlugFlowSolver, Expm
from ._psd import PSD
from ._reconstruct import fit_swebrec
from ._residence import travel_residence_time

#: Hydraulic radius of the 0.11 m PVC tubes (Paper 2 section 5), m.
TUBE_HYDRAULIC_RADIUS_M = 0.0275
#: Draw velocity of the tube tests (Paper 2 section 3.3), m/min.
TUBE_DRAW_VELOCITY_M_MIN = 0.2
#: The longest tube; longer travel distances are repeated passes through it, m.
TUBE_MAX_LENGTH_M = 3.0
#: Top size of the gravel and concrete feeds (Paper 2 section 3.2), mm.
TUBE_TOP_SIZE_MM = 25.4


def tube_depth(distance_m: ArrayLike) -> Array:
    """Tube length used for a travel distance: the distance itself up to 3 m, the
    3 m tube for longer distances (6 m = twice through the 3 m tube)."""
    return jnp.minimum(jnp.asarray(distance_m), TUBE_MAX_LENGTH_M)


def tube_vertical_stress(material, distance_m: ArrayLike) -> Array:
    """Janssen mean vertical stress (Pa) at the bottom of the tube used for
    ``distance_m`` (Paper 2 Eq. 3).

    Args:
        material: a :class:`jaxcave.data.TravelDistanceMaterial`.
        distance_m: travel distance(s), m.
    """
    from jaxcave.stress import janssen_vertical_stress

    z = tube_depth(distance_m)
    return janssen_vertical_stress(
        z,
        hydraulic_radius_m=jnp.asarray(TUBE_HYDRAULIC_RADIUS_M, z.dtype),
        bulk_density_kg_m3=jnp.asarray(material.bulk_density_kg_m3, z.dtype),
        phi_deg=jnp.asarray(material.internal_friction_deg, z.dtype),
        phi_w_deg=jnp.asarray(material.wall_friction_deg, z.dtype),
    )


class R50Model(eqx.Module):
    """``R50 = alpha (sigma_v / UCS)^beta`` (thesis General conclusions).

    Attributes:
        alpha: mm of d50 lost per m of travel at ``sigma_v = UCS`` (mm/m), finite
            and > 0 (a non-positive alpha would grow d50 with travel, or stop
            breakage altogether).
        beta: dimensionless exponent, finite and >= 0 (a negative beta would
            break less under more stress; 0: stress-independent breakage).

    Concrete values are checked when the model is built (``ValueError`` naming
    the field and value); traced ones (inside a fit) are not.
    """

    alpha: ArrayLike
    beta: ArrayLike

    def __check_init__(self):
        for name, ok, expected in (
            ("alpha", lambda v: v > 0, "a finite value > 0 (mm/m)"),
            ("beta", lambda v: v >= 0, "a finite value >= 0 (dimensionless)"),
        ):
            v = getattr(self, name)
            if is_concrete(v):
                a = np.asarray(v, dtype=float)
                if not np.all(np.isfinite(a) & ok(a)):
                    raise ValueError(f"R50Model.{name}={v!r}: expected {expected}")

    def r50(self, sigma_v_Pa: ArrayLike, ucs_MPa: ArrayLike) -> Array:
        """Reduction ratio R50 in mm of d50 per m travelled.

        Args:
            sigma_v_Pa: mean vertical stress, Pa.
            ucs_MPa: uniaxial compressive strength, MPa.
        """
        ratio = jnp.asarray(sigma_v_Pa) / (jnp.asarray(ucs_MPa) * 1e6)
        return self.alpha * ratio**self.beta

    def d50(self, d50_initial_mm, distance_m, sigma_v_Pa, ucs_MPa) -> Array:
        """``d50_final = d50_initial - R50 d`` (mm), ``d = distance_m`` in m,
        ``sigma_v_Pa`` in Pa, ``ucs_MPa`` in MPa."""
        return d50_initial_mm - self.r50(sigma_v_Pa, ucs_MPa) * distance_m


@dataclasses.dataclass(frozen=True)
class TravelData:
    """The tube-test table as arrays (one row per material and distance > 0)."""

    material: tuple[str, ...]
    distance_m: np.ndarray
    sigma_v_Pa: np.ndarray
    ucs_MPa: np.ndarray
    d_initial_mm: np.ndarray  # (rows, 3): d10, d50, d80 at distance 0
    d_measured_mm: np.ndarray  # (rows, 3)


def travel_data(dtype=np.float64, *, psd_path=None, materials_path=None) -> TravelData:
    """The tube tests of Paper 2 (Table 2) as arrays, ready for :func:`fit_r50`.

    Rows of ``travel_distance_psd.csv`` with distance > 0, joined with the
    materials table (UCS) and the Janssen stress at the tube bottom
    (:func:`tube_vertical_stress`, Paper 2 Eq. 3).

    Args:
        dtype: NumPy dtype of the arrays (float64 by default).
        psd_path, materials_path: a user's files with the columns of the bundled
            ``travel_distance_psd.csv`` and ``travel_distance_materials.csv``
            (default: the bundled ones); tests in Paper 2's tube set-up
            (:data:`TUBE_HYDRAULIC_RADIUS_M`, tubes up to
            :data:`TUBE_MAX_LENGTH_M`).

    Returns:
        :class:`TravelData`: distances in m, ``sigma_v`` in Pa, UCS in MPa, the
        distance-0 and measured (d10, d50, d80) in mm. Raises
        :class:`jaxcave.data.DataFormatError` (a ``ValueError``) for a material
        without properties or without a distance-0 row, or no row beyond 0 m.
    """
    from jaxcave.data import (
        DataFormatError,
        load_travel_distance_materials,
        load_travel_distance_psd,
    )

    mats = {m.material: m for m in load_travel_distance_materials(materials_path)}
    psd = load_travel_distance_psd(psd_path)
    where = "travel_distance_psd.csv" if psd_path is None else str(psd_path)
    init = {r.material: r for r in psd if r.travel_distance_m == 0}
    rows = [r for r in psd if r.travel_distance_m > 0]
    for r in psd:
        if r.material not in mats:
            raise DataFormatError(
                f"{where}: material {r.material!r} has no row in the materials "
                f"table (materials: {', '.join(sorted(mats))})"
            )
        if r.material not in init:
            raise DataFormatError(
                f"{where}: material {r.material!r} has no travel_distance_m = 0 "
                "row (the initial d10, d50, d80)"
            )
    if not rows:
        raise DataFormatError(f"{where}: no test with travel_distance_m > 0")
    dist = np.array([r.travel_distance_m for r in rows], dtype)
    sig = np.array(
        [
            float(tube_vertical_stress(mats[r.material], r.travel_distance_m))
            for r in rows
        ],
        dtype,
    )
    ucs = np.array([mats[r.material].UCS_MPa for r in rows], dtype)
    di = np.array([[init[r.material].d10_mm, init[r.material].d50_mm,
                    init[r.material].d80_mm] for r in rows], dtype)  # fmt: skip
    dm = np.array([[r.d10_mm, r.d50_mm, r.d80_mm] for r in rows], dtype)
    return TravelData(tuple(r.material for r in rows), dist, sig, ucs, di, dm)


def fit_r50(
    data: TravelData, start: R50Model | None = None
) -> tuple[R50Model, FitResult]:
    """Fit ``alpha, beta`` of ``R50 = alpha (sigma_v/UCS)^beta`` (thesis General
    conclusions) by least squares on the final d50 (mm) of every material and
    distance > 0 (Levenberg-Marquardt, alpha > 0 by softplus).

    Args:
        data: :func:`travel_data` (or a subset with the same fields).
        start: starting :class:`R50Model`; default ``alpha = 1 mm/m,
            beta = 0.3`` (a weak stress dependence).

    Returns:
        ``(R50Model, FitResult)``; residuals of the fit are in mm of d50.
    """
    start = R50Model(jnp.asarray(1.0), jnp.asarray(0.3)) if start is None else start
    args = tuple(
        jnp.asarray(v)
        for v in (data.d_initial_mm[:, 1], data.distance_m, data.sigma_v_Pa,
                  data.ucs_MPa, data.d_measured_mm[:, 1])
    )  # fmt: skip

    def residuals(model, args):
        d0, dist, sig, ucs, meas = args
        return model.d50(d0, dist, sig, ucs) - meas

    fit = least_squares(
        residuals, start, transforms_like(start, alpha=Positive()), args
    )
    return fit.params, fit


# --- BCCM travel variant ------------------------------------------------------


def travel_sieves(n: int = 18, dtype=None) -> Array:
    """A sqrt(2) sieve series from 25.4 mm, top first; our choice (an assumption)
    for the reconstructed tube PSDs of Paper 2.

    Args:
        n: number of sieves (the last interval is the pan); 18 reaches 0.22 mm.
        dtype: array dtype.

    Returns:
        ``(n,)`` sizes in mm, strictly decreasing.
    """
    k = jnp.arange(n, dtype=dtype)
    return jnp.asarray(TUBE_TOP_SIZE_MM, dtype) * jnp.asarray(2.0, dtype) ** (-k / 2)


def reconstruct_feed(record, sizes: ArrayLike) -> PSD:
    """Feed PSD *reconstructed* from the distance-0 row of Paper 2 Table 2: a
    Swebrec curve through (d10, d50, d60 = Cu d10, d80), with ``xmax`` the 25.4 mm
    top size for gravel and concrete and profiled for clay (its top size is not
    given). This is a reconstruction, not measured data.

    Args:
        record: a :class:`jaxcave.data.TravelDistancePSD` row (distance 0).
        sizes: ``(n,)`` sieve sizes, mm, decreasing (e.g. :func:`travel_sieves`).

    Returns:
        The reconstructed feed :class:`PSD` on ``sizes``.
    """
    sizes = jnp.asarray(sizes)
    p = jnp.asarray([0.1, 0.5, 0.6, 0.8], sizes.dtype)
    d = jnp.asarray(
        [record.d10_mm, record.d50_mm, record.Cu * record.d10_mm, record.d80_mm],
        sizes.dtype,
    )
    xmax = TUBE_TOP_SIZE_MM if record.material in ("gravel", "concrete") else None
    return fit_swebrec(p, d, xmax=xmax).to_psd(sizes)


def bccm_travel_percentiles(
    model,
    feed: PSD,
    distance_m: ArrayLike,
    sigma_v_Pa: ArrayLike,
    solver: AbstractPlugFlowSolver = Expm(),
) -> Array:
    """(d10, d50, d80) in mm after travelling ``distance_m``: the BCCM plug-flow
    solution (Paper 1 Eqs. 2-3) with ``tau = d / (0.2 m/min)`` (Paper 2 draw
    velocity), vmapped over distances.

    Args:
        model: a :class:`BCCM`.
        feed: the feed :class:`PSD` at distance 0.
        distance_m: ``(p,)`` travel distances, m, >= 0.
        sigma_v_Pa: ``(p,)`` mean vertical stresses, Pa (e.g.
            :func:`tube_vertical_stress`).
        solver: plug-flow solver.

    Returns:
        ``(p, 3)`` array of (d10, d50, d80) in mm.
    """
    dtype = feed.sizes.dtype
    q = jnp.asarray([0.1, 0.5, 0.8], dtype)

    def one(dist, sig):
        tau = travel_residence_time(dist, TUBE_DRAW_VELOCITY_M_MIN)
        m = model.fractions(feed.sizes, feed.fractions, sig * 1e-6, tau, solver)
        return PSD(feed.sizes, m).percentile(q)

    return jax.vmap(one)(jnp.asarray(distance_m, dtype), jnp.asarray(sigma_v_Pa, dtype))


def default_travel_start(dtype=None):
    """Documented starting point of the BCCM travel fit: ``S1E = 2000 /(day MPa)``
    (so ``S tau ~ 0.01`` per metre at the ~2 kPa tube stress), ``Z1 = Z2 = 0``
    (size-independent rate), ``alpha1 = 0.5, alpha2 = 1, alpha3 = 2``."""
    from ._breakage import NormalizedBreakage
    from ._model import BCCM
    from ._selection import SelectionFunction

    def a(v):
        return jnp.asarray(v, dtype)

    return BCCM(
        SelectionFunction(a(2000.0), a(0.0), a(0.0)),
        NormalizedBreakage(a(0.5), a(1.0), a(2.0)),
    )


def fit_bccm_travel(
    feed: PSD,
    distance_m: ArrayLike,
    sigma_v_Pa: ArrayLike,
    measured_mm: ArrayLike,
    start=None,
    *,
    solver: AbstractPlugFlowSolver = Expm(),
    max_steps: int = 300,
):
    """Fit the normalized BCCM travel variant to one material's (d10, d50, d80)
    trajectories (mm) by Levenberg-Marquardt on the size residuals (mm)
    (Paper 1 Eq. 8 with percentile sizes instead of fractions).

    Args:
        feed: the (reconstructed) feed :class:`PSD` at distance 0.
        distance_m: ``(p,)`` travel distances, m.
        sigma_v_Pa: ``(p,)`` mean vertical stresses, Pa.
        measured_mm: ``(p, 3)`` measured (d10, d50, d80), mm.
        start: starting :class:`BCCM` (default :func:`default_travel_start`).
        solver: plug-flow solver.
        max_steps: Levenberg-Marquardt step limit.

    Returns:
        ``(model, FitResult)``: the fitted normalized :class:`BCCM`.
    """
    from ._fit import _from_model, _to_model

    dtype = feed.sizes.dtype
    start = default_travel_start(dtype) if start is None else start
    theta0 = _from_model(start, feed.sizes, normalized=True)
    from jaxcave.calibration import Interval

    transforms = transforms_like(
        theta0, S1E=Positive(), alpha1=Interval(0.0, 1.0), alpha2=Positive(),
        gap=Positive(),
    )  # fmt: skip
    args = (
        jnp.asarray(distance_m, dtype),
        jnp.asarray(sigma_v_Pa, dtype),
        jnp.asarray(measured_mm, dtype),
    )

    def residuals(theta, args):
        dist, sig, meas = args
        model = _to_model(theta, feed.sizes)
        return jnp.ravel(bccm_travel_percentiles(model, feed, dist, sig, solver) - meas)

    fit = least_squares(residuals, theta0, transforms, args, max_steps=max_steps)
    return _to_model(fit.params, feed.sizes), fit
