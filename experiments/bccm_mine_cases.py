"""BCCM at mine scale (Paper 1 Appendix A): rock type A (normalized, Table 3)
applied to the five mine cases of Table 5, and how the predicted d50 / d80 depend on
the residence-time factor f in tau = f H A rho / D_r (Eq. 11): f = 1 (the full
Eq. 11) vs the 1.5-3.7 % of it that the thesis needed for a good fit.

Table 5 gives only the rock strength, the vertical load (MPa, from Janssen) and the
draw height of the primary fragmentation. Everything else below is an ASSUMPTION,
printed by the script and stated in docs/comminution.md:

- column height H: the secondary-fragmentation draw heights of the Figure 5
  captions (Esmeralda 0-60 m, Reno-HW 0-100 / 0-200 m, Teniente 4 Sur 0-100 /
  0-200 m, Ridgeway 0-75 m); DOZ-Diorite has none, 100 m assumed;
- broken-ore density rho = 2.62 t/m^3 (rock A, Table 1) / 1.12 (the thesis's swell
  factor for medium fragmentation, section 2.3) = 2.34 t/m^3;
- drawpoint area A = 15 m x 20 m and draw rate D_r = 0.5 t/(m^2 day) x A: typical
  panel-caving values, not from the thesis;
- one primary-fragmentation PSD for every mine (Figure 5 is not tabulated):
  Rosin-Rammler x50 = 500 mm, n = 1.2, on a sqrt(2) series from 2000 mm;
- the Janssen check uses the mine-scale geometry stated in Paper 3 section 2.2
  (R_h = 16.9 m, phi = 39 deg, phi_w = 25 deg) with the density above.

The lab-fitted rates S_j (1/day, Table 3 at tau_lab = 0.1 day) are used as they are
with the mine tau: Eq. 10 (tau S conserved) says that the breakage dose tau S is what
carries from the lab to the mine, so a shorter mine tau is equivalent to scaled-down
rates. The selection function is relative to the top sieve (u = ln(x_j/x_1)), so it
is applied to the mine sieve series unchanged (an interpretation).

Writes results/bccm_mine_cases.csv and results/bccm_mine_cases.png, and the table
docs/comminution.md includes (results/bccm_mine_cases.json).
Run: python experiments/bccm_mine_cases.py; ``--quick`` (CI) runs the same
(deterministic, seconds) into results/quick/ and checks every d50/d80 of the table
against docs/generated/bccm_mine_cases.json within 0.1 % (the ODE solve in float64).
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
import scipy.optimize  # noqa: E402

import jaxcave.comminution as cm  # noqa: E402
from jaxcave import _docs  # noqa: E402
from jaxcave.data import load_bccm_mine_cases  # noqa: E402
from jaxcave.stress import janssen_vertical_stress  # noqa: E402

# --- assumptions (see the module docstring) ------------------------------------
HEIGHTS_M = {  # Figure 5 captions; DOZ-Diorite: assumed
    "DOZ-Diorite": (100.0,),
    "Esmeralda-B2": (60.0,),
    "Reno-HW": (100.0, 200.0),
    "Teniente 4 Sur": (100.0, 200.0),
    "Ridgeway (Volcanic)": (75.0,),
}
HEIGHT_ASSUMED = {"DOZ-Diorite"}
DENSITY_T_M3 = 2.62 / 1.12
AREA_M2 = 15.0 * 20.0
DRAW_RATE_T_DAY = 0.5 * AREA_M2
PRIMARY_X50_MM, PRIMARY_N = 500.0, 1.2
TOP_SIZE_MM, N_SIEVES = 2000.0, 26
JANSSEN_RH_M, PHI_DEG, PHI_W_DEG = 16.9, 39.0, 25.0
FACTORS = np.unique(np.concatenate([np.geomspace(1e-3, 1.0, 31), [0.015, 0.037]]))
THESIS_FACTORS = (0.015, 0.037, 1.0)


def janssen_MPa(z_m, rh_m=JANSSEN_RH_M):
    return 1e-6 * float(
        janssen_vertical_stress(
            jnp.asarray(z_m),
            hydraulic_radius_m=jnp.asarray(rh_m),
            bulk_density_kg_m3=jnp.asarray(1000.0 * DENSITY_T_M3),
            phi_deg=jnp.asarray(PHI_DEG),
            phi_w_deg=jnp.asarray(PHI_W_DEG),
        )
    )


def rh_reproducing(load_MPa, z_m):
    """Hydraulic radius at which Janssen gives the tabulated load at depth z (None
    when even the lithostatic load rho g z is below it)."""
    if 1e-6 * 1000.0 * DENSITY_T_M3 * 9.81 * z_m <= load_MPa:
        return None
    return scipy.optimize.brentq(lambda r: janssen_MPa(z_m, r) - load_MPa, 0.1, 1e5)


def main(quick=False):
    t0 = time.time()
    out = "results/quick" if quick else "results"
    os.makedirs(out, exist_ok=True)
    model = cm.bccm_preset("A", "normalized", dtype=jnp.float64)
    k = jnp.arange(N_SIEVES, dtype=jnp.float64)
    sizes = TOP_SIZE_MM * 2.0 ** (-k / 2)
    primary = cm.RosinRammler(jnp.asarray(PRIMARY_X50_MM), jnp.asarray(PRIMARY_N))
    feed = primary.to_psd(sizes)
    q = jnp.asarray([0.5, 0.8])

    print("Assumptions (not in Table 5):")
    print(f"  rho = {DENSITY_T_M3:.3f} t/m^3 (2.62 / swell 1.12), A = {AREA_M2:.0f} "
          f"m^2, D_r = {DRAW_RATE_T_DAY:.0f} t/day (0.5 t/m^2/day)")  # fmt: skip
    print(f"  primary PSD: Rosin-Rammler x50 = {PRIMARY_X50_MM:.0f} mm, n = "
          f"{PRIMARY_N}; sieves sqrt(2) {TOP_SIZE_MM:.0f} -> "
          f"{float(sizes[-1]):.2f} mm ({N_SIEVES}); d50/d80 = "
          f"{float(feed.d(50)):.0f}/{float(feed.d(80)):.0f} mm")  # fmt: skip
    print(f"  Janssen check: R_h = {JANSSEN_RH_M} m, phi = {PHI_DEG}, phi_w = "
          f"{PHI_W_DEG} deg (Paper 3 section 2.2), z = H")  # fmt: skip
    print("  H from Figure 5 captions; * = assumed\n")

    @jax.jit
    def percentiles(sigma, taus):
        def one(t):
            m = model.fractions(sizes, feed.fractions, sigma, t)
            return cm.PSD(sizes, m).percentile(q)

        return jax.vmap(one)(taus)

    cases, rows, trows, head = [], [], [], {}
    print(f"{'mine':22s} {'H m':>5s} {'load':>5s} {'Janss':>6s} {'Rh fit':>7s} "
          f"{'tau d':>7s} | d50/d80 mm at f = 1.5 %, 3.7 %, 100 %")  # fmt: skip
    for case in load_bccm_mine_cases():
        for H in HEIGHTS_M[case.mine_sector]:
            sigma = case.vertical_load_MPa
            sj = janssen_MPa(H)
            rh = rh_reproducing(sigma, H)
            tau = float(cm.residence_time(H, AREA_M2, DENSITY_T_M3, DRAW_RATE_T_DAY))
            taus = jnp.asarray(FACTORS * tau)
            d = np.asarray(percentiles(jnp.asarray(sigma), taus))
            label = f"{case.mine_sector} {H:.0f} m" + (
                "*" if case.mine_sector in HEIGHT_ASSUMED else ""
            )
            cases.append((label, d))
            pick = [int(np.argmin(np.abs(FACTORS - f))) for f in THESIS_FACTORS]
            cells = ", ".join(f"{d[i, 0]:.0f}/{d[i, 1]:.0f}" for i in pick)
            trows.append([label, f"{H:.0f}", f"{sigma:.1f}", f"{sj:.2f}",
                          "-" if rh is None else f"{rh:.0f}", f"{tau:.0f}"]
                         + [f"{d[i, 0]:.0f} / {d[i, 1]:.0f}"
                            for i in pick])  # fmt: skip
            for i, f in zip(pick, THESIS_FACTORS, strict=True):
                for j, q in enumerate(("d50", "d80")):
                    head[f"{label} {q} f={f:g}"] = dict(
                        value=float(d[i, j]), tol=1e-3 * float(d[i, j]), why="0.1 %"
                    )
            rh_s = "-" if rh is None else f"{rh:.0f}"
            print(f"{case.mine_sector[:22]:22s} {H:5.0f} {sigma:5.1f} {sj:6.2f} "
                  f"{rh_s:>7s} {tau:7.0f} | {cells}")  # fmt: skip
            for f, t, (d50, d80) in zip(FACTORS, np.asarray(taus), d, strict=True):
                rows.append([case.mine_sector, H, case.mine_sector in HEIGHT_ASSUMED,
                             sigma, sj, "" if rh is None else f"{rh:.2f}", tau, f, t,
                             d50, d80])  # fmt: skip

    with open(f"{out}/bccm_mine_cases.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["mine_sector", "height_m", "height_assumed", "vertical_load_MPa",
                    "janssen_MPa", "rh_reproducing_load_m", "tau_eq11_day",
                    "tau_factor", "tau_day", "d50_mm", "d80_mm"])  # fmt: skip
        for r in rows:
            w.writerow([f"{v:.6g}" if isinstance(v, float) else v for v in r])

    fig, axes = plt.subplots(1, 2, figsize=(12, 4.5), sharex=True)
    for j, (ax, name) in enumerate(zip(axes, ("d50", "d80"), strict=True)):
        for label, d in cases:
            ax.semilogx(100 * FACTORS, d[:, j], label=label)
        ax.axvspan(1.5, 3.7, color="0.85", label="1.5-3.7 % (thesis)")
        ax.axhline(float(feed.d(50 if j == 0 else 80)), color="k", ls=":",
                   label="primary (assumed)")  # fmt: skip
        ax.set_xlabel("residence-time factor f = tau / tau_Eq.11 (%)")
        ax.set_ylabel(f"predicted {name} (mm)")
        ax.set_title(f"rock type A (normalized), {name}")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(f"{out}/bccm_mine_cases.png", dpi=120)
    print(
        "\nload = Table 5 (used in the model); Janss = Janssen at z = H with the "
        "Paper 3 geometry; Rh fit = R_h (m) that reproduces the Table 5 load at z = H "
        "('-': above rho g H)."
    )
    print(
        f"Janssen asymptote (z -> inf) with the Paper 3 geometry: "
        f"{janssen_MPa(1e5):.2f} MPa, below every Table 5 load but Esmeralda's."
    )
    _docs.write_table(
        "bccm_mine_cases",
        "Rock type A (normalized) on the Table 5 mine cases: predicted d50 / d80 (mm) "
        "at residence-time factors f = 1.5 %, 3.7 % and 100 % of Eq. 11; role: predict",
        ["mine (H; * assumed)", "H (m)", "load (MPa, Table 5)", "Janssen (MPa)",
         "R_h reproducing the load (m)", "tau Eq. 11 (day)", "f = 1.5 %",
         "f = 3.7 %", "f = 100 %"],
        trows, quick=quick, headline=head,
        notes="Primary PSD, density, drawpoint area and draw rate are assumptions "
        "(the script's docstring); the thesis tabulates none of them.",
    )  # fmt: skip
    print(f"wrote {out}/bccm_mine_cases.csv and .png; ran in {time.time() - t0:.1f} s")
    if quick:
        _docs.finish_quick("bccm_mine_cases")


if __name__ == "__main__":
    main(quick="--quick" in sys.argv[1:])
