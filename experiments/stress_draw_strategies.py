"""Induced vertical stress during draw: the four strategies of Papers 3-4.

    python experiments/stress_draw_strategies.py          # 2 replicates (A, B)
    python experiments/stress_draw_strategies.py --full   # 10 replicates
    python experiments/stress_draw_strategies.py --write-calibration  # ship R, E_min
    python experiments/stress_draw_strategies.py --quick  # CI: checked, see below

The flow is the calibrated one (``scenarios.CALIBRATED_FLOW``: n and the void
threshold fitted to the isolated draw's IMZ by experiments/flow_calibration.py), so
the movement zone grows with the draw as in the physical model and E_min(h) is seen
at many zone heights. Everything runs in float64; the walls renormalise
(``RenormaliseAtWalls``, the default of ``ca_stress`` and the treatment of the
static calibration).

1. FITS R and the E_min(h) knots to the isolated-draw observations (test 0 only)
   by gradients through the CA stress model for a fixed flow history
   (``jaxcave.coupled.calibrate_flow_condition``), and prints R beside the
   thesis's 0.29.
2. PREDICTS, with those parameters and nothing refitted, the other three tests
   (panel caving, block caving with 60 m and 30 m unmoved zones; test 0 is rerun
   on keys other than the calibration's, ``key(1 + 100 test + r)`` against the
   calibration's ``key(0)``) and writes
   ``results/stress_draw_strategies.csv`` (test, probe, mass_drawn [kg],
   sigma_ratio, replicate) and ``results/stress_draw_strategies_test<k>.png``
   (sigma_v / sigma_v0 vs mass drawn per load cell, like the thesis's Figures 21
   and 23, observed levels dashed).
3. Prints our ratios in moving and stagnant zones beside the observed ones
   (Paper 3 §3), each row labelled ``fit`` (test 0, the calibration data) or
   ``predict`` (tests 1-3), and the tributary-area estimate (Paper 3 Eq. 7) from
   our movement-zone stress and areas; writes the table to
   ``results/stress_draw_strategies_table.csv`` (test, zone, probes, ours_mean,
   ours_std, observed, role) and ``results/stress_draw_strategies*.json`` (the
   tables docs/stress.md includes; ``python -m jaxcave._docs render``).

``--write-calibration`` writes the fitted R and E_min knots, with the flow they were
fitted on and the provenance, to jaxcave/scenarios/calibrated/stress.json
(``scenarios.CALIBRATED_STRESS``). ``--quick`` (CI): the calibration as in the
default run (one flow history, ``key(0)``: deterministic, so R and E_min are checked
against the generated table within 0.002, the spread of a least-squares refit under
float reordering), then every test with one replicate each (the predicted ratios are
checked within 4 combined standard errors: the quick run's from the replicate
spread of the reference run).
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

from jaxcave import (  # noqa: E402
    _docs,
    coupled,
    scenarios as sc,  # noqa: E402
)
from jaxcave.scenarios._stress_physical_model import ISOLATED_TARGETS  # noqa: E402
from jaxcave.stress import tributary_stagnant_stress  # noqa: E402

OUT = pathlib.Path("results")
IMG = pathlib.Path(__file__).resolve().parents[1] / "docs" / "img"
# the shipped flow calibration, its order (sequential) and threshold explicit
FLOW = sc.calibrated_flow_params()
BASE_LEVELS = 10  # movement-zone plan area: columns moving in the lowest 0.2 m


def run(test, coupling, key, kg_per_period, save_grids=False):
    sched, phase = sc.physical_model_schedule(test, kg_per_period)
    dps = sc.physical_model_drawpoints()
    res = coupled.simulate_coupled(
        sc.physical_model_block_model(),
        dps,
        sched,
        FLOW,
        key=key,
        stress=coupling,
        probes=sc.physical_model_load_cells(test),
        progress=False,
        save_grids=save_grids,
        backend="auto",
        # room for the voids the threshold keeps in the column
        state=sc.physical_model_state(dps, sched),
    )
    return res, phase


def calibrate(kg_per_period, every=4):
    c0 = sc.physical_model_coupling()
    key = jax.random.key(0)
    res, _ = run(0, c0, key, kg_per_period, save_grids=True)
    ps = res.probes
    sel = np.arange(0, len(ps.period), every)
    grids = jax.tree.map(lambda x: x[sel], res.grids)
    mass = np.asarray(ps.mass_drawn_t)[sel] * 1000.0
    targets = np.array([[ISOLATED_TARGETS[n] for n in ps.names]] * len(sel))
    weights = np.where(mass[:, None] >= 1.0, 1.0, 0.0) * np.ones_like(targets)
    fitted, fit = coupled.calibrate_flow_condition(
        c0,
        grids,
        sc.physical_model_load_cells(0),
        targets,
        weights,
        key=coupled.stress_key_for(key),
    )
    before = np.asarray(
        coupled.probe_ratios(
            c0, grids, sc.physical_model_load_cells(0), key=coupled.stress_key_for(key)
        )
    )
    after = np.asarray(
        coupled.probe_ratios(
            fitted,
            grids,
            sc.physical_model_load_cells(0),
            key=coupled.stress_key_for(key),
        )
    )
    use = mass >= 1.0
    return fitted, fit, before[use].mean(0), after[use].mean(0), ps.names


def statistic(ratio, stat):
    if ratio.size == 0:
        return np.nan
    if stat == "mean":
        return float(np.nanmean(ratio))
    if stat == "max":
        return float(np.nanmax(ratio))
    return float(np.nanmean(ratio[-1]))


def tributary(res, coupling, key, reading):
    """Paper 3 Eq. 7 from our moving-zone floor stress and areas at a reading."""
    grid, h = jax.tree.map(lambda x: x[reading], res.grids)
    g0, h0 = jax.tree.map(lambda x: x[0], res.grids)
    k = coupled.stress_key_for(key)
    base = np.asarray(coupled.coupled_stress(grid, h, coupling, key=k).base_stress_Pa)
    base0 = np.asarray(coupled.coupled_stress(g0, h0, coupling, key=k).base_stress_Pa)
    moving = np.asarray(grid.moving)[:, :, :BASE_LEVELS].any(axis=2)
    a = float(grid.cell_size_m) ** 2
    s0 = base0.mean()
    if not moving.any() or moving.all():
        return np.nan
    est = tributary_stagnant_stress(
        s0, a * moving.size, base[moving].mean(), a * moving.sum()
    )
    return float(est) / s0


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="10 replicates")
    ap.add_argument("--kg-per-period", type=float, default=0.25)
    ap.add_argument("--quick", action="store_true", help="CI: 1 replicate, checked")
    ap.add_argument("--write-calibration", action="store_true")
    args = ap.parse_args()
    n_rep = 10 if args.full else 1 if args.quick else 2
    quick = args.quick
    out = OUT / "quick" if quick else OUT
    out.mkdir(parents=True, exist_ok=True)
    t_start = time.perf_counter()
    OUT.mkdir(exist_ok=True)

    fitted, fit, before, after, names = calibrate(args.kg_per_period)
    print(f"Flow: {FLOW.n:.2f} = n, threshold {FLOW.threshold} (calibrated, m = 0)")
    print("FIT of R and E_min(h) on the isolated draw (test 0, replicate 0):")
    print(f"  {fit.report()}")
    print(f"  R fitted = {float(fitted.R):.3f}   (thesis, Paper 4 §4.2: 0.29)")
    knots = np.asarray(fitted.E_min.knots_x)
    vals = np.asarray(fitted.E_min.values)
    print(
        "  E_min(h): "
        + ", ".join(f"{v:.3f} at {k:.2f} m" for k, v in zip(knots, vals, strict=True))
    )
    print("  probe   target  start  fitted   (mean ratio over readings >= 1 kg)")
    for i, n in enumerate(names):
        print(f"  {n:6s}  {ISOLATED_TARGETS[n]:6.2f} {before[i]:6.2f} {after[i]:7.2f}")

    rows, table = [], []
    for test in range(4):
        results = []
        for r in range(n_rep):
            # not the calibration's key(0): test 0 is rerun on other flow histories
            key = jax.random.key(1 + 100 * test + r)
            res, phase = run(test, fitted, key, args.kg_per_period, save_grids=True)
            ps = res.probes
            ratio = np.asarray(ps.ratio)
            mass = np.asarray(ps.mass_drawn_t) * 1000.0
            for j, n in enumerate(ps.names):
                for t in range(len(mass)):
                    rows.append((test, n, mass[t], ratio[t, j], r))
            results.append((res, phase, ratio, mass, key))
        # figure like Figures 21 / 23
        names_t = results[0][0].probes.names
        fig, axes = plt.subplots(
            1, len(names_t), figsize=(2.6 * len(names_t), 2.8), sharey=True
        )
        for j, n in enumerate(names_t):
            ax = axes[j]
            for _res, _, ratio, mass, _ in results:
                ax.plot(mass, ratio[:, j], lw=0.8, color="C0", alpha=0.7)
            for _label, probes, _, _, obs, _ in sc.OBSERVED[test]:
                if n in probes:
                    ax.axhline(obs, ls="--", lw=0.8, color="C3")
            ax.axhline(1.0, lw=0.5, color="k")
            ax.set_title(n)
            ax.set_xlabel("mass drawn (kg)")
        axes[0].set_ylabel(r"$\sigma_v / \sigma_{v0}$")
        role = "fit" if test == 0 else "predict"
        fig.suptitle(
            f"Test {test}: {sc.STRATEGIES[test]} (CA, {n_rep} replicates; {role})"
        )
        fig.tight_layout()
        fig.savefig(out / f"stress_draw_strategies_test{test}.png", dpi=120)
        if not quick:
            IMG.mkdir(parents=True, exist_ok=True)  # the figures of docs/stress.md
            fig.savefig(IMG / f"stress_draw_strategies_test{test}.png", dpi=100)
        plt.close(fig)
        # table rows
        for label, probes, stat, ph, _obs, obs_text in sc.OBSERVED[test]:
            vals, trib = [], np.nan
            for k, (res, phase, ratio, _mass, key) in enumerate(results):
                idx = [names_t.index(p) for p in probes]
                ph_of_reading = np.concatenate([[-1], phase])[: ratio.shape[0]]
                sel = slice(None) if ph is None else ph_of_reading == ph
                sub = ratio[:, idx][sel]
                if stat == "last":
                    sub = ratio[-1:, idx]
                vals.append(statistic(sub, stat))
                if k == 0 and stat == "max" and test > 0:
                    masked = np.where(
                        np.asarray(sel)[:, None] if ph is not None else True,
                        ratio[:, idx],
                        -np.inf,
                    )
                    reading = int(np.unravel_index(np.argmax(masked), masked.shape)[0])
                    trib = tributary(res, fitted, key, reading)
            table.append(
                (
                    test,
                    "fit" if test == 0 else "predict",
                    label,
                    "+".join(probes),
                    np.mean(vals),
                    np.std(vals),
                    np.std(vals, ddof=1) if len(vals) > 1 else np.nan,
                    obs_text,
                    trib,
                )
            )

    with open(out / "stress_draw_strategies.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["test", "probe", "mass_drawn", "sigma_ratio", "replicate"])
        for test, n, m, v, r in rows:
            w.writerow([test, n, f"{m:.4f}", f"{v:.5f}", r])

    print()
    with open(out / "stress_draw_strategies_table.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(
            ["test", "zone", "probes", "ours_mean", "ours_std", "observed", "role"]
        )
        for test, role, label, probes, m, s, _sd, obs, _trib in table:
            w.writerow([test, label, probes, f"{m:.4f}", f"{s:.4f}", obs, role])
    print(f"sigma_v / sigma_v0, {n_rep} replicates (mean +- std), fitted R and E_min")
    print("(role: fit = test 0, the calibration data; predict = not used in any fit)")
    print("| test | role | zone | probes | ours | observed | tributary Eq. 7 (ours) |")
    print("|---|---|---|---|---|---|---|")
    for test, role, label, probes, m, s, _sd, obs, trib in table:
        tr = "" if np.isnan(trib) else f"{trib:.2f}"
        print(
            f"| {test} | {role} | {label} | {probes} | {m:.2f} +- {s:.2f} | {obs} "
            f"| {tr} |"
        )
    _tables(fitted, fit, table, n_rep, quick, args.write_calibration)
    print(f"\nwrote {out / 'stress_draw_strategies.csv'} and 4 figures")
    print(f"ran in {time.perf_counter() - t_start:.1f} s")
    if quick:
        _docs.finish_quick("stress_draw_strategies")


def _tables(fitted, fit, table, n_rep, quick, write):
    """The fitted constants and the ratio table, as generated docs tables; in quick
    mode each predicted ratio is checked with the reference run's replicate SE."""
    R = float(fitted.R)
    knots = [float(k) for k in np.asarray(fitted.E_min.knots_x)]
    vals = [float(v) for v in np.asarray(fitted.E_min.values)]
    tol = dict(tol=0.002, why="refit float noise")
    head = {"R": dict(value=R, **tol)}
    kv = list(zip(knots, vals, strict=True))
    head |= {f"E_min at {k:g} m": dict(value=v, **tol) for k, v in kv}
    _docs.write_table(
        "stress_draw_calibration",
        "R and E_min(h) fitted on the isolated draw (test 0, one flow history, "
        f"key 0), flow n = {FLOW.n:.2f}, threshold {FLOW.threshold}, order "
        f"{FLOW.order}; role: fit",
        ["parameter", "fitted", "thesis"],
        [["R", f"{R:.3f}", "0.29 (Paper 4 s4.2)"]]
        + [[f"E_min at {k:g} m", f"{v:.3f}", ""] for k, v in kv],
        quick=quick,
        headline=head,
        notes=f"Fit: {fit.report()}.",
    )  # fmt: skip
    rows, head = [], {}
    for test, role, label, probes, m, s, sd, obs, trib in table:
        rows.append([test, role, label, probes, f"{m:.2f} +- {s:.2f}", obs,
                     "" if np.isnan(trib) else f"{trib:.2f}"])  # fmt: skip
        # the SE of a one-replicate quick value is the reference's replicate sd
        head[f"test {test} {label} {probes}"] = dict(
            value=m, se=None if np.isnan(sd) else sd
        )
    if quick:  # the reference's per-replicate sd, stated as the quick value's SE
        import json

        ref = json.loads((_docs.GENERATED / "stress_draw_strategies.json").read_text())
        for k, h in head.items():
            r = ref["headline"].get(k, {})
            if r.get("sd") is not None:
                h["se"] = r["sd"] / np.sqrt(n_rep)
    else:
        for h in head.values():
            h["sd"] = h.pop("se")
            h["se"] = None if h["sd"] is None else h["sd"] / np.sqrt(n_rep)
    _docs.write_table(
        "stress_draw_strategies",
        f"sigma_v / sigma_v0 in moving and stagnant zones, {n_rep} replicates "
        "(mean +- std), R and E_min fitted on test 0",
        ["test", "role", "zone", "probes", "ours", "observed (Paper 3)",
         "tributary Eq. 7 (ours)"],
        rows,
        quick=quick,
        headline=head,
    )  # fmt: skip
    if write:
        path = sc.write_calibration(
            "stress",
            dict(R=R, E_min_knots_m=knots, E_min_values=vals,
                 flow=dict(sc.CALIBRATED_FLOW), loss=float(fit.loss)),
            _docs.provenance("full", seed=0, flow_key=0, test=0,
                             order=FLOW.order, threshold=int(FLOW.threshold)),
        )  # fmt: skip
        print(f"wrote {path}")


if __name__ == "__main__":
    main()
