"""Travel-distance breakage (Paper 2): the R50 model and the BCCM travel variant
fitted to the tube tests (travel_distance_psd.csv, 1-6 m, three materials).

Writes results/travel_distance_fit.csv and results/travel_distance_fit.png, and the
table docs/comminution.md includes (results/travel_distance.json).
Run: python experiments/travel_distance.py; ``--quick`` (CI) runs the same fits (they
are deterministic and take seconds) into results/quick/ and checks alpha, beta and the
RMS errors against the generated table within 1 % (relative): a least-squares fit
that stops at its step budget moves by float reordering only.
"""

import csv
import os
import sys
import time
import warnings

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxcave import _docs  # noqa: E402
from jaxcave.calibration import ConvergenceWarning  # noqa: E402
from jaxcave.comminution import _travel as tr  # noqa: E402
from jaxcave.data import load_travel_distance_psd  # noqa: E402

COLUMNS = ["model", "material", "travel_distance_m", "d10_measured_mm",
           "d10_fitted_mm", "d50_measured_mm", "d50_fitted_mm", "d80_measured_mm",
           "d80_fitted_mm"]  # fmt: skip


def main(quick=False):
    t0 = time.time()
    out = "results/quick" if quick else "results"
    os.makedirs(out, exist_ok=True)
    data = tr.travel_data()
    psd = load_travel_distance_psd()
    rows = []

    # --- R50 model -----------------------------------------------------------
    r50, fit = tr.fit_r50(data)
    pred50 = np.asarray(
        r50.d50(data.d_initial_mm[:, 1], data.distance_m, data.sigma_v_Pa, data.ucs_MPa)
    )
    print(f"R50 model: alpha = {float(r50.alpha):.4g} mm/m, beta = "
          f"{float(r50.beta):.4g}; {fit.report()}")  # fmt: skip
    for k, mat in enumerate(data.material):
        rows.append(["r50", mat, data.distance_m[k], *_cells(data, k, None, pred50[k])])
    rms_r50 = float(np.sqrt(np.mean((pred50 - data.d_measured_mm[:, 1]) ** 2)))

    # --- BCCM travel variant, per material ------------------------------------
    sizes = tr.travel_sieves(dtype=jnp.float64)
    bccm_pred = np.zeros_like(data.d_measured_mm)
    reports = {}
    for rec in [r for r in psd if r.travel_distance_m == 0]:
        feed = tr.reconstruct_feed(rec, sizes)
        idx = [i for i, m in enumerate(data.material) if m == rec.material]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", ConvergenceWarning)
            model, bfit = tr.fit_bccm_travel(
                feed,
                data.distance_m[idx],
                data.sigma_v_Pa[idx],
                data.d_measured_mm[idx],
            )
        reports[rec.material] = bfit
        bccm_pred[idx] = np.asarray(
            tr.bccm_travel_percentiles(model, feed, data.distance_m[idx],
                                       data.sigma_v_Pa[idx])
        )  # fmt: skip
        d0 = [float(feed.d(p)) for p in (10, 50, 80)]
        rows.append(["bccm", rec.material, 0.0, rec.d10_mm, d0[0], rec.d50_mm, d0[1],
                     rec.d80_mm, d0[2]])  # fmt: skip
        for k in idx:
            rows.append(["bccm", rec.material, data.distance_m[k],
                         *_cells(data, k, bccm_pred[k], None)])  # fmt: skip

    with open(f"{out}/travel_distance_fit.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(COLUMNS)
        for r in rows:
            w.writerow([r[0], r[1]] + ["" if v is None else f"{v:.4g}" for v in r[2:]])

    # --- table ----------------------------------------------------------------
    trows, head = [], {}
    rel = lambda v: dict(value=v, tol=0.01 * abs(v), why="1 % (fit)")  # noqa: E731
    head["R50 alpha mm/m"] = rel(float(r50.alpha))
    head["R50 beta"] = rel(float(r50.beta))
    head["R50 d50 RMS all"] = rel(rms_r50)
    print("\nRMS error (mm), distances 1-6 m:")
    print(f"{'material':10s} {'model':6s} {'d10':>7s} {'d50':>7s} {'d80':>7s}  fit")
    for mat in ("gravel", "concrete", "clay"):
        idx = [i for i, m in enumerate(data.material) if m == mat]
        e_r = np.sqrt(np.mean((pred50[idx] - data.d_measured_mm[idx, 1]) ** 2))
        print(f"{mat:10s} {'r50':6s} {'-':>7s} {e_r:7.3f} {'-':>7s}  (joint fit)")
        trows.append([mat, "R50", "", f"{e_r:.3f}", "", "joint fit"])
        e_b = np.sqrt(np.mean((bccm_pred[idx] - data.d_measured_mm[idx]) ** 2, axis=0))
        state = "converged" if reports[mat].converged else "max steps"
        print(f"{mat:10s} {'bccm':6s} {e_b[0]:7.3f} {e_b[1]:7.3f} {e_b[2]:7.3f}  "
              f"{state}, loss {reports[mat].loss:.3g}")  # fmt: skip
        trows.append([mat, "BCCM travel", f"{e_b[0]:.3f}", f"{e_b[1]:.3f}",
                      f"{e_b[2]:.3f}", state])  # fmt: skip
        for j, q in enumerate(("d10", "d50", "d80")):
            head[f"BCCM {q} RMS {mat}"] = dict(
                value=float(e_b[j]), tol=max(0.01 * float(e_b[j]), 0.005),
                why="1 % (fit)",
            )  # fmt: skip
    e_b_all = np.sqrt(np.mean((bccm_pred - data.d_measured_mm) ** 2, axis=0))
    print(f"all        r50    d50 RMS {rms_r50:.3f} mm")
    print(f"all        bccm   d10/d50/d80 RMS {e_b_all[0]:.3f}/{e_b_all[1]:.3f}/"
          f"{e_b_all[2]:.3f} mm")  # fmt: skip

    _docs.write_table(
        "travel_distance",
        "RMS error (mm) of the travel-distance fits to the Paper 2 tube tests, "
        "distances 1-6 m; role: fit",
        ["material", "model", "d10", "d50", "d80", "fit"],
        trows,
        quick=quick,
        headline=head,
        notes=f"R50 model: alpha = {float(r50.alpha):.4g} mm/m, beta = "
        f"{float(r50.beta):.4g} (joint fit over the three materials); d50 RMS over "
        f"all {rms_r50:.3f} mm.",
    )

    # --- figure ---------------------------------------------------------------
    fig, axes = plt.subplots(1, 3, figsize=(13, 4), sharex=True)
    for ax, mat in zip(axes, ("gravel", "concrete", "clay"), strict=True):
        idx = [i for i, m in enumerate(data.material) if m == mat]
        dist = data.distance_m[idx]
        init = [r for r in psd if r.material == mat and r.travel_distance_m == 0][0]
        for j, (name, c) in enumerate((("d10", "C0"), ("d50", "C1"), ("d80", "C2"))):
            d0 = (init.d10_mm, init.d50_mm, init.d80_mm)[j]
            ax.plot([0, *dist], [d0, *data.d_measured_mm[idx, j]], "o", color=c,
                    label=f"{name} measured")  # fmt: skip
            ax.plot(dist, bccm_pred[idx, j], "-", color=c, label=f"{name} BCCM")
        ax.plot(dist, pred50[idx], "k--", label="d50 R50 model")
        ax.set_title(mat)
        ax.set_xlabel("travel distance (m)")
    axes[0].set_ylabel("size (mm)")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{out}/travel_distance_fit.png", dpi=120)
    print(f"\nwrote {out}/travel_distance_fit.csv and .png in {time.time() - t0:.1f} s")
    if quick:
        _docs.finish_quick("travel_distance")


def _cells(data, k, bccm, d50):
    m = data.d_measured_mm[k]
    if bccm is not None:
        return [m[0], bccm[0], m[1], bccm[1], m[2], bccm[2]]
    return [m[0], None, m[1], d50, m[2], None]


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
