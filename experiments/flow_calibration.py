"""Calibration of the flow rule to the Paper 3 isolated draw: fit early, predict late.

    python experiments/flow_calibration.py          # 48 replicates (about a minute)
    python experiments/flow_calibration.py --full   # 192 replicates

Fits n (Gauss-Newton, gradients by the score-function estimator, float64) for each
void threshold of a search (1, 2, 3) on the early readings of the isolated draw
(0.35, 0.7 and 1.4 kg: the IMZ radius of 7.8 cm at 0.7 kg and the kinematic width
w = 3.42 sqrt(h), d50 units, at the model's IMZ heights), keeps the threshold with the
smallest fitted loss, then PREDICTS without refitting the later readings (2.8 to
14.6 kg: the radius of 16 cm at 14.6 kg and w(h)). Model, observations and what is
reconstructed: jaxcave/scenarios/_flow_calibration.py.

Writes results/flow_calibration.csv (quantity, mass_drawn_kg, height_m, measured,
predicted, unit, role) and docs/img/flow_calibration.png (radius vs mass drawn, w vs
h beside the kinematic curve; fitted readings and predicted ones marked).
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)  # every calibration in float64

import matplotlib  # noqa: E402
import numpy as np  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402

from jaxcave import flow  # noqa: E402
from jaxcave.scenarios import (  # noqa: E402
    CALIBRATED_FLOW,
    FIT_KG,
    IMZ_OBSERVED,
    PREDICT_KG,
    fit_isolated_draw,
    isolated_draw_readings,
    kinematic_width,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "results"
IMG = ROOT / "docs" / "img"
THRESHOLDS = (1, 2, 3)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="192 replicates")
    ap.add_argument("--replicates", type=int, default=None)
    ap.add_argument("--backend", default="auto")
    args = ap.parse_args()
    R = args.replicates or (192 if args.full else 48)
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.key(2026), R)

    print(f"Fit of n per void threshold on the early readings {FIT_KG} kg ({R} reps)")
    fits = {}
    for T in THRESHOLDS:
        # sequential order: the documented fit (CALIBRATED_FLOW) was made with it
        fits[T] = fit_isolated_draw(T, keys, backend=args.backend, order="sequential")
    T_best = min(fits, key=lambda T: fits[T]["loss"])
    n_fit, n_se = fits[T_best]["n"], fits[T_best]["n_se"]
    print("\n| threshold | fitted n | early loss (cm^2) |")
    print("|---|---|---|")
    for T, f in fits.items():
        lo = "blocked" if not f["flows"] else f"{f['loss']:.3f}"
        print(f"| {T} | {f['n']:.2f} | {lo} |")
    print(f"\nchosen: threshold = {T_best}, n = {n_fit:.2f} +- {n_se:.2f} (m = 0)")
    if abs(n_fit - CALIBRATED_FLOW["n"]) > max(2 * n_se, 0.5) or (
        T_best != CALIBRATED_FLOW["threshold"]
    ):
        print(
            f"WARNING: differs from scenarios.CALIBRATED_FLOW {CALIBRATED_FLOW}; "
            "update it (the stress experiments use it)"
        )

    # prediction: the same keys, the whole draw, nothing refitted
    # sequential order: the documented numbers were computed with it (native kernel)
    params = flow.FlowParams(n_fit, 0.0, T_best, order="sequential")
    masses = tuple(sorted(set(FIT_KG) | set(PREDICT_KG)))
    rd = isolated_draw_readings(params, keys, masses, backend=args.backend)
    rows = []
    for k, m in enumerate(masses):
        role = "fit" if any(np.isclose(m, f) for f in FIT_KG) else "predict"
        h = float(rd.height[:, k].mean())
        w = float(rd.width[:, k].mean())
        for mo, r_obs in IMZ_OBSERVED.items():
            if np.isclose(m, mo):
                r = float(rd.radius[:, k].mean())
                rows.append(("IMZ radius", m, h, r_obs, r, "m", role))
        rows.append(
            ("IMZ width w (kinematic 3.42 sqrt(h))", m, h, float(
                kinematic_width(h)), w, "m", role)
        )  # fmt: skip
    OUT.mkdir(exist_ok=True)
    with open(OUT / "flow_calibration.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(
            ["quantity", "mass_drawn_kg", "height_m", "measured", "predicted", "unit",
             "role"]
        )  # fmt: skip
        for q, m, h, obs, pred, u, role in rows:
            wr.writerow([q, f"{m:g}", f"{h:.4f}", f"{obs:.4f}", f"{pred:.4f}", u, role])
    print("\n| quantity | mass drawn (kg) | IMZ height (m) | measured | ours | "
          "difference | role |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for q, m, h, obs, pred, _u, role in rows:
        print(
            f"| {q} | {m:g} | {h:.2f} | {100 * obs:.1f} cm | {100 * pred:.1f} cm | "
            f"{100 * (pred - obs):+.1f} cm | {role} |"
        )

    # figure: radius vs mass, w vs h (kinematic), fit and predict marked
    IMG.mkdir(parents=True, exist_ok=True)
    fig, ax = plt.subplots(1, 2, figsize=(9, 3.6))
    fitm = np.array([any(np.isclose(m, f) for f in FIT_KG) for m in masses])
    r_mean, r_sd = 100 * rd.radius.mean(0), 100 * rd.radius.std(0)
    ax[0].errorbar(np.array(masses)[fitm], r_mean[fitm], r_sd[fitm], fmt="o",
                   color="C0", label="ours, fitted readings")  # fmt: skip
    ax[0].errorbar(np.array(masses)[~fitm], r_mean[~fitm], r_sd[~fitm], fmt="s",
                   mfc="none", color="C0", label="ours, predicted")  # fmt: skip
    ax[0].plot(list(IMZ_OBSERVED), [100 * v for v in IMZ_OBSERVED.values()], "r*",
               ms=11, label="Paper 3 (measured)")  # fmt: skip
    ax[0].set_xscale("log")
    ax[0].set_xlabel("mass drawn (kg)")
    ax[0].set_ylabel("IMZ radius (cm)")
    ax[0].legend(fontsize=7)
    hh = np.linspace(0.01, 2.5, 100)
    ax[1].plot(100 * hh, 100 * kinematic_width(hh), "r-", lw=1,
               label=r"kinematic $w = 3.42\sqrt{h}$ ($d_{50}$)")  # fmt: skip
    for sel, mk, lab in ((fitm, "o", "fitted"), (~fitm, "s", "predicted")):
        ax[1].plot(100 * rd.height[:, sel].ravel(), 100 * rd.width[:, sel].ravel(),
                   mk, ms=2, alpha=0.3, color="C0")  # fmt: skip
        ax[1].plot(100 * rd.height[:, sel].mean(0), 100 * rd.width[:, sel].mean(0),
                   mk, color="C0", mfc="none" if lab == "predicted" else None,
                   label=f"ours, {lab} (mean)")  # fmt: skip
    ax[1].set_xlabel("IMZ height h (cm)")
    ax[1].set_ylabel("IMZ width w (cm)")
    ax[1].legend(fontsize=7)
    fig.suptitle(f"Isolated draw, threshold {T_best}, n = {n_fit:.2f} ({R} replicates)")
    fig.tight_layout()
    fig.savefig(IMG / "flow_calibration.png", dpi=120)
    print(f"\nwrote {OUT / 'flow_calibration.csv'} and {IMG / 'flow_calibration.png'}")
    print(f"ran in {time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
