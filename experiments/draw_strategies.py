"""Draw strategies on the mine-scale cut: uniform, sequenced and uniformity-band
draw compared by dilution entry, recovery, uniformity of draw and hang-up risk,
with ensemble bands; the thesis's planning relations set beside the simulator on
the same layout.

python experiments/draw_strategies.py                  # small cut, 3 replicates
python experiments/draw_strategies.py --replicates 8   # wider bands
python experiments/draw_strategies.py --scale 0.4      # a larger cut (slower)
python experiments/draw_strategies.py --full           # the full grid (hours)

The scenario is the El Salvador-like cut of ``jaxcave.scenarios`` (layout, ore
column and schedule RECONSTRUCTED: the thesis gives no tables for them) with
stress and fragmentation coupled as in ``experiments/mine_scale.py``. Every
strategy draws the same tonnes per period (the reconstructed schedule's totals)
under the same limits:

- HOD limit: the scenario's draw fraction (1.5) x the ore column height;
- maximum rate: the reconstructed schedule's largest tonnes per drawpoint and
  period;
- drawpoint opening width: Kvapil's opening for the ore's d50 (thesis Eq. 2.1),
  used for the hang-up ratio D/d_max against 5 (thesis Paper 2 s3.2);
- uniform: every drawpoint from the first period; sequenced: drawpoints open
  row by row as in the reconstructed schedule; band: sequenced, neighbours within
  ``--band`` m of HOD (default 5 m, our choice).

Choices that are ours, not the thesis's, are labelled in the output: the swell
factor of Eq. 2.5 (1.12, "medium"), the UI from which draw counts as isolated
(1.0), the movement-zone coverage that defines the height of interaction (95 %).
Writes results/draw_strategies/ (CSV tables and a figure) and the table
docs/planning.md includes (results/draw_strategies.json). ``--quick`` (CI): the same
cut with 2 replicates into results/quick/; the headline means (dilution entry by
the three definitions, recovery, UI) are checked against
docs/generated/draw_strategies.json within 4 combined standard errors over
replicates.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import time
import warnings

import jax
import jax.numpy as jnp
import numpy as np

from jaxcave import _docs, flow, planning
from jaxcave.coupled import simulate_coupled_ensemble
from jaxcave.scenarios import EL_SALVADOR, el_salvador_scenario, mine_coupling

ROOT = pathlib.Path(__file__).resolve().parents[1]
ORE, SHALE = 0, 1
SWELL = planning.swell_factor("medium")  # our choice for ore d50 0.7 m
ISOLATED_UI = 1.0  # our choice: at least one idle neighbour while p draws


def _controls(sc, band_m):
    """The three DrawControl of the comparison and the shared targets."""
    sched = np.asarray(sc.schedule)
    D = sched.shape[1]
    cs = sc.block_model.cell_size
    sx, sy = EL_SALVADOR["spacing_cells"]
    dens_t = EL_SALVADOR["density_kg_m3"] / 1000.0
    tpm = np.full(D, sx * sy * cs**2 * dens_t)  # spacing area x density, t/m
    ore_h = sc.ore_top_k * cs
    hod_limit = EL_SALVADOR["draw_fraction"] * ore_h
    rate = float(sched.max())
    xy = np.asarray([fp[0][:2] for fp in sc.drawpoints.cells], float) * cs
    nb = planning.neighbours_within(xy, planning.default_neighbour_radius(xy))
    opens = planning.open_periods_from_schedule(sched)
    mk = lambda s: planning.DrawControl(hod_limit, tpm, rate, opens, s)  # noqa: E731
    ctrls = {
        "uniform": mk(planning.Uniform()),
        "sequenced": mk(planning.Sequenced()),
        "band": mk(planning.UniformityBand(band_m, nb)),
    }
    info = dict(tpm=tpm, ore_h=ore_h, hod_limit=hod_limit, rate=rate, nb=nb, xy=xy)
    return ctrls, sched.sum(axis=1), info


def _bands(x):
    x = np.asarray(x, float)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        return np.nanmean(x), np.nanpercentile(x, 10), np.nanpercentile(x, 90)


def _strategy_metrics(sc, runs, plan_info, info, opening, days):
    """Per replicate: DE (simulated, Table 1, Laubscher), recovery, UI, risk."""
    nb = info["nb"]
    out = {k: [] for k in (
        "de_sim", "de_table1", "de_laubscher", "recovery", "dilution", "ui", "sui",
        "isolated", "risk_high", "ratio", "d_max", "d80", "h_iz", "dcf", "carried",
    )}  # fmt: skip
    sizes = mine_coupling()[1].report_model.sizes_mm
    for r in runs:
        t = np.asarray(r.history.tonnes, float)  # (P, D)
        tbm = np.asarray(r.history.tonnes_by_material, float)
        de = flow.dilution_entry(r.state, SHALE, sc.column_tonnes)
        out["de_sim"].append(np.nanmean(de))
        out["recovery"].append(100 * tbm[..., ORE].sum() / sc.column_tonnes.sum())
        out["dilution"].append(100 * tbm[..., SHALE].sum() / t.sum())
        ui, sui, _ = (np.asarray(a) for a in planning.uniformity_index(t, nb))
        w = np.where(np.isfinite(ui), t, 0.0)
        out["ui"].append(np.nansum(ui * w) / w.sum())
        out["sui"].append(np.nansum(sui * w) / w.sum())
        iso = float(planning.isolated_tonnage_pct(t, ui, ISOLATED_UI))
        out["isolated"].append(iso)
        out["de_table1"].append(
            float(planning.dilution_entry_from_isolation(iso))
            if 19 <= iso <= 57
            else np.nan
        )
        hiz = planning.interaction_height(
            flow.movement_zone(r.state), sc.drawpoints.cells, sc.block_model.cell_size
        )
        std = planning.monthly_extraction_std(t, days)
        dcf = float(planning.draw_control_factor(std))
        out["h_iz"].append(hiz)
        out["dcf"].append(dcf)
        out["de_laubscher"].append(
            float(planning.laubscher_dilution_entry(info["ore_h"], SWELL, hiz, dcf))
            if np.isfinite(hiz) and hiz < info["ore_h"] * SWELL
            else np.nan
        )
        dmax = np.asarray(
            planning.largest_fragment_m(r.frag_report["fractions"], sizes)
        )
        ratio = opening / dmax
        drew = t > 0
        lv = np.asarray(planning.hangup_risk_level(ratio, (planning.ORE_PASS_RATIO,)))
        out["risk_high"].append(100 * np.mean(lv[drew] == 1))
        out["ratio"].append(np.nanmean(ratio[drew]))
        out["d_max"].append(np.nanmean(dmax[drew]))
        out["d80"].append(np.nanmean(np.asarray(r.frag_report["d80_m"])[drew]))
    out["carried"] = [float(plan_info.carried_t[-1])] * len(runs)
    return out


def _isolated_zones(sc, key, params, levels_m):
    """Flow only on the same layout: one central drawpoint alone draws 20 % of a
    column (movement-zone width at given heights, beside Eq. 2.2), and it with its
    x-neighbour (beside Eq. 2.4)."""
    cells = sc.drawpoints.cells
    nx, ny, _ = sc.block_model.shape
    cs = sc.block_model.cell_size
    c = np.asarray([fp[0] for fp in cells])
    d0 = int(np.argmin((c[:, 0] - nx / 2) ** 2 + (c[:, 1] - ny / 2) ** 2))
    same_row = np.flatnonzero((c[:, 1] == c[d0, 1]) & (c[:, 0] != c[d0, 0]))
    d1 = int(same_row[np.argmin(np.abs(c[same_row, 0] - c[d0, 0]))])
    tonnes = 0.2 * float(sc.column_tonnes[d0])
    out = {}
    for name, ds in (("one", [d0]), ("two", [d0, d1])):
        names = [sc.drawpoints.names[d] for d in ds]
        dps = flow.Drawpoints(names, [cells[d] for d in ds])
        sched = np.full((4, len(ds)), tonnes / 4)
        st, _ = flow.simulate(
            sc.block_model, dps, sched, params, key=key, progress=False
        )
        mz = np.asarray(flow.movement_zone(st))
        out[name] = [
            flow.zone_width(mz, cs, axis=0, level=int(round(h / cs))) for h in levels_m
        ]
    spacing = abs(int(c[d1, 0]) - int(c[d0, 0])) * cs
    return out, spacing, tonnes


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scale", type=float, default=0.25, help="cut of the mine grid")
    ap.add_argument("--full", action="store_true", help="the full grid (long)")
    ap.add_argument("--replicates", type=int, default=3)
    ap.add_argument("--band", type=float, default=5.0, help="HOD band, m")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--quick", action="store_true", help="CI: 2 replicates, checked")
    args = ap.parse_args()
    if args.quick:
        args.replicates = 2
    t0 = time.perf_counter()
    if args.full:
        args.scale = 1.0
    sc = el_salvador_scenario(args.scale)
    stress, frag, finfo = mine_coupling()
    ctrls, targets, info = _controls(sc, args.band)
    keys = jax.random.split(jax.random.PRNGKey(args.seed), args.replicates)
    d50 = EL_SALVADOR["d50_ore_m"]
    opening = float(planning.kvapil_opening_width(d50))
    P, D = sc.schedule.shape
    results, plans = {}, {}
    for name, ctrl in ctrls.items():
        given, pinfo, final = planning.plan_schedule(jnp.asarray(targets), ctrl)
        plans[name] = (np.asarray(given), pinfo)
        runs = simulate_coupled_ensemble(
            sc.block_model, sc.drawpoints, np.asarray(given), sc.flow_params,
            keys=keys, stress=stress, fragmentation=frag,
            period_days=sc.period_days, workers=args.workers, progress=False,
        )  # fmt: skip
        results[name] = _strategy_metrics(
            sc, runs, pinfo, info, opening, sc.period_days
        )
        print(f"  {name}: simulated ({time.perf_counter() - t0:.0f} s)", flush=True)
    levels = (10.0, 0.5 * info["ore_h"], info["ore_h"])
    zones, spacing, iso_t = _isolated_zones(sc, keys[0], sc.flow_params, levels)
    wall = time.perf_counter() - t0

    out = ROOT / "results" / ("quick" if args.quick else "") / "draw_strategies"
    out.mkdir(parents=True, exist_ok=True)
    labels = {
        "de_sim": ("dilution entry, simulated (%)", "predict"),
        "de_table1": ("dilution entry, Table 1 relation (%)", "predict"),
        "de_laubscher": ("dilution entry, Laubscher Eq. 2.5 (%)", "predict"),
        "recovery": ("ore recovery (% of ore column tonnes)", "predict"),
        "dilution": ("dilution of all tonnes drawn (%)", "predict"),
        "ui": ("UI, tonnage-weighted (Eq. 2.8)", "predict"),
        "sui": ("SUI, tonnage-weighted (Eq. 2.8)", "predict"),
        "isolated": (f"tonnes drawn with UI >= {ISOLATED_UI:g} (%)", "predict"),
        "h_iz": ("height of interaction H_iz, simulated (m)", "predict"),
        "dcf": ("draw control factor Eq. 2.6", "predict"),
        "ratio": ("D/d_max at the drawpoints", "predict"),
        "d_max": ("d_max at the drawpoints, BCCM (m)", "predict"),
        "d80": ("d80 at the drawpoints, BCCM (m)", "predict"),
        "risk_high": ("periods x drawpoints with D/d_max < 5 (%)", "predict"),
        "carried": ("tonnes refused by the limits, carried at the end (t)", "plan"),
    }
    rows = []
    for k, (lab, kind) in labels.items():
        for name in ctrls:
            m, lo, hi = _bands(results[name][k])
            rows.append([k, lab, kind, name, m, lo, hi])
    with open(out / "strategies.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["quantity", "label", "kind", "strategy", "mean", "p10", "p90"])
        w.writerows(rows)
    with open(out / "plans.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["strategy", "period", "drawpoint", "tonnes", "hod_m", "limit"])
        for name, (g, pi) in plans.items():
            for p in range(P):
                for d in range(D):
                    w.writerow([name, p, sc.drawpoints.names[d], g[p, d],
                                float(pi.hod_m[p, d]),
                                planning.LIMIT_NAMES[int(pi.limit[p, d])]])  # fmt: skip

    # --- print ---
    print(
        f"El Salvador-like cut (layout, column, schedule RECONSTRUCTED), scale "
        f"{args.scale:g}: {sc.block_model.shape} cells, {D} drawpoints, {P} periods "
        f"of {sc.period_days:.0f} d, {args.replicates} replicates, coupled stress "
        f"and fragmentation"
    )
    print(
        f"limits: HOD {info['hod_limit']:.0f} m (1.5 x ore column "
        f"{info['ore_h']:.0f} m), max rate {info['rate']:.0f} t/period, "
        f"{info['tpm'][0]:.0f} t per m of HOD; band {args.band:g} m; opening "
        f"D = {opening:.2f} m (Kvapil Eq. 2.1 for d50 {d50} m)"
    )
    print(f"{'quantity':<52} {'kind':<8}" + "".join(f"{n:>22}" for n in ctrls))
    for k, (lab, kind) in labels.items():
        cells = []
        for name in ctrls:
            m, lo, hi = _bands(results[name][k])
            cells.append(f"{m:8.3g} [{lo:5.3g},{hi:5.3g}]")
        print(f"{lab:<52} {kind:<8}" + "".join(f"{c:>22}" for c in cells))
    a, b = planning.table1_fit()
    print(
        f"Table 1 relation: DE = {a:.2f} {b:+.4f} x %isolated (our least-squares "
        "fit of the thesis's 4 rows, valid 19-57 %); NaN: outside that range"
    )
    # the relations on the same layout
    phi = float(planning.friction_angle_from_cu(EL_SALVADOR["Cu_ore"]))
    d80_feed = float(np.nanmean(results["sequenced"]["d80"]))
    D_eq22 = float(planning.ellipsoid_diameter(d80_feed, phi))
    w1, w2 = zones["one"], zones["two"]
    mid = 1  # the width at half the ore column
    print("relations beside the simulator (same layout, flow only, replicate 0):")
    print(
        f"  Eq. 2.1 Kvapil opening for d50 {d50} m: {opening:.2f} m; the simulator's "
        f"drawpoint is one {sc.block_model.cell_size:g} m cell and the CA has no "
        "arching, so Eq. 2.1 is a design check, not a simulated quantity"
    )
    widths = ", ".join(
        f"{w:.0f} m at {h:.0f} m" for w, h in zip(w1, levels, strict=True)
    )
    print(
        f"  Eq. 2.3 phi(Cu {EL_SALVADOR['Cu_ore']}) = {phi:.1f} deg; Eq. 2.2 D = 5 "
        f"d80 tan(phi)^-7 = {D_eq22:.1f} m (d80 {d80_feed:.2f} m, BCCM at the "
        f"drawpoints, sequenced); simulated isolated movement zone (x) after "
        f"{iso_t:.0f} t from one drawpoint: {widths}"
    )
    print(
        f"  Eq. 2.4 D_I = D_ps + D_IMZ = {spacing:.0f} + {w1[mid]:.0f} = "
        f"{float(planning.interaction_diameter(spacing, w1[mid])):.0f} m (simulated "
        f"D_IMZ at {levels[mid]:.0f} m); simulated width of two drawpoints "
        f"{spacing:.0f} m apart, {iso_t:.0f} t each: {w2[mid]:.0f} m"
    )
    print(
        f"  Eq. 2.5 with sf {SWELL} ('medium', our choice), H_dc {info['ore_h']:.0f} "
        "m, H_iz from the simulated movement zone (95 % coverage), DCF from the "
        "simulated monthly tonnes (Eq. 2.6)"
    )
    print(
        f"ran {wall:.0f} s; wrote {out}/strategies.csv, plans.csv, draw_strategies.png"
    )
    rel_rows = [
        [f"Eq. 2.1 Kvapil opening, d50 {d50} m", f"{opening:.2f} m",
         f"the drawpoint is one {sc.block_model.cell_size:g} m cell; no arching in "
         "the CA (a design check)"],
        [f"Eq. 2.3 phi for Cu {EL_SALVADOR['Cu_ore']}", f"{phi:.1f} deg",
         "(input of Eq. 2.2)"],
        [f"Eq. 2.2 ellipsoid diameter, d80 {d80_feed:.2f} m (BCCM)", f"{D_eq22:.1f} m",
         "movement zone " + ", ".join(f"{w:.0f} m wide at {h:.0f} m"
                                      for w, h in zip(w1, levels, strict=True))],
        [f"Eq. 2.4 D_I = {spacing:.0f} m + D_IMZ ({w1[mid]:.0f} m simulated at "
         f"{levels[mid]:.0f} m)",
         f"{float(planning.interaction_diameter(spacing, w1[mid])):.0f} m",
         f"two drawpoints {spacing:.0f} m apart, {iso_t:.0f} t each: {w2[mid]:.0f} m "
         f"at {levels[mid]:.0f} m"],
    ]  # fmt: skip
    _docs.write_table(
        "draw_strategies_relations",
        "Thesis chapter 2 relations beside the simulator on the same layout (flow "
        "only, replicate 0)",
        ["relation", "value", "simulator on the same layout"],
        rel_rows, quick=args.quick,
        headline={"Eq. 2.2 D": dict(value=D_eq22, tol=0.05 * D_eq22,
                                    why="5 %: d80 is a 2-replicate mean")},
    )  # fmt: skip
    _figure(out, results, plans, ctrls, labels)
    _table(results, ctrls, labels, args, sc)
    if args.quick:
        _docs.finish_quick("draw_strategies")


HEADLINE = ("de_sim", "de_table1", "de_laubscher", "recovery", "dilution", "ui",
            "isolated", "h_iz", "risk_high")  # fmt: skip


def _table(results, ctrls, labels, args, sc):
    rows, head = [], {}
    for k, (lab, kind) in labels.items():
        cells = []
        for name in ctrls:
            m, lo, hi = _bands(results[name][k])
            cells.append(f"{m:.3g} [{lo:.3g}, {hi:.3g}]")
            x = np.asarray(results[name][k], float)
            x = x[np.isfinite(x)]
            if k in HEADLINE and x.size:
                se = float(x.std(ddof=1) / np.sqrt(x.size)) if x.size > 1 else None
                head[f"{k} {name}"] = dict(value=float(x.mean()), se=se)
        rows.append([lab, kind, *cells])
    P, D = sc.schedule.shape
    _docs.write_table(
        "draw_strategies",
        f"Draw strategies on the El Salvador-like cut (RECONSTRUCTED layout, column "
        f"and schedule), scale {args.scale:g}: {D} drawpoints, {P} periods, "
        f"{args.replicates} replicates, mean [p10, p90]",
        ["quantity", "kind", *ctrls],
        rows, quick=args.quick, headline=head,
    )  # fmt: skip


def _figure(out, results, plans, ctrls, labels):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    keys = ["de_sim", "de_table1", "de_laubscher", "recovery", "ui", "risk_high"]
    fig, ax = plt.subplots(2, 4, figsize=(15, 7))
    for a, k in zip(ax.ravel()[:6], keys, strict=True):
        for i, name in enumerate(ctrls):
            m, lo, hi = _bands(results[name][k])
            a.bar(i, m, color=f"C{i}", alpha=0.7)
            err = [[max(m - lo, 0.0)], [max(hi - m, 0.0)]]  # p10 <= mean to rounding
            a.errorbar(i, m, yerr=err, color="k", capsize=4)
        a.set_xticks(range(len(ctrls)), list(ctrls))
        a.set_title(labels[k][0], fontsize=9)
        if not any(np.isfinite(_bands(results[n][k])[0]) for n in ctrls):
            # Table 1's relation predicts only inside its sectors' isolation range
            a.set_yticks([])
            a.text(0.5, 0.5, "no value: every strategy's isolation lies outside\n"
                   "Table 1's range (19-57 % of tonnes isolated)", ha="center",
                   va="center", transform=a.transAxes, fontsize=8)  # fmt: skip
    for i, name in enumerate(ctrls):
        g, pi = plans[name]
        hod = np.asarray(pi.hod_m)
        ax[1, 2].plot(hod.max(1) - hod.min(1), color=f"C{i}", label=name)
        ax[1, 3].plot(g.sum(1), color=f"C{i}", label=name)
    ax[1, 2].set_title("HOD max - min, all drawpoints (unopened: 0 m)", fontsize=9)
    ax[1, 3].set_title("tonnes given per period", fontsize=9)
    ax[1, 3].legend()
    for a in ax[1, 2:]:
        a.set_xlabel("period")
    fig.suptitle(
        "Draw strategies, El Salvador-like cut (reconstructed layout, column and "
        "schedule); bars: mean, whiskers: p10-p90 over replicates"
    )
    fig.tight_layout()
    fig.savefig(out / "draw_strategies.png", dpi=100)
    plt.close(fig)


if __name__ == "__main__":
    main()
