"""BCCM rock types A-D (Paper 1): selection and breakage functions (Figures 2, 3),
predicted PSDs at the test pressures on the reconstructed lab set-up, and the
normalized vs non-normalized F test on synthetic data generated from *both* the
normalized and the non-normalized Table 3 parameters (noise sd 0.5 %, or Table 4's
sqrt(MSE) with --table4-noise), both models fitted to both.

Writes results/bccm_rock_types.csv, results/bccm_selection.png,
results/bccm_breakage.png.
Run: python experiments/bccm_rock_types.py [--table4-noise] [--all]
(default: rocks A and C for the F test, about 2 min on 2 cores; --all: A-D;
--quick (CI): rock A only, into results/quick/, checked against the generated table
docs/generated/bccm_ftest.json: the predicted d50s are closed-form (1e-6 relative) and
the fits deterministic (MSEs within 2 % relative, F within 5 %: LM stopped at its
step budget moves by float reordering only))
"""

import csv
import os
import sys
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

import jaxcave.comminution as cm  # noqa: E402
from jaxcave import _docs  # noqa: E402
from jaxcave.data import load_bccm_ftest  # noqa: E402

#: LM steps of each normalized stage and of the non-normalized fit
#: (jaxcave.comminution.compare_bccm_models: a normalized fit from the Table 3
#: preset, a normalized continuation, then the non-normalized fit from that optimum
#: with delta = START_T * max_delta(alpha1)). fit_bccm's tolerances are strict, so
#: every fit stops at its budget.
STEPS0, STEPS1 = 100, 100
START_T = 1e-3


def _ftest_on_synthetic(truth, start, sizes, feed, pressures, sd, seed=7):
    """Synthetic PSDs from ``truth`` + N(0, sd^2) noise; both models fitted by
    ``compare_bccm_models``; return a dict of MSEs, F, F_crit, p."""
    blank = jnp.zeros((pressures.shape[0], sizes.shape[0]))
    d0 = cm.BCCMTestData(sizes, feed.fractions, pressures, blank, jnp.asarray(0.1))
    clean = cm.bccm_predictions(truth, d0)
    noisy = clean + sd * jax.random.normal(jax.random.PRNGKey(seed), clean.shape)
    data = cm.BCCMTestData(sizes, feed.fractions, pressures, noisy, jnp.asarray(0.1))
    res = cm.compare_bccm_models(data, start, steps=(STEPS0, STEPS1), start_t=START_T)
    b1 = res.non_normalized.model.breakage
    return dict(
        mse0=res.normalized.mse_percent2, mse1=res.non_normalized.mse_percent2,
        f=res.ftest.f_value, fcrit=res.ftest.f_critical, p=res.ftest.p_value,
        start_gap=res.start_gap, creep=res.creep,
        t1=float(b1.delta / cm.max_delta(b1.alpha1, sizes)),
        delta1=float(b1.delta), n=data.n_data,
    )  # fmt: skip


def main():
    t0 = time.time()
    quick = "--quick" in sys.argv
    out = "results/quick" if quick else "results"
    os.makedirs(out, exist_ok=True)
    sizes, feed = cm.paper1_sieves(), cm.paper1_feed()
    x = np.asarray(sizes)
    fig_s, ax_s = plt.subplots(figsize=(6, 4))
    fig_b, ax_b = plt.subplots(figsize=(6, 4))
    rows = []
    table4 = {r.rock_type: r for r in load_bccm_ftest()}
    print(
        f"{'rock':4s} {'p MPa':>6s} {'d50 feed':>9s} {'d50 norm':>9s} {'d50 non':>8s}"
    )
    for rock in "ABCD":
        for name, ls in (("normalized", "-"), ("non_normalized", "--")):
            m = cm.bccm_preset(rock, name)
            ax_s.semilogx(x, np.asarray(m.selection.specific_rates(sizes)), ls,
                          label=f"{rock} {name}")  # fmt: skip
            B = np.asarray(m.breakage.cumulative(sizes))
            ax_b.loglog(x[1:] / x[0], B[1:, 0], ls, label=f"{rock} {name}")
        for p in cm.bccm_test_pressures(rock):
            d = [float(cm.bccm_preset(rock, n)(feed, p, 0.1).d(50))
                 for n in ("normalized", "non_normalized")]  # fmt: skip
            print(
                f"{rock:4s} {p:6.1f} {float(feed.d(50)):9.2f} {d[0]:9.2f} {d[1]:8.2f}"
            )
            rows.append([rock, p, float(feed.d(50)), d[0], d[1]])
    ax_s.set_xlabel("size (mm)")
    ax_s.set_ylabel("S / sigma_v (1/(day MPa))")
    ax_s.legend(fontsize=6)
    fig_s.savefig(f"{out}/bccm_selection.png", dpi=120)
    ax_b.set_xlabel("x_i / x_1")
    ax_b.set_ylabel("B_i1")
    ax_b.legend(fontsize=6)
    fig_b.savefig(f"{out}/bccm_breakage.png", dpi=120)

    noise = "table4" if "--table4-noise" in sys.argv else "small"
    rocks = "ABCD" if "--all" in sys.argv else "A" if quick else "AC"
    print(
        f"\nF test on synthetic data, both truths, noise: "
        f"{'Table 4 sd = sqrt(MSE)' if noise == 'table4' else 'sd = 0.5 %'}; "
        f"rocks {rocks}" + ("" if rocks == "ABCD" else " (default; --all for A-D)")
    )
    print(f"normalized: {STEPS0} + {STEPS1} LM steps; non-normalized: {STEPS1} steps "
          f"from the normalized optimum with delta = {START_T:g} max_delta(alpha1). "
          f"MSE in %^2; start-0 = MSE(start1) - MSE0; creep = what the normalized "
          f"continuation still gained; t1 = fitted delta / max_delta")  # fmt: skip
    print(f"{'rock':4s} {'truth':8s} {'N':>3s} {'MSE0':>7s} {'MSE1':>9s} "
          f"{'start-0':>8s} {'creep':>8s} {'t1':>8s} {'F':>8s} {'Fcrit':>6s} "
          f"{'reject':>6s} | thesis MSE0 MSE1 F Fcrit")  # fmt: skip
    ftests = {}
    for rock in rocks:
        pr = jnp.asarray(cm.bccm_test_pressures(rock))
        t = table4[rock]
        sd = np.sqrt(t.mse_normalized) / 100 if noise == "table4" else 0.005
        for truth_name in ("normalized", "non_normalized"):
            truth = cm.bccm_preset(rock, truth_name)
            tag = "norm" if truth_name == "normalized" else "non-norm"
            try:
                r = _ftest_on_synthetic(
                    truth, cm.bccm_preset(rock), sizes, feed, pr, sd
                )
            except RuntimeError as e:  # compare_bccm_models: LM ended above start
                print(f"{rock:4s} {tag:8s} FAILED FIT: {e}")
                continue
            ftests[rock, truth_name] = r
            print(f"{rock:4s} {tag:8s} {r['n']:3d} {r['mse0']:7.4f} {r['mse1']:9.6f} "
                  f"{r['start_gap']:8.1e} {r['creep']:8.1e} {r['t1']:8.1e} "
                  f"{r['f']:8.2e} {r['fcrit']:6.2f} {str(r['f'] > r['fcrit']):>6s} | "
                  f"{t.mse_normalized} {t.mse_non_normalized} {t.f_value} "
                  f"{t.f_critical}")  # fmt: skip
    with open(f"{out}/bccm_rock_types.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["rock_type", "pressure_MPa", "d50_feed_mm", "d50_normalized_mm",
                    "d50_non_normalized_mm", "noise",
                    "normtruth_mse_normalized", "normtruth_mse_non_normalized",
                    "normtruth_f_value", "nontruth_mse_normalized",
                    "nontruth_mse_non_normalized", "nontruth_f_value",
                    "f_critical"])  # fmt: skip
        nan = dict(mse0="", mse1="", f="", fcrit="")
        for r in rows:
            a = ftests.get((r[0], "normalized"), nan)
            b = ftests.get((r[0], "non_normalized"), nan)
            w.writerow([*r, noise, a["mse0"], a["mse1"], a["f"], b["mse0"],
                        b["mse1"], b["f"], a["fcrit"] or b["fcrit"]])  # fmt: skip
    rel = lambda v, r, why: dict(value=v, tol=r * abs(v), why=why)  # noqa: E731
    d50_rows, head = [], {}
    for rock, p, d0, dn, dnn in rows:
        d50_rows.append([rock, f"{p:g}", f"{d0:.2f}", f"{dn:.2f}", f"{dnn:.2f}"])
        head[f"d50 {rock} {p:g} MPa normalized"] = rel(dn, 1e-6, "closed form")
    _docs.write_table(
        "bccm_d50", "BCCM d50 (mm) on the reconstructed lab set-up (Table 3 "
        "parameters, tau 0.1 day); role: predict from the thesis's parameters",
        ["rock", "pressure (MPa)", "d50 feed", "d50 normalized", "d50 non-normalized"],
        d50_rows, quick=quick, headline=head,
    )  # fmt: skip
    f_rows, head = [], {}
    for (rock, truth), r in ftests.items():
        t = table4[rock]
        f_rows.append([rock, truth.replace("_", "-"), r["n"], f"{r['mse0']:.4f}",
                       f"{r['mse1']:.6f}", f"{r['f']:.3g}", f"{r['fcrit']:.2f}",
                       "yes" if r["f"] > r["fcrit"] else "no",
                       f"{t.mse_normalized} / {t.mse_non_normalized} / "
                       f"{t.f_value}"])  # fmt: skip
        head[f"MSE0 {rock} {truth}"] = rel(r["mse0"], 0.02, "2 % (fit)")
        head[f"F {rock} {truth}"] = rel(r["f"], 0.05, "5 % (fit)")
    _docs.write_table(
        "bccm_ftest" + ("_table4_noise" if noise == "table4" else ""),
        f"Normalized vs non-normalized BCCM, F test on synthetic data "
        f"(noise {'Table 4 sd' if noise == 'table4' else 'sd 0.5 %'}); role: fit",
        ["rock", "truth", "N", "MSE normalized (%^2)", "MSE non-normalized", "F",
         "F crit", "reject", "thesis MSE0 / MSE1 / F (Table 4)"],
        f_rows, quick=quick, headline=head,
    )  # fmt: skip
    print(f"\nN here = 9 x pressures (reconstructed sieves), so N - M differs from the "
          f"thesis except for B. Ran in {time.time() - t0:.1f} s")  # fmt: skip


if __name__ == "__main__":
    main()
    if "--quick" in sys.argv:
        _docs.finish_quick("bccm_rock_types")
