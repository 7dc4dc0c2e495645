"""Static calibration of the CA stress model to the thesis's physical models.

Paper 4, section 3.3 and Table 5: for each of 9 set-ups, E is calibrated to the
measured mean base stress and s ~ N(mu_s, sigma_s) to its standard deviation
(Eq. 6). Here the fit is by gradients with ``jaxcave.calibration.least_squares``
(Levenberg-Marquardt) on reparameterised Monte Carlo statistics with common random
numbers: the standard normals ``eps`` of every replicate are drawn once, so the
residuals are smooth deterministic functions of (E, mu_s, sigma_s).

Choices (see ``docs/stress.md``):

- Grid: the model's width x length x height in cells of the thesis's size; a
  dimension that is not a whole number of cells is rounded half up (Orellana
  0.35 m -> 18 cells, Castro et al. 0.23 m -> 12 cells of 0.02 m). Bulk density.
- Boundary: :class:`RenormaliseAtWalls` by default. With :class:`DropAtWalls` the
  measured mean of Castro et al. (19.65 kPa) is out of reach even at E = 1 (about
  13.7 kPa on the 35 x 12 x 125 grid), and the thesis's E values for Orellana and
  Castro et al. reproduce the measured means through Eq. 5, i.e. without wall loss.
- Statistics: the base stress of every floor cell of every replicate, pooled:
  mean and (population) std, what a single-cell sensor at a random place in a
  random filling would see (:func:`base_stress_statistics`, ``over="cells"``).
- Identifiability: 2 targets, 3 parameters. mu_s is held at the thesis's value
  (``Fixed``) and a weak prior ``prior_weight * log(sigma_s / sigma_s_thesis)``
  keeps sigma_s bounded where the std cannot be matched.
"""

import dataclasses
import math
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcave.calibration import (
    Fixed,
    Interval,
    Positive,
    common_random_normals,
    least_squares,
    transforms_like,
)
from jaxcave.data import StressStaticModel, load_stress_static_models

from ._ca import CAStressParams, StressGrid, base_stress_statistics, ca_stress
from ._ca_boundary import AbstractBoundary, RenormaliseAtWalls


def _cells(length_m: float, cell_m: float) -> int:
    # Round half up; the 1e-9 absorbs 0.35 / 0.02 = 17.4999999...
    return max(1, math.floor(length_m / cell_m + 0.5 + 1e-9))


def static_model_grid(model: StressStaticModel, dtype=None) -> StressGrid:
    """Homogeneous :class:`StressGrid` of one physical model (Paper 4, Table 1).

    Cells of ``model.cell_size_m``; width (x), length (y) and height (z) rounded
    half up to whole cells; every cell has the bulk density.
    """
    c = model.cell_size_m
    shape = tuple(_cells(v, c) for v in (model.width_m, model.length_m, model.height_m))
    return StressGrid.homogeneous(shape, model.bulk_density_kg_m3, c, dtype=dtype)


def eq5_buoyancy(ratio: float, n: int) -> float:
    """E with (1/n) sum_{i=1}^n E^i = ratio (Paper 4, Eq. 5), by bisection.

    ``ratio`` is base stress over the hydrostatic rho g H, in (0, 1].
    """
    if not 0.0 < ratio <= 1.0:
        raise ValueError(f"eq5_buoyancy: ratio must be in (0, 1], got {ratio}")
    lo, hi = 0.0, 1.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        val = sum(mid**i for i in range(1, n + 1)) / n
        lo, hi = (mid, hi) if val < ratio else (lo, mid)
    return 0.5 * (lo + hi)


@dataclasses.dataclass(frozen=True)
class StaticCalibration:
    """Result of :func:`calibrate_static_model` (stresses in kPa, E in %)."""

    model: StressStaticModel
    grid_shape: tuple[int, int, int]
    params: CAStressParams
    sigma_sim_mean_kPa: float
    sigma_sim_std_kPa: float
    converged: bool
    n_steps: int
    report: str
    seconds: float

    def row(self) -> dict:
        """One row of ``results/stress_static_calibration.csv``."""
        m = self.model
        return {
            "test": m.test,
            "sigma_exp_mean_kPa": m.sigma_exp_mean_kPa,
            "sigma_exp_std_kPa": m.sigma_exp_std_kPa,
            "sigma_sim_mean_kPa": self.sigma_sim_mean_kPa,
            "sigma_sim_std_kPa": self.sigma_sim_std_kPa,
            "E_fit_percent": 100.0 * float(self.params.E),
            "E_thesis_percent": m.E_percent_calibrated,
            "s_mean_fit": float(self.params.mu_s),
            "s_std_fit": float(self.params.sigma_s),
            # 1: the Levenberg-Marquardt tolerances were met; 0: it stopped at
            # max_steps (the CLI prints a warning line for each such fit)
            "converged": int(bool(self.converged)),
            "lm_steps": int(self.n_steps),
        }


def _statistics(params, grid, eps, boundary):
    def one(e):
        return ca_stress(
            grid, params, eps=e, boundary=boundary, save_field=False
        ).base_stress_Pa

    return base_stress_statistics(jax.vmap(one)(eps))


def calibrate_static_model(
    model: StressStaticModel,
    *,
    key: jax.Array | None = None,
    n_replicates: int = 10,
    boundary: AbstractBoundary = RenormaliseAtWalls(),
    fit_mu_s: bool = True,
    mean_weight: float = 10.0,
    prior_weight: float = 0.05,
    max_steps: int = 200,
) -> StaticCalibration:
    """Fit E (and sigma_s, optionally mu_s) of one set-up by Levenberg-Marquardt.

    Arguments:
        model: a record of ``load_stress_static_models()``.
        key: key of the common random normals (default ``key(model.test)``).
        n_replicates: Monte Carlo replicates (the thesis ran 10).
        boundary: wall treatment (default :class:`RenormaliseAtWalls`, see module).
        fit_mu_s: fit mu_s too (default); False holds it at the thesis's value.
        mean_weight: weight of the relative mean error against the relative std
            error (the mean is the primary target; the std follows as it can).
        prior_weight: weight of the log-prior residuals pulling sigma_s (and mu_s
            when fitted) towards the thesis's values.
        max_steps: Levenberg-Marquardt iterations.

    Returns:
        :class:`StaticCalibration`. Residuals: relative errors of mean and std.
    """
    t0 = time.perf_counter()
    grid = static_model_grid(model)
    dtype = grid.density_kg_m3.dtype
    key = jax.random.key(model.test) if key is None else key
    eps = common_random_normals(key, grid.shape, n_replicates).astype(dtype)
    nz = grid.shape[2]
    hydro_kPa = model.bulk_density_kg_m3 * 9.81 * nz * model.cell_size_m / 1e3
    E0 = eq5_buoyancy(min(model.sigma_exp_mean_kPa / hydro_kPa, 1.0), nz)
    E0 = min(max(E0, 0.02), 0.9995)
    sd0 = max(model.s_std, 1e-3)
    params0 = CAStressParams(
        jnp.asarray(E0, dtype), jnp.asarray(model.s_mean, dtype), sd0
    )
    transforms = transforms_like(
        params0,
        E=Interval(0.0, 1.0),
        mu_s=Interval(-100.0, 100.0) if fit_mu_s else Fixed(),
        sigma_s=Positive(),
    )
    target = jnp.asarray(
        [model.sigma_exp_mean_kPa * 1e3, model.sigma_exp_std_kPa * 1e3], dtype
    )
    weights = jnp.asarray([mean_weight, 1.0], dtype)
    mu_ref = jnp.asarray(model.s_mean, dtype)
    mu_scale = jnp.asarray(max(abs(model.s_mean), 1.0), dtype)

    def residuals(p, args):
        mean, std = _statistics(p, grid, eps, boundary)
        r = (jnp.stack([mean, std]) - target) / target * weights
        prior = [prior_weight * jnp.log(p.sigma_s / sd0)]
        if fit_mu_s:
            prior.append(prior_weight * (p.mu_s - mu_ref) / mu_scale)
        return jnp.concatenate([r, jnp.stack(prior).astype(dtype)])

    fit = least_squares(
        residuals, params0, transforms, rtol=1e-6, atol=1e-6, max_steps=max_steps
    )
    mean, std = _statistics(fit.params, grid, eps, boundary)
    return StaticCalibration(
        model=model,
        grid_shape=grid.shape,
        params=fit.params,
        sigma_sim_mean_kPa=float(mean) / 1e3,
        sigma_sim_std_kPa=float(std) / 1e3,
        converged=fit.converged,
        n_steps=fit.n_steps,
        report=fit.report(),
        seconds=time.perf_counter() - t0,
    )


def calibrate_static_models(
    models: list[StressStaticModel] | None = None, **kwargs
) -> list[StaticCalibration]:
    """:func:`calibrate_static_model` for every set-up (default: the 9 of Table 5).

    Keyword arguments go to :func:`calibrate_static_model`.
    """
    models = load_stress_static_models() if models is None else models
    return [calibrate_static_model(m, **kwargs) for m in models]


CSV_COLUMNS = (
    "test",
    "sigma_exp_mean_kPa",
    "sigma_exp_std_kPa",
    "sigma_sim_mean_kPa",
    "sigma_sim_std_kPa",
    "E_fit_percent",
    "E_thesis_percent",
    "s_mean_fit",
    "s_std_fit",
    "converged",
    "lm_steps",
)


NOT_IDENTIFIED = "n.i."  # the table's mark of a parameter a fit did not identify
TARGET_MET = 0.01  # relative miss of a target below which its parameter is shown


def identified(r: StaticCalibration) -> tuple[bool, bool]:
    """``(E, s)``: whether the fit identified E (the mean's parameter) and mu_s,
    sigma_s (the std's): always when it converged; else where the simulated
    statistic is within :data:`TARGET_MET` of the measured one."""
    if r.converged:
        return True, True
    m = r.model

    def met(sim, exp):
        return bool(abs(sim - exp) <= TARGET_MET * abs(exp))

    return (
        met(r.sigma_sim_mean_kPa, m.sigma_exp_mean_kPa),
        met(r.sigma_sim_std_kPa, m.sigma_exp_std_kPa),
    )


def calibration_table(results: list[StaticCalibration]) -> str:
    """The fitted values beside the measured and the thesis's, as text.

    Units in the headers (stresses kPa, E %, the exponent s of Eq. 4 has none).
    A fit that stopped before its tolerances (``converged`` False) has not
    identified the parameters whose target it missed: E is shown only where the
    simulated mean is within :data:`TARGET_MET` of the measured one, mu_s and
    sigma_s only where the std is; otherwise ``n.i.`` (the last iterate is in the
    CSV, with ``converged`` 0). The simulated stresses are those of the last
    iterate.
    """
    head = (
        f"{'test':>4} {'model':<32} {'grid cells':>12} {'exp mean':>9} "
        f"{'sim mean':>9} {'exp std':>8} {'sim std':>8} {'E fit':>7} "
        f"{'E thesis':>8} {'mu_s':>6} {'sigma_s':>7} {'converged':>9}"
    )
    units = (
        f"{'':>4} {'':<32} {'':>12} {'kPa':>9} {'kPa':>9} {'kPa':>8} {'kPa':>8} "
        f"{'%':>7} {'%':>8} {'-':>6} {'-':>7} {'':>9}"
    )
    lines = [head, units]
    for r in results:
        row = r.row()
        shape = "x".join(str(n) for n in r.grid_shape)
        e_ok, s_ok = identified(r)
        e = f"{row['E_fit_percent']:>7.2f}" if e_ok else f"{NOT_IDENTIFIED:>7}"
        mu = f"{row['s_mean_fit']:>6.2f}" if s_ok else f"{NOT_IDENTIFIED:>6}"
        sd = f"{row['s_std_fit']:>7.3f}" if s_ok else f"{NOT_IDENTIFIED:>7}"
        lines.append(
            f"{row['test']:>4} {r.model.model:<32} {shape:>12} "
            f"{row['sigma_exp_mean_kPa']:>9.3f} {row['sigma_sim_mean_kPa']:>9.3f} "
            f"{row['sigma_exp_std_kPa']:>8.3f} {row['sigma_sim_std_kPa']:>8.3f} "
            f"{e} {row['E_thesis_percent']:>8.2f} {mu} {sd} "
            f"{'yes' if r.converged else 'no':>9}"
        )
    if not all(all(identified(r)) for r in results):
        lines.append(
            f"{NOT_IDENTIFIED}: not identified: the fit stopped before its "
            f"tolerances with this parameter's target missed by more than "
            f"{100 * TARGET_MET:g} % (its last iterate is in the CSV, converged = 0)"
        )
    return "\n".join(lines)


def write_calibration_csv(results: list[StaticCalibration], path) -> None:
    """Write the rows of ``results`` with :data:`CSV_COLUMNS`."""
    rows = [r.row() for r in results]
    with open(path, "w") as f:
        f.write(",".join(CSV_COLUMNS) + "\n")
        for row in rows:
            f.write(",".join(_fmt(row[c]) for c in CSV_COLUMNS) + "\n")


def _fmt(v) -> str:
    if isinstance(v, int | np.integer):
        return str(int(v))
    return f"{float(v):.15g}"  # the report CSVs' precision (jaxcave.io.write_csv)
