"""The fines-migration physical model of Paper 5 (1:50) replicated at mine scale.

python experiments/fines_physical_model.py          # 2 replicates per (set-up, m)
python experiments/fines_physical_model.py --full   # 5 replicates

The 8 set-ups of ``load_fines_migration_experiments()`` (Paper 5 Table 3) at mine
scale (lengths x 50), fines drawn vs mass drawn for m in a sweep that contains the
calibrated m of every set-up (Table 4), and the m vs Cu relation (Eq. 5, m ~ 1/Cu)
fitted to Table 4 with ``jaxcave.calibration.least_squares``. The model's plan size,
drawbell cells and the mass drawn are RECONSTRUCTED (Figures 6-7 are not
transcribed; see jaxcave/scenarios/_fines_physical_model.py). Writes
results/fines_physical_model.csv (experiment, m, replicate, mass_drawn_t,
fines_drawn_t; cumulative, one row per period) and results/fines_physical_model.png,
and the tables docs/fragmentation_during_flow.md includes
(results/fines_physical_model*.json). The flow runs the sequential order, given
explicitly.

``--quick`` (CI): the calibrated m of each set-up only (not the sweep), 2
replicates, into results/quick/; the fines drawn are checked against the generated
table within 4 combined standard errors of the replicate means, the m(Cu) fits
(deterministic least squares) within 1e-3.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import time

import jax
import numpy as np

from jaxcave import _docs, flow
from jaxcave.data import load_fines_migration_experiments
from jaxcave.scenarios import (
    M_VS_CU_MODELS,
    fines_model,
    fines_schedule,
    fit_m_vs_cu,
    predict_m,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
M_SWEEP = (0.0, 0.1, 0.5, 1.0, 1.5, 2.0)


def main():
    jax.config.update("jax_enable_x64", True)  # the m(Cu) fits converge to 1e-8
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    reps, periods = (5, 20) if args.full else (2, 12)
    t0 = time.time()
    recs = load_fines_migration_experiments()
    m_values = sorted(set(M_SWEEP) | {r.m_calibrated for r in recs})
    se = {}
    rows, final = [], {}
    for rec in recs:
        bm, dps, active = fines_model(rec)
        sched = fines_schedule(bm, active, periods)
        for m in m_values:
            if args.quick and m != rec.m_calibrated:
                continue
            keys = jax.random.split(jax.random.key(1000 * rec.experiment), reps)
            params = flow.FlowParams(3.4, m, order="sequential")
            _, h = flow.simulate_ensemble(
                bm, dps, sched, params, keys=keys, progress=False
            )
            mass = np.cumsum(np.asarray(h.tonnes).sum(-1), axis=1)  # (R, P)
            fines = np.cumsum(np.asarray(h.tonnes_by_material)[..., 1].sum(-1), 1)
            for r in range(reps):
                for p in range(periods):
                    rows.append((rec.experiment, m, r, mass[r, p], fines[r, p]))
            final[rec.experiment, m] = (mass[:, -1].mean(), fines[:, -1].mean())
            se[rec.experiment, m] = fines[:, -1].std(ddof=1) / np.sqrt(reps)
    out = ROOT / "results" / ("quick" if args.quick else "")
    out.mkdir(parents=True, exist_ok=True)
    trows, head = [], {}
    for rec in recs:
        m = rec.m_calibrated
        mass_t, fines_t = final[rec.experiment, m]
        trows.append([rec.experiment, rec.active_drawpoints, f"{rec.Cu_coarse:.1f}",
                      f"{m:g}", f"{mass_t:.0f}", f"{fines_t:.0f}",
                      f"{se[rec.experiment, m]:.0f}"])  # fmt: skip
        head[f"fines t set-up {rec.experiment}"] = dict(
            value=fines_t, se=se[rec.experiment, m]
        )
    _docs.write_table(
        "fines_physical_model",
        f"Fines drawn at the calibrated m of Paper 5 Table 4 (mine scale 1:50, "
        f"geometry reconstructed, n = 3.4, sequential order, {reps} replicates); "
        "role: predict",
        ["set-up", "drawpoints", "Cu", "m (Table 4)", "mass drawn (t)",
         "fines drawn (t)", "SE (t)"],
        trows, quick=args.quick, headline=head,
    )  # fmt: skip
    frows, head = [], {}
    for model in M_VS_CU_MODELS:
        for ex, lab in ((None, "all 8"), ((3, 7, 8), "3,7,8")):
            p, fit, rmse = fit_m_vs_cu(recs, model, ex)
            ps = ", ".join(f"{k} = {v:.3f}" for k, v in p.items())
            m31 = predict_m(p, model, 3.1)
            frows.append([model, lab, ps, f"{rmse:.3f}", f"{m31:.2f}",
                          "yes" if fit.converged else "no"])  # fmt: skip
            tol = dict(tol=1e-3, why="least squares")
            head[f"{model} {lab} RMS"] = dict(value=rmse, **tol)
            head[f"{model} {lab} m(3.1)"] = dict(value=m31, **tol)
    _docs.write_table(
        "fines_m_vs_cu",
        "m vs Cu fitted to Paper 5 Table 4 (least squares); thesis: m ~ 1/Cu, "
        "m = 0.4 for El Salvador (Cu 3.1); role: fit",
        ["model", "set-ups", "parameters", "RMS m", "m(Cu 3.1)", "converged"],
        frows, quick=args.quick, headline=head,
    )  # fmt: skip
    if args.quick:
        print(f"ran {time.time() - t0:.0f} s")
        return _docs.finish_quick("fines_physical_model")
    with open(out / "fines_physical_model.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["experiment", "m", "replicate", "mass_drawn_t", "fines_drawn_t"])
        w.writerows(rows)
    _figure(out / "fines_physical_model.png", recs, rows, m_values)

    print(
        "Paper 5 fines physical model at mine scale (1:50); plan size, drawbell "
        f"cells and mass drawn RECONSTRUCTED; {reps} replicates, n = 3.4"
    )
    head = " ".join(f"m={m:<5g}" for m in m_values)
    print(
        f"{'exp':>3} {'DPs':>3} {'Cu':>4} {'m thesis':>8} {'mass t':>8}  "
        f"fines t at {head}"
    )
    for rec in recs:
        mass = final[rec.experiment, m_values[0]][0]
        vals = " ".join(f"{final[rec.experiment, m][1]:7.0f}" for m in m_values)
        print(
            f"{rec.experiment:>3} {rec.active_drawpoints:>3} {rec.Cu_coarse:>4.1f} "
            f"{rec.m_calibrated:>8.1f} {mass:>8.0f}  {vals}"
        )
    print(
        "\nm vs Cu fitted to Table 4 (least squares); thesis: m ~ 1/Cu, m = 0.4 "
        "interpolated for El Salvador (Cu 3.1)"
    )
    print(f"{'model':>9} {'set-ups':>8} {'parameters':>28} {'RMS m':>6} {'m(3.1)':>6}")
    for model in M_VS_CU_MODELS:
        for ex, lab in ((None, "all 8"), ((3, 7, 8), "3,7,8")):
            p, fit, rmse = fit_m_vs_cu(recs, model, ex)
            ps = ", ".join(f"{k}={v:.3f}" for k, v in p.items())
            flag = "" if fit.converged else " (not converged)"
            print(
                f"{model:>9} {lab:>8} {ps:>28} {rmse:6.3f} "
                f"{predict_m(p, model, 3.1):6.2f}{flag}"
            )
    print(f"ran {time.time() - t0:.0f} s; wrote results/fines_physical_model.csv, .png")


def _figure(path, recs, rows, m_values):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a = np.asarray(rows, float)
    fig, axes = plt.subplots(2, 4, figsize=(15, 7), sharex=True, sharey=True)
    cmap = plt.get_cmap("viridis")
    for ax, rec in zip(axes.ravel(), recs, strict=True):
        for q, m in enumerate(m_values):
            sel = (a[:, 0] == rec.experiment) & (a[:, 1] == m)
            P = int(a[sel, 3].size / max(1, len(set(a[sel, 2]))))
            mass = a[sel, 3].reshape(-1, P).mean(0) / 1e3
            fines = a[sel, 4].reshape(-1, P).mean(0) / 1e3
            lw = 2.5 if m == rec.m_calibrated else 1.0
            ax.plot(
                mass,
                fines,
                color=cmap(q / max(1, len(m_values) - 1)),
                lw=lw,
                label=f"m={m:g}",
            )
        ax.set_title(
            f"set-up {rec.experiment} (Cu {rec.Cu_coarse}, m* {rec.m_calibrated:g})"
        )
    for ax in axes[1]:
        ax.set_xlabel("mass drawn (kt, mine scale)")
    for ax in axes[:, 0]:
        ax.set_ylabel("fines drawn (kt)")
    axes[0, 0].legend(fontsize=7)
    fig.suptitle(
        "Fines migration physical model at 1:50 (geometry reconstructed); "
        "thick: Table 4 calibrated m"
    )
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
