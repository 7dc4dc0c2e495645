"""The 18 synthetic fines-migration tests of Paper 5, Table 1, with jaxcave.flow.

python experiments/fines_synthetic.py          # reduced: 2 replicates, 1200 cells
python experiments/fines_synthetic.py --full   # 5 replicates (thesis), 3000 cells
python experiments/fines_synthetic.py --spacing-sweep  # MZ width vs drawpoint spacing

Set-up from the table: coarse layer (d50 1 m) under fines (d50 per test), column
200 m, 2 m cells, 2700 kg/m3, n = 4, m = 1 (tests 1-2: m = 0, homogeneous).
Reconstructed (not in the source): the plan size of the test model (Figure 2A is not
transcribed; we use 160 m x 160 m, wide enough that the movement zone never reaches
the walls - checked and reported), the drawpoint cells (one at the centre, or two
cells 4 m apart in the same drawbell; see --spacing-sweep) and the tonnage drawn
(Figure 4's axis is not transcribed). Writes results/fines_synthetic.csv (test,
replicate, mass_drawn, fines_drawn; tonnes, cumulative, one row per period).

Movement-zone width: Paper 5 section 2.2.1 reports the MZ width growing from 34 m
(one drawpoint) to 46 m (two drawpoints of the same drawbell) without stating at
which height or tonnage it was measured. The widest level of the zone is not a
usable measure (in a narrow model it saturates at the walls; in a wide one it is
set by the top of the column, where the zone is widest), so we report the width of
the isolated movement zone (extent along x of every parcel ever displaced, at its
original level) at stated heights above the drawpoint level, after the whole
stated draw, for tests 1 and 2 (m = 0), beside the thesis's two numbers.

--spacing-sweep (tests 1-2 only; reduced sizes, or full with --full): the 4 m
spacing is a reconstruction (the text gives no drawpoint spacing for the test
model), so the two-drawpoint case is rerun with the drawpoints 4, 8, 12, 16 and
20 m apart along x (same total tonnage, split equally; same keys for every
spacing) and the widths are printed beside the one-drawpoint width, the thesis's
34 -> 46 m and the thesis's Eq. 2.4, D_I = D_ps + D_IMZ (literature review,
section 2.2.1 "Interactive draw", after its ref. [85]) evaluated with our
one-drawpoint width as D_IMZ. Writes results/fines_spacing_sweep.csv.

The tables docs/fragmentation_during_flow.md includes are written as
results/fines_synthetic*.json. ``--quick`` (CI): the reduced run (2 replicates, 1200
cells) into results/quick/, checked against docs/generated/fines_synthetic*.json:
fines drawn per test and the MZ widths within 4 combined standard errors of their
replicate means (from the reduced reference run, the same keys: a pass is expected
to be exact unless the model changed), the four decreasing trends exactly.
"""

from __future__ import annotations

import argparse
import csv
import pathlib
import time

import jax
import numpy as np

from jaxcave import _docs, flow
from jaxcave.data import load_fines_synthetic_tests

ROOT = pathlib.Path(__file__).resolve().parents[1]
CELL, NXY, NZ, DENS = 2.0, 80, 100, 2700.0
WIDTH_HEIGHTS_M = (20, 40, 60, 100, 150)


def _tests():
    return [
        dict(
            test=int(t.test),
            dps=int(t.active_drawpoints),
            coarse_top=float(t.coarse_top_m),
            d50_fine=None if t.d50_fine_m is None else float(t.d50_fine_m),
            m=float(t.m),
        )
        for t in load_fines_synthetic_tests()
    ]


def _model(t, spacing_cells=2):
    mat = np.zeros((NXY, NXY, NZ), np.int32)
    d50 = np.ones(mat.shape)
    if t["d50_fine"] is not None:
        k = int(round(t["coarse_top"] / CELL))
        mat[:, :, k:] = 1
        d50[:, :, k:] = t["d50_fine"]
    bm = flow.BlockModel(mat, DENS, d50, cell_size=CELL, n_materials=2)
    c = NXY // 2
    lo = c - spacing_cells // 2  # spacing 2 cells: (c - 1, c + 1), the default
    cells = [(c, c, 0)] if t["dps"] == 1 else [(lo, c, 0), (lo + spacing_cells, c, 0)]
    dps = flow.Drawpoints([f"DP{i + 1}" for i in range(len(cells))], cells)
    return bm, dps


def _zone_widths(states, reps):
    """Per replicate: MZ width along x (m) at each of WIDTH_HEIGHTS_M, the widest
    level's width and the MZ height; and whether any zone touched a model wall."""
    widths, walls = [], False
    for r in range(reps):
        s = flow.replicate(states, r)
        mz = np.asarray(flow.movement_zone(s))
        walls |= bool(mz[[0, -1]].any() or mz[:, [0, -1]].any())
        widths.append(
            [
                flow.zone_width(mz, CELL, axis=0, level=int(hm / CELL) - 1)
                for hm in WIDTH_HEIGHTS_M
            ]
            + [flow.zone_width(mz, CELL, axis=0), flow.zone_height(mz, CELL)]
        )
    return widths, walls


def _level_widths(states, reps):
    """Mean over replicates of the MZ width along x (m) at every level."""
    out = []
    for r in range(reps):
        mz = np.asarray(flow.movement_zone(flow.replicate(states, r)))
        out.append(
            [flow.zone_width(mz, CELL, axis=0, level=k) for k in range(mz.shape[2])]
        )
    return np.mean(out, axis=0)


def _decreasing(vals):
    return all(a >= b for a, b in zip(vals[:-1], vals[1:], strict=True))


SPACINGS_CELLS = (2, 4, 6, 8, 10)  # 4-20 m; 2 cells = the default reconstruction
THESIS_1DP, THESIS_2DP = 34.0, 46.0  # Paper 5 section 2.2.1, height not stated


def _ensemble(t, spacing_cells, reps, cells, periods, split=False):
    """Final states of tests 1/2 with the two drawpoints ``spacing_cells`` apart,
    both drawing equally, ``cells`` cells in total. With ``split`` also the states
    after the first half of the periods (resumed: bit-identical to one run)."""
    bm, dps = _model(t, spacing_cells)
    D = len(dps)
    t_cell = DENS * CELL**3 / 1000.0
    sched = np.full((periods, D), cells / periods / D * t_cell)
    # sequential order: the documented numbers were computed with it (native)
    p = flow.FlowParams(4.0, t["m"], order="sequential")
    # Same keys for every spacing (common random numbers), so the 4 m row is the
    # default mode's test 2 and differences between spacings are not key noise.
    keys = jax.random.split(jax.random.key(t["test"]), reps)
    half = None
    if split:
        half, _ = flow.simulate_ensemble(
            bm,
            dps,
            sched[: periods // 2],
            p,
            keys=keys,
            progress=False,
            backend="auto",
        )
        sched = sched[periods // 2 :]
    states, _ = flow.simulate_ensemble(
        bm, dps, sched, p, keys=keys, states=half, progress=False, backend="auto"
    )
    return states, half


def spacing_sweep(full):
    """MZ width of test 1 (one drawpoint) and test 2 (two drawpoints) for drawpoint
    spacings of SPACINGS_CELLS, beside Paper 5's 34 -> 46 m and Eq. 2.4."""
    reps, cells, periods = (5, 3000, 30) if full else (2, 1200, 12)
    t0 = time.time()
    tests = {t["test"]: t for t in _tests()}
    one, half = _ensemble(tests[1], 0, reps, cells, periods, split=True)
    w1, walls = _zone_widths(one, reps)
    w1h, _ = _zone_widths(half, reps)
    lv1 = _level_widths(one, reps)
    w2 = {}
    lv2 = {}
    for sc in SPACINGS_CELLS:
        st, _ = _ensemble(tests[2], sc, reps, cells, periods)
        w2[sc], wl = _zone_widths(st, reps)
        lv2[sc] = _level_widths(st, reps)
        walls |= wl
    out = ROOT / "results"
    out.mkdir(exist_ok=True)
    labels = [f"{hm} m" for hm in WIDTH_HEIGHTS_M] + ["widest", "MZ height"]
    with open(out / "fines_spacing_sweep.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["case", "spacing_m", "replicate", "measure", "value_m"])
        for case, sp, ws in [("1dp", "", w1), ("1dp_half_tonnage", "", w1h)] + [
            ("2dp", sc * CELL, w2[sc]) for sc in SPACINGS_CELLS
        ]:
            for r, row in enumerate(ws):
                w.writerows(
                    (case, sp, r, lab, v) for lab, v in zip(labels, row, strict=True)
                )
    m1, m1h = np.mean(w1, axis=0), np.mean(w1h, axis=0)
    m2 = {sc: np.mean(w2[sc], axis=0) for sc in SPACINGS_CELLS}
    # Standard error of the mean difference (independent keys for tests 1 and 2).
    v1 = np.var(w1, axis=0, ddof=1) / reps
    se = {sc: np.sqrt(v1 + np.var(w2[sc], axis=0, ddof=1) / reps) for sc in m2}
    mode = "full" if full else "reduced (add --full for 5 replicates, 3000 cells)"
    sp_m = [sc * CELL for sc in SPACINGS_CELLS]
    print(
        f"MZ width vs drawpoint spacing D_ps, tests 1-2 (m = 0), {mode}: {reps} "
        f"replicates, {cells} cells in total ({periods} periods), split equally "
        f"between the two drawpoints; width along x (the line of the drawpoints) "
        f"of the isolated MZ, mean over replicates, m; zone reached the model walls: "
        f"{walls}"
    )
    head = "".join(f"{f'{s:.0f} m':>14}" for s in sp_m)
    print(f"\n{'':<10}{'1 DP':>6} | 2 DP at D_ps = (2 DP - 1 DP +- its std. error)")
    print(f"{'height':<10}{'':>6} |{head}")
    for i, lab in enumerate(labels):
        cols = "".join(
            f"{m2[sc][i]:>5.0f} ({m2[sc][i] - m1[i]:+3.0f}+-{se[sc][i]:<2.0f})"
            for sc in SPACINGS_CELLS
        )
        print(f"{lab:<10}{m1[i]:>6.0f} |{cols}")
    print(
        f"{'thesis':<10}{THESIS_1DP:>6.0f} | 2 DP {THESIS_2DP:.0f} "
        f"({THESIS_2DP - THESIS_1DP:+.0f}); height, tonnage and D_ps not stated"
    )
    nh = len(WIDTH_HEIGHTS_M)
    print(
        "\nEq. 2.4 (thesis literature review, after [85]): D_I = D_ps + D_IMZ, the "
        "diameter of interaction of the two drawpoints of a drawbell. Evaluated with "
        "our one-drawpoint width as D_IMZ: (a) after the same total draw; (b) after "
        "half of it (each drawpoint's share); measured 2 DP width beside it."
    )
    print(f"{'height':<10}{'D_IMZ a':>8}{'D_IMZ b':>8} | D_I a / D_I b / measured")
    print(f"{'':<26} |" + "".join(f"{f'{s:.0f} m':>14}" for s in sp_m))
    for i in range(nh):
        cols = "".join(
            f"{m1[i] + s:>5.0f}/{m1h[i] + s:>3.0f}/{m2[sc][i]:>3.0f} "
            for s, sc in zip(sp_m, SPACINGS_CELLS, strict=True)
        )
        print(f"{labels[i]:<10}{m1[i]:>8.0f}{m1h[i]:>8.0f} |{cols}")
    hits = [
        f"{sc * CELL:.0f} m at {labels[i]} ({m2[sc][i] - m1[i]:+.0f})"
        for i in range(nh + 1)
        for sc in SPACINGS_CELLS
        if abs(m2[sc][i] - m1[i] - (THESIS_2DP - THESIS_1DP)) <= CELL
    ]
    print(
        "\nspacings whose 2 DP - 1 DP is within one cell (2 m) of the thesis's +12 m: "
        + (", ".join(hits) if hits else "none")
    )
    print(
        f"Eq. 2.4 applied to the thesis's own numbers (D_IMZ = {THESIS_1DP:.0f}, "
        f"D_I = {THESIS_2DP:.0f}) would imply D_ps = {THESIS_2DP - THESIS_1DP:.0f} m; "
        "the text gives no drawpoint spacing for the test model."
    )
    k34 = np.nonzero(lv1 >= THESIS_1DP)[0]
    if k34.size:
        k = int(k34[0])
        print(
            f"lowest level where our 1 DP width reaches {THESIS_1DP:.0f} m: top at "
            f"{(k + 1) * CELL:.0f} m (width {lv1[k]:.0f} m); 2 DP width there, D_ps = "
            + ", ".join(f"{sc * CELL:.0f} m: {lv2[sc][k]:.0f}" for sc in SPACINGS_CELLS)
            + f" (thesis {THESIS_2DP:.0f}). Choosing height and spacing to match "
            "is a fit, not a prediction."
        )
    print(f"ran {time.time() - t0:.0f} s; wrote results/fines_spacing_sweep.csv")


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true")
    ap.add_argument(
        "--spacing-sweep",
        action="store_true",
        help="tests 1-2 only: MZ width vs drawpoint spacing 4-20 m",
    )
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    if args.spacing_sweep:
        return spacing_sweep(args.full)
    reps, cells, periods = (5, 3000, 30) if args.full else (2, 1200, 12)
    t0 = time.time()
    t_cell = DENS * CELL**3 / 1000.0
    rows, summary = [], {}
    for t in _tests():
        bm, dps = _model(t)
        D = len(dps)
        sched = np.full((periods, D), cells / periods / D * t_cell)
        # sequential order: the documented numbers were computed with it (native)
        p = flow.FlowParams(4.0, t["m"], order="sequential")
        keys = jax.random.split(jax.random.key(t["test"]), reps)
        states, h = flow.simulate_ensemble(
            bm, dps, sched, p, keys=keys, progress=False, backend="auto"
        )
        mass = np.cumsum(np.asarray(h.tonnes).sum(-1), axis=1)  # (R, P)
        fines = np.cumsum(np.asarray(h.tonnes_by_material)[..., 1].sum(-1), axis=1)
        widths, walls = _zone_widths(states, reps)
        for r in range(reps):
            for q in range(periods):
                rows.append((t["test"], r, float(mass[r, q]), float(fines[r, q])))
        summary[t["test"]] = dict(
            t,
            fines=float(fines[:, -1].mean()),
            fines_se=float(fines[:, -1].std(ddof=1) / np.sqrt(reps)),
            mz_se=np.std(widths, axis=0, ddof=1) / np.sqrt(reps),
            mass=float(mass[:, -1].mean()),
            mz=np.mean(widths, axis=0),
            walls=walls,
        )
    out = ROOT / "results" / ("quick" if args.quick else "")
    out.mkdir(parents=True, exist_ok=True)
    with open(out / "fines_synthetic.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["test", "replicate", "mass_drawn", "fines_drawn"])
        w.writerows(rows)
    mode = "full" if args.full else "reduced (use --full for 5 replicates, 3000 cells)"
    print(f"Paper 5 Table 1 synthetic tests, {mode}: {reps} replicates, {cells} cells")
    print(
        f"{'test':>4} {'DPs':>3} {'coarse top m':>12} {'d50 fine m':>10} "
        f"{'m':>3} {'mass t':>9} {'fines t':>9} {'MZ w@60m':>9} {'MZ h m':>7}"
    )
    i60 = WIDTH_HEIGHTS_M.index(60)
    for k, s in summary.items():
        d = "-" if s["d50_fine"] is None else f"{s['d50_fine']:.1f}"
        print(
            f"{k:>4} {s['dps']:>3} {s['coarse_top']:>12.0f} {d:>10} {s['m']:>3.0f} "
            f"{s['mass']:>9.0f} {s['fines']:>9.0f} {s['mz'][i60]:>9.0f} "
            f"{s['mz'][-1]:>7.0f}"
        )
    f = {k: s["fines"] for k, s in summary.items()}
    print("\ntrend                                    thesis            ours")
    for dp, tests in ((1, (3, 5, 7, 9)), (2, (4, 6, 8, 10))):
        vals = [f[t] for t in tests]
        print(
            f"fines vs R50 10,5,2,1.25 ({dp} DP)          decreasing        "
            f"{' > '.join(f'{v:.0f}' for v in vals)}  "
            f"{'yes' if _decreasing(vals) else 'NO'}"
        )
    for dp, tests in ((1, (11, 13, 15, 17)), (2, (12, 14, 16, 18))):
        vals = [f[t] for t in tests]
        print(
            f"fines vs coarse top 40,60,80,100 ({dp} DP)  decreasing        "
            f"{' > '.join(f'{v:.0f}' for v in vals)}  "
            f"{'yes' if _decreasing(vals) else 'NO'}"
        )
    a, b = summary[1], summary[2]
    print(
        f"\nMZ width (m, along x, mean of {reps}) of tests 1 (1 DP) and 2 (2 DP), "
        f"after {cells} cells; MZ height {a['mz'][-1]:.0f} m / {b['mz'][-1]:.0f} m; "
        f"zone reached the model walls: {a['walls'] or b['walls']}"
    )
    print(f"{'measured at':<26}{'1 DP':>8}{'2 DP':>8}{'2 DP - 1 DP':>13}")
    labels = [f"height {hm} m" for hm in WIDTH_HEIGHTS_M] + ["widest level"]
    for i, lab in enumerate(labels):
        print(
            f"{lab:<26}{a['mz'][i]:>8.0f}{b['mz'][i]:>8.0f}"
            f"{b['mz'][i] - a['mz'][i]:>13.0f}"
        )
    print(f"{'thesis (height not stated)':<26}{34:>8}{46:>8}{12:>13}")
    _tables(summary, reps, cells, mode, args.quick)
    print(f"ran {time.time() - t0:.0f} s; wrote results/fines_synthetic.csv")
    if args.quick:
        _docs.finish_quick("fines_synthetic")


def _tables(summary, reps, cells, mode, quick):
    i60 = WIDTH_HEIGHTS_M.index(60)
    rows, head = [], {}
    for k, s in summary.items():
        d = "-" if s["d50_fine"] is None else f"{s['d50_fine']:.2f}"
        rows.append([k, s["dps"], f"{s['coarse_top']:.0f}", d, f"{s['m']:.0f}",
                     f"{s['mass']:.0f}", f"{s['fines']:.0f}", f"{s['mz'][i60]:.0f}",
                     f"{s['mz'][-1]:.0f}"])  # fmt: skip
        head[f"fines t test {k}"] = dict(value=s["fines"], se=s["fines_se"])
    f = {k: s["fines"] for k, s in summary.items()}
    trends = []
    for what, groups in (("R50 10, 5, 2, 1.25",
                          ((1, (3, 5, 7, 9)), (2, (4, 6, 8, 10)))),
                         ("coarse top 40, 60, 80, 100 m",
                          ((1, (11, 13, 15, 17)), (2, (12, 14, 16, 18))))):  # fmt: skip
        for dp, tests in groups:
            vals = [f[t] for t in tests]
            ok = _decreasing(vals)
            trends.append(
                [
                    f"fines vs {what} ({dp} DP)",
                    "decreasing",
                    " > ".join(f"{v:.0f}" for v in vals),
                    "yes" if ok else "NO",
                ]
            )
            head[f"decreasing: {what} ({dp} DP)"] = dict(
                value=float(ok), tol=0.0, why="exact"
            )
    _docs.write_table(
        "fines_synthetic",
        f"Paper 5 Table 1 synthetic tests, {mode.split(' (')[0]}: {reps} replicates, "
        f"{cells} cells drawn (n = 4, sequential order); role: predict",
        ["test", "DPs", "coarse top (m)", "d50 fine (m)", "m", "mass (t)",
         "fines (t)", "MZ width at 60 m (m)", "MZ height (m)"],
        rows, quick=quick, headline=head,
        notes="Trends (thesis: fines decrease with R50 and with the coarse layer's "
        "height): " + "; ".join(f"{t[0]}: {t[2]} ({t[3]})" for t in trends) + ".",
    )  # fmt: skip
    a, b = summary[1], summary[2]
    labels = [f"height {hm} m" for hm in WIDTH_HEIGHTS_M] + ["widest level"]
    wrows, head = [], {}
    for i, lab in enumerate(labels):
        wrows.append([lab, f"{a['mz'][i]:.0f}", f"{b['mz'][i]:.0f}",
                      f"{b['mz'][i] - a['mz'][i]:+.0f}"])  # fmt: skip
        for t, s in ((1, a), (2, b)):
            head[f"MZ width {lab} test {t}"] = dict(value=s["mz"][i], se=s["mz_se"][i])
    wrows.append(["thesis (height not stated)", "34", "46", "+12"])
    _docs.write_table(
        "fines_mz_width",
        f"Movement-zone width along x (m, mean of {reps}) of tests 1 (1 DP) and 2 "
        f"(2 DP, reconstructed 4 m apart) after {cells} cells; role: predict",
        ["measured at", "1 DP", "2 DP", "2 DP - 1 DP"],
        wrows, quick=quick, headline=head,
    )  # fmt: skip


if __name__ == "__main__":
    main()
