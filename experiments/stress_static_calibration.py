"""Calibrate the CA stress model to the 9 static physical-model set-ups (Paper 4).

Fits E, mu_s and sigma_s of each set-up of ``stress_static_physical_models.csv`` to
the measured mean and standard deviation of the base vertical stress by
Levenberg-Marquardt on reparameterised Monte Carlo statistics (10 replicates,
common random numbers), prints the fit beside the thesis's Table 5 and writes
``results/stress_static_calibration.csv`` and ``results/stress_static_calibration.png``.

Run from the repository root: ``python experiments/stress_static_calibration.py``;
``--quick`` (CI) fits the set-ups of ``QUICK_TESTS`` only and checks each fitted E
and simulated mean against the generated table (docs/generated/
stress_static_calibration.json) within 0.05 percentage points of E and 0.5 % of the
mean: the fits are deterministic (common random numbers, fixed keys), so only the
float reordering of another machine moves them.
"""

import os
import pathlib
import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from jaxcave import _docs  # noqa: E402
from jaxcave.calibration import ConvergenceWarning  # noqa: E402
from jaxcave.data import load_stress_static_models  # noqa: E402
from jaxcave.stress import (  # noqa: E402
    calibrate_static_models,
    calibration_table,
    write_calibration_csv,
)


def _figure(results, path):
    fig, axes = plt.subplots(1, 2, figsize=(10, 4.2))
    for ax, what in zip(axes, ("mean", "std"), strict=True):
        exp = [getattr(r.model, f"sigma_exp_{what}_kPa") for r in results]
        sim = [getattr(r, f"sigma_sim_{what}_kPa") for r in results]
        thesis = [getattr(r.model, f"sigma_sim_{what}_kPa") for r in results]
        ax.loglog(exp, sim, "o", label="jaxcave fit")
        ax.loglog(exp, thesis, "x", label="thesis (Table 5)")
        lo, hi = min(exp + sim) * 0.7, max(exp + sim) * 1.4
        ax.plot([lo, hi], [lo, hi], "k:", lw=1)
        for r, x, y in zip(results, exp, sim, strict=True):
            ax.annotate(str(r.model.test), (x, y), fontsize=8)
        ax.set_xlabel(f"measured {what} base stress (kPa)")
        ax.set_ylabel(f"simulated {what} (kPa)")
        ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


#: the set-ups of the quick mode (the smallest grids; every boundary kind)
QUICK_TESTS = (1, 2, 3)


def main(out_dir: str = "results", quick: bool = False) -> list:
    """Run the calibration, print the table, write the CSV and the figure."""
    t0 = time.perf_counter()
    models = load_stress_static_models()
    if quick:
        models = [m for m in models if m.test in QUICK_TESTS]
        out_dir = str(pathlib.Path(out_dir) / "quick")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", ConvergenceWarning)
        results = calibrate_static_models(models)
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    write_calibration_csv(results, out / "stress_static_calibration.csv")
    _figure(results, out / "stress_static_calibration.png")
    print(calibration_table(results))
    worst = max(
        abs(r.sigma_sim_mean_kPa / r.model.sigma_exp_mean_kPa - 1) for r in results
    )
    print(f"largest relative error of the mean: {100 * worst:.2f} %")
    n_warn = sum(issubclass(w.category, ConvergenceWarning) for w in caught)
    if n_warn:
        print(f"{n_warn} fit(s) stopped at max_steps (see 'conv' column)")
    rows, head = [], {}
    for r in results:
        row = r.row()
        cells = [("sigma_exp_mean_kPa", 2), ("sigma_sim_mean_kPa", 2),
                 ("sigma_exp_std_kPa", 2), ("sigma_sim_std_kPa", 2),
                 ("E_fit_percent", 2), ("E_thesis_percent", 2), ("s_mean_fit", 2),
                 ("s_std_fit", 3)]  # fmt: skip
        rows.append(
            [row["test"], r.model.model]
            + [f"{row[c]:.{d}f}" for c, d in cells]
            + ["yes" if r.converged else "no"]
        )
        t = row["test"]
        head[f"E fit % test {t}"] = dict(
            value=row["E_fit_percent"], tol=0.05, why="deterministic fit"
        )
        head[f"sim mean kPa test {t}"] = dict(
            value=row["sigma_sim_mean_kPa"],
            tol=0.005 * row["sigma_exp_mean_kPa"], why="0.5 %",
        )  # fmt: skip
    _docs.write_table(
        "stress_static_calibration",
        "CA stress model fitted to the static set-ups of Paper 4 Table 5 (E, mu_s, "
        "sigma_s; 10 replicates, common random numbers; walls renormalised); role: fit",
        ["test", "set-up", "measured mean (kPa)", "ours mean", "measured std",
         "ours std", "E fit (%)", "E thesis (%)", "s mean", "s std", "converged"],
        rows,
        quick=quick,
        headline=head,
        notes=f"Largest relative error of the mean: {100 * worst:.2f} %.",
    )  # fmt: skip
    print(f"wrote {out / 'stress_static_calibration.csv'}")
    print(f"ran in {time.perf_counter() - t0:.1f} s on {os.cpu_count()} cores")
    if quick:
        _docs.finish_quick("stress_static_calibration")
    return results


if __name__ == "__main__":
    a = [x for x in sys.argv[1:] if x != "--quick"]
    main(*a, quick="--quick" in sys.argv[1:])
