"""Calibration of the flow rule to the Paper 3 isolated draw: fit early, predict late.

    python experiments/flow_calibration.py          # 48 replicates (about a minute)
    python experiments/flow_calibration.py --full   # 192 replicates
    python experiments/flow_calibration.py --write-calibration  # ship the fit
    python experiments/flow_calibration.py --quick  # CI: 16 replicates, checked

Fits n (Gauss-Newton, gradients by the score-function estimator, float64) for each
void threshold of a search (1, 2, 3) on the early readings of the isolated draw
(0.35, 0.7 and 1.4 kg: the IMZ radius of 7.8 cm at 0.7 kg and the kinematic width
w = 3.42 sqrt(h), d50 units, at the model's IMZ heights), keeps the threshold with the
smallest fitted loss, then PREDICTS without refitting the later readings (2.8 to
14.6 kg: the radius of 16 cm at 14.6 kg and w(h)). Model, observations and what is
reconstructed: jaxcave/scenarios/_flow_calibration.py.

Writes results/flow_calibration.csv (quantity, mass_drawn_kg, height_m, measured,
predicted, unit, role), results/flow_calibration.json and
results/flow_calibration_fit.json (the tables docs/flow.md includes, rendered by
``python -m jaxcave._docs render``) and docs/img/flow_calibration.png (radius vs mass
drawn, w vs h beside the kinematic curve; fitted readings and predicted ones
marked). ``--write-calibration`` writes the fit (n, its standard error, threshold,
order, seed, command, commit) to jaxcave/scenarios/calibrated/flow.json, which
``scenarios.CALIBRATED_FLOW`` loads.

``--quick`` (CI): 16 replicates, 3 Gauss-Newton steps from the shipped n; checks the
fitted n against the shipped one within 4 combined standard errors, the chosen
threshold exactly, and the readings predicted with the shipped n against the
generated table within 4 combined standard errors of their replicate means.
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

from jaxcave import _docs, flow  # noqa: E402
from jaxcave.scenarios import (  # noqa: E402
    CALIBRATED_FLOW,
    CALIBRATED_FLOW_RECORD,
    FIT_KG,
    IMZ_OBSERVED,
    PREDICT_KG,
    fit_isolated_draw,
    isolated_draw_readings,
    kinematic_width,
    write_calibration,
)

ROOT = pathlib.Path(__file__).resolve().parents[1]
OUT = ROOT / "results"
IMG = ROOT / "docs" / "img"
THRESHOLDS = (1, 2, 3)
SEED = 2026


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="192 replicates")
    ap.add_argument("--replicates", type=int, default=None)
    ap.add_argument("--backend", default="auto")
    ap.add_argument("--quick", action="store_true", help="CI: 16 replicates, checked")
    ap.add_argument(
        "--write-calibration", action="store_true",
        help="write the fit to jaxcave/scenarios/calibrated/flow.json",
    )  # fmt: skip
    args = ap.parse_args()
    R = args.replicates or (16 if args.quick else 192 if args.full else 48)
    t0 = time.perf_counter()
    keys = jax.random.split(jax.random.key(SEED), R)

    print(f"Fit of n per void threshold on the early readings {FIT_KG} kg ({R} reps)")
    fits = {}
    for T in THRESHOLDS:
        # sequential order: the documented fit (CALIBRATED_FLOW) was made with it
        fits[T] = fit_isolated_draw(
            T, keys, backend=args.backend, order="sequential",
            **(dict(n0=CALIBRATED_FLOW["n"], steps=3) if args.quick else {}),
        )  # fmt: skip
    T_best = min(fits, key=lambda T: fits[T]["loss"])
    n_fit, n_se = fits[T_best]["n"], fits[T_best]["n_se"]
    print("\n| threshold | fitted n | early loss (cm^2) |")
    print("|---|---|---|")
    for T, f in fits.items():
        lo = "blocked" if not f["flows"] else f"{f['loss']:.3f}"
        print(f"| {T} | {f['n']:.2f} | {lo} |")
    print(f"\nchosen: threshold = {T_best}, n = {n_fit:.2f} +- {n_se:.2f} (m = 0)")
    if args.write_calibration:
        path = write_calibration(
            "flow",
            dict(n=n_fit, n_se=n_se, m=0.0, threshold=int(T_best), order="sequential",
                 loss_cm2=fits[T_best]["loss"]),
            _docs.provenance(
                "full", seed=SEED, replicates=R, thresholds=list(THRESHOLDS),
                fit_kg=list(FIT_KG), backend=args.backend,
            ),
        )  # fmt: skip
        print(f"wrote {path}")
    elif T_best != CALIBRATED_FLOW["threshold"] or abs(
        n_fit - CALIBRATED_FLOW["n"]
    ) > 2 * np.hypot(n_se, CALIBRATED_FLOW_RECORD["values"]["n_se"]):
        print(
            f"WARNING: differs from scenarios.CALIBRATED_FLOW {CALIBRATED_FLOW}; "
            "rerun with --write-calibration (the stress calibration uses it)"
        )
    quick = args.quick
    fit_rows = [
        [T, f"{f['n']:.2f}", "blocked" if not f["flows"] else f"{f['loss']:.3f}",
         "chosen" if T == T_best else ""] for T, f in fits.items()
    ]  # fmt: skip
    _docs.write_table(
        "flow_calibration_fit",
        f"Fit of n per void threshold on the early readings {FIT_KG} kg "
        f"({R} replicates, sequential order, m = 0); role: fit",
        ["threshold", "fitted n", "early loss (cm^2)", ""],
        fit_rows,
        quick=quick,
        headline={
            "n": dict(value=n_fit, se=n_se),
            "threshold": dict(value=T_best, tol=0.0, why="exact"),
        },
        notes=f"Chosen: threshold {T_best}, n = {n_fit:.2f} +- {n_se:.2f} (standard "
        "error of the fit). Scaled by flow.scale_n to El Salvador's 2 m cells and "
        f"ore d50 0.7 m: n = {float(flow.scale_n(n_fit, 0.02, 0.004, 2.0, 0.7)):.2f} "
        "(Paper 5 calibrated 3.4 there).",
    )

    # prediction: the same keys, the whole draw, nothing refitted
    # sequential order: the documented numbers were computed with it (native kernel)
    # quick mode predicts with the shipped n: the same model as the reference
    # table, fewer replicates (the fitted n is checked separately above)
    if quick:
        n_fit, T_best = CALIBRATED_FLOW["n"], CALIBRATED_FLOW["threshold"]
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
    out = OUT / "quick" if quick else OUT  # a quick run leaves the full run's files
    out.mkdir(parents=True, exist_ok=True)
    img = out if quick else IMG
    with open(out / "flow_calibration.csv", "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(
            ["quantity", "mass_drawn_kg", "height_m", "measured", "predicted", "unit",
             "role"]
        )  # fmt: skip
        for q, m, h, obs, pred, u, role in rows:
            wr.writerow([q, f"{m:g}", f"{h:.4f}", f"{obs:.4f}", f"{pred:.4f}", u, role])
    headline, trows = {}, []
    for q, m, h, obs, pred, _u, role in rows:
        k = next(i for i, x in enumerate(masses) if np.isclose(x, m))
        v = rd.radius[:, k] if q == "IMZ radius" else rd.width[:, k]
        key = ("radius" if q == "IMZ radius" else "width") + f" at {m:g} kg"
        headline[key] = dict(value=100 * pred, se=100 * v.std(ddof=1) / np.sqrt(R))
        trows.append(
            [
                q,
                f"{m:g}",
                f"{h:.2f}",
                f"{100 * obs:.1f} cm",
                f"{100 * pred:.1f} cm",
                f"{100 * (pred - obs):+.1f} cm",
                role,
            ]
        )
    _docs.write_table(
        "flow_calibration",
        f"Isolated draw, threshold {T_best}, n = {n_fit:.2f} (m = 0, sequential "
        f"order, {R} replicates): fitted early, predicted late",
        ["quantity", "mass drawn (kg)", "IMZ height (m)", "measured", "ours",
         "difference", "role"],
        trows,
        quick=quick,
        headline=headline,
        notes="'measured' of the width rows is the kinematic relation "
        "w = 3.42 sqrt(h) (d50 units, Nedderman) at our IMZ height, not a "
        "measurement; the radii are Paper 3's (7.8 cm at 0.7 kg, 16 cm at 14.6 kg).",
    )  # fmt: skip
    print("\n| quantity | mass drawn (kg) | IMZ height (m) | measured | ours | "
          "difference | role |")  # fmt: skip
    print("|---|---|---|---|---|---|---|")
    for q, m, h, obs, pred, _u, role in rows:
        print(
            f"| {q} | {m:g} | {h:.2f} | {100 * obs:.1f} cm | {100 * pred:.1f} cm | "
            f"{100 * (pred - obs):+.1f} cm | {role} |"
        )

    # figure: radius vs mass, w vs h (kinematic), fit and predict marked
    img.mkdir(parents=True, exist_ok=True)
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
    fig.savefig(img / "flow_calibration.png", dpi=120)
    print(f"\nwrote {out / 'flow_calibration.csv'} and {img / 'flow_calibration.png'}")
    print(f"ran in {time.perf_counter() - t0:.0f} s")
    if quick:
        _docs.finish_quick("flow_calibration")


if __name__ == "__main__":
    main()
