"""Dilution entry on the El Salvador-like cut, one definition, three numbers: the
simulator's, thesis Table 1's relation at the run's own isolation, and Laubscher's
Eq. 2.5 with the simulated height of interaction.

python experiments/mine_dilution_entry.py          # the cut, 6 keys (the docs table)
python experiments/mine_dilution_entry.py --quick  # CI: the cut, 2 other keys, checked
python experiments/mine_dilution_entry.py --full   # and the full 145 x 205 x 400 grid

**The definition** (thesis 2.3, Eq. 2.5 and Table 1): the dilution entry is the % of
the ORE draw column extracted when dilution first reports at the drawpoint; the ore
column is the drawpoint's tributary area (here its 16 m x 20 m spacing area) from
the drawpoint to the ore/waste contact (the shale), ``MineScenario.column_tonnes``.
The same definition is the runner's ``dilution_entry_pct`` (``ore_t``).

Per case and key (flow only, the compiled kernel):

- ``de_simulated_pct``: ``flow.dilution_entry`` against the ore column, mean over the
  drawpoints whose shale has reported (``reached_pct`` of them);
- ``isolation_pct``: % of the tonnes drawn while the drawpoint's UI (thesis Eq. 2.8,
  of the run's own drawn tonnes, eight neighbours) was >= 1 (at least one idle
  neighbour: our threshold, the thesis does not give one);
- ``de_table1_pct``: Table 1's relation (our least-squares line through its four
  sectors) at that isolation; empty outside Table 1's 19-57 % (not extrapolated);
  ``table1_scatter_pct`` is the residual standard deviation of the four sectors
  about the line (n - 2 = 2 degrees of freedom), the scatter the simulation is
  judged against;
- ``de_laubscher_pct``: Eq. 2.5 with H_dc the ore column height, sf 1.12 ("medium",
  our choice for the ore's d50 of 0.7 m), H_iz (``hiz_m``) the lowest level where
  the run's movement zone covers 95 % of the plan between the drawpoints, and DCF
  from the monthly standard deviation of the tonnes drawn (Eq. 2.6).

Cases: the reconstructed schedule (rows open one after the other, little isolated
draw), all drawpoints from the first period (uniform), and two schedules made to
reach Table 1's isolations (34 %: Inca Norte / Teniente 4; 57 %: Inca Central): a
share of the periods draws one colour of a checkerboard of the layout at twice the
rate (its four side neighbours idle), the others every drawpoint; every drawpoint
draws the scenario's tonnes (1.5 x its ore column) in every case. Then the
investigation rows on the 57 % case, one change each: m (migration off, m = 1),
n, the order, the cell size (the cut coarsened to 4 m cells, with n 3.4 and with
``flow.scale_n``'s n) and the ore column height (the cut's scale; threshold 2 is
not a row: one-cell drawpoints draw nothing with it). ``--full`` adds three cases
on the full grid (ore column 200 m, 107 drawpoints): 57 % isolated, the
reconstructed schedule, and 57 % with migration off, 2 keys each (about 6-12
minutes a key here). All rows are predictions (``role``); nothing is fitted here.
Layout, column and schedule are RECONSTRUCTIONS (``jaxcave.scenarios``): the
thesis gives no tables for them.

Writes ``results/mine_dilution_entry.csv`` (``results/quick/`` in quick mode; rows of
cases not run, ``--cases TEXT`` runs those whose name contains TEXT, are kept from
the file before) and the tables docs/planning.md includes
(``results/mine_dilution_entry.json``, the cut; ``mine_dilution_entry_full.json``,
the full grid with ``--full``, 2 keys); ``--quick``
checks the headline means against ``docs/generated/mine_dilution_entry.json`` within
4 combined standard errors over keys (the key is the unit: drawpoints of one run
share its flow).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import pathlib
import time
import warnings

import jax
import numpy as np

from jaxcave import _docs, flow, planning
from jaxcave.scenarios import EL_SALVADOR, el_salvador_scenario

ROOT = pathlib.Path(__file__).resolve().parents[1]
SHALE = 1
SWELL = planning.swell_factor("medium")  # our choice for ore d50 0.7 m
ISOLATED_UI = 1.0  # our choice: at least one idle neighbour while p draws
#: isolation within this many points outside Table 1's range is read at its end
TABLE1_EDGE = 0.05
COLUMNS = [
    "case", "n", "m", "threshold", "order", "isolation_pct", "de_simulated_pct",
    "de_table1_pct", "de_laubscher_pct", "hiz_m",
    # beyond the columns: what each number rests on
    "role", "scale", "cell_m", "ore_column_m", "schedule", "keys",
    "de_simulated_se_pct", "reached_pct", "de_column_pct", "table1_scatter_pct", "dcf",
]  # fmt: skip

E = EL_SALVADOR
BASE = dict(scale=0.25, schedule="isolated_57", n=E["n"], m=E["m"],
            threshold=E["threshold"], order=E["order"],
            cell_m=E["cell_size_m"])  # fmt: skip
#: n for 4 m cells that keeps the lateral spread in d50 units (flow.scale_n)
N_4M = flow.scale_n(E["n"], E["cell_size_m"], E["d50_ore_m"], 4.0, E["d50_ore_m"])
#: the cases of the cut (name -> what differs from BASE)
CUT_CASES = {
    "reconstructed schedule": dict(schedule="scenario"),
    "uniform": dict(schedule="uniform"),
    "isolated 34 %": dict(schedule="isolated_34"),
    "isolated 57 % (Inca Central)": dict(),
    "isolated 57 %, colours in blocks": dict(schedule="isolated_57_blocks"),
    # the investigation: one change each on the 57 % case
    "57 %, migration off (m 0)": dict(m=0.0),
    "57 %, m 1": dict(m=1.0),
    "57 %, n 2": dict(n=2.0),
    "57 %, n 6": dict(n=6.0),
    "57 %, sweep order": dict(order="sweep"),
    "57 %, 4 m cells (n 3.4)": dict(cell_m=4.0),
    "57 %, 4 m cells, n scaled": dict(cell_m=4.0, n=N_4M),
    "57 %, ore column 30 m (scale 0.15)": dict(scale=0.15),
    "57 %, ore column 80 m (scale 0.4)": dict(scale=0.4),
    "57 %, ore column 120 m (scale 0.6)": dict(scale=0.6),
}
#: cases left out of the quick mode and run with 2 keys (107 drawpoints, about a
#: minute a key on 2 cores)
NOT_QUICK = ("57 %, ore column 120 m (scale 0.6)",)
#: --full: the main cases on the full grid (ore column 200 m, 107 drawpoints)
FULL_CASES = {
    "full grid, isolated 57 % (Inca Central)": dict(scale=1.0),
    "full grid, reconstructed schedule": dict(scale=1.0, schedule="scenario"),
    "full grid, 57 %, migration off (m 0)": dict(scale=1.0, m=0.0),
}


def _grid_index(cells):
    """Each drawpoint's (column, row) index in the regular layout."""
    c = np.asarray([fp[0][:2] for fp in cells])
    return [np.searchsorted(np.unique(c[:, a]), c[:, a]) for a in (0, 1)]


def make_schedule(sc, kind: str) -> np.ndarray:
    """The ``(P, D)`` tonnes of a case; every drawpoint draws the scenario's
    total (draw fraction x its ore column) over the scenario's periods.

    ``scenario``: the reconstructed schedule (rows open in turn); ``uniform``:
    every drawpoint at one rate from the first period; ``isolated_<pct>``: every
    drawpoint open from the first period, ``k`` periods (the even number nearest
    ``pct`` % of them, spread evenly) draw one colour of a checkerboard of the
    layout (its four side neighbours idle), the colours alternating, the other
    periods every drawpoint; the rates make ``pct`` % of every drawpoint's tonnes
    isolated. ``isolated_<pct>_blocks``: the same, one colour in the first half of
    those periods and the other in the second (isolation held for longer: HOD
    differences of half the isolated tonnes between neighbours).
    """
    base = np.asarray(sc.schedule, float)
    if kind == "scenario":
        return base
    P, D = base.shape
    total = base.sum(axis=0)  # (D,)
    r = total / P
    if kind == "uniform":
        return np.tile(r, (P, 1))
    if not kind.startswith("isolated_"):
        raise ValueError(f"schedule: expected scenario, uniform or isolated_<pct>, "
                         f"got {kind!r}")  # fmt: skip
    parts = kind.split("_")
    share = float(parts[1]) / 100.0
    blocks = parts[2:] == ["blocks"]
    if not (0 < share < 1 and P >= 4 and (len(parts) == 2 or blocks)):
        raise ValueError(f"schedule: {kind!r}: expected isolated_<pct>[_blocks] "
                         "with 0 < pct < 100 and at least 4 periods")  # fmt: skip
    k = int(np.clip(2 * round(share * P / 2), 2, P - 2 - P % 2))
    where = np.floor((np.arange(k) + 0.5) * P / k).astype(int)
    a, b = _grid_index(sc.drawpoints.cells)
    colour = (a + b) % 2
    # each drawpoint draws in k/2 isolated periods: share x total in them
    iso_rate, rate = 2 * share * total / k, (1 - share) * total / (P - k)
    out = np.tile(rate, (P, 1))
    for q, p in enumerate(where):
        c = int(q >= k // 2) if blocks else q % 2
        out[p] = np.where(colour == c, iso_rate, 0.0)
    return out


def coarsen(sc, cell_m: float):
    """The scenario on cells ``cell_m`` = 2 x its own: every other cell in each
    axis (a coarse cell takes the material and d50 of its lowest-corner fine
    cell, so the shale starts at the coarse level nearest above the fine
    contact), each drawpoint in the coarse cell holding its fine one, and the
    schedule scaled to the coarse ore column (the same draw fraction)."""
    fine = sc.block_model.cell_size
    if cell_m != 2 * fine:
        raise ValueError(f"cell_m: expected {2 * fine:g} m (twice the scenario's "
                         f"{fine:g} m cells), got {cell_m!r}")  # fmt: skip
    mat = np.asarray(sc.block_model.material)[::2, ::2, ::2]
    d50 = np.asarray(sc.block_model.d50)[::2, ::2, ::2]
    bm = flow.BlockModel(mat, E["density_kg_m3"], d50, cell_size=cell_m,
                         n_materials=2)  # fmt: skip
    cells = [[(i // 2, j // 2, k)] for ((i, j, k),) in sc.drawpoints.cells]
    dps = flow.Drawpoints(sc.drawpoints.names, cells)
    ore_k = int(np.argmax(mat[0, 0] == SHALE))
    sx, sy = (s // 2 for s in E["spacing_cells"])
    col = ore_k * sx * sy * cell_m**3 * E["density_kg_m3"] / 1000.0
    return dataclasses.replace(
        sc, block_model=bm, drawpoints=dps, ore_top_k=ore_k,
        schedule=np.asarray(sc.schedule) * col / sc.column_tonnes[0],
        column_tonnes=np.full(len(dps), col),
    )  # fmt: skip


def _neighbours(sc):
    xy = np.asarray([fp[0][:2] for fp in sc.drawpoints.cells], float)
    xy = xy * sc.block_model.cell_size
    return planning.neighbours_within(xy, planning.default_neighbour_radius(xy))


def table1_scatter() -> float:
    """Residual standard deviation of Table 1's four sectors about the
    least-squares line (n - 2 degrees of freedom), % of the ore column."""
    a, b = planning.table1_fit()
    rows = planning.load_uniformity_table()
    res = [r.dilution_entry_pct - (a + b * r.pct_tonnes_isolation) for r in rows]
    return float(np.sqrt(np.sum(np.square(res)) / (len(rows) - 2)))


def run_case(spec: dict, keys) -> dict:
    """One case over ``keys``: per key the simulated, Table 1 and Eq. 2.5
    dilution entries, the isolation, H_iz and DCF."""
    sc = el_salvador_scenario(spec["scale"], m=spec["m"])
    if spec["cell_m"] != sc.block_model.cell_size:
        sc = coarsen(sc, spec["cell_m"])
    sched = make_schedule(sc, spec["schedule"])
    params = flow.FlowParams(spec["n"], spec["m"], spec["threshold"],
                             order=spec["order"])  # fmt: skip
    nb = _neighbours(sc)
    cs = sc.block_model.cell_size
    ore_h = sc.ore_top_k * cs  # H_dc: the ore column to the shale
    tpm = sc.column_tonnes / ore_h  # t per m of the spacing area
    whole = tpm * sc.block_model.shape[2] * cs  # the column to the model top
    lo, hi = 19.0, 57.0  # Table 1's range of isolation
    per = {k: [] for k in ("de", "de_col", "reached", "iso", "t1", "lb", "hiz",
                           "dcf")}  # fmt: skip
    for key in keys:
        st, hist = flow.simulate(sc.block_model, sc.drawpoints, sched, params,
                                 key=key, progress=False, backend="native")  # fmt: skip
        de = flow.dilution_entry(st, SHALE, sc.column_tonnes)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # no entry anywhere
            per["de"].append(float(np.nanmean(de)))
            per["de_col"].append(float(np.nanmean(
                flow.dilution_entry(st, SHALE, whole))))  # fmt: skip
        per["reached"].append(100.0 * float(np.isfinite(de).mean()))
        t = np.asarray(hist.tonnes, float)
        ui, _, _ = planning.uniformity_index(t, nb)
        iso = float(planning.isolated_tonnage_pct(t, ui, ISOLATED_UI))
        per["iso"].append(iso)
        hiz = planning.interaction_height(
            flow.movement_zone(st), sc.drawpoints.cells, cs
        )
        dcf = float(planning.draw_control_factor(
            planning.monthly_extraction_std(t, sc.period_days)))  # fmt: skip
        per["hiz"].append(hiz)
        per["dcf"].append(dcf)
        per["lb"].append(
            float(planning.laubscher_dilution_entry(ore_h, SWELL, hiz, dcf))
            if np.isfinite(hiz) and hiz < ore_h * SWELL
            else np.nan
        )
    iso_mean = float(np.mean(per["iso"]))
    # Table 1 at the case's isolation (the mean over keys: one schedule); a case
    # made for 57 % (Inca Central, the range's end) draws whole cells and its UI
    # is float32: within TABLE1_EDGE points of the range it is read at the end
    iso_t1 = float(np.clip(iso_mean, lo, hi))
    t1 = (float(planning.dilution_entry_from_isolation(iso_t1))
          if abs(iso_t1 - iso_mean) <= TABLE1_EDGE else np.nan)  # fmt: skip
    return dict(spec=spec, sc=sc, ore_h=ore_h, per=per, table1=t1)


def _mean_se(x):
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    if not x.size:
        return np.nan, None
    return float(x.mean()), (float(x.std(ddof=1) / np.sqrt(x.size))
                             if x.size > 1 else None)  # fmt: skip


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--full", action="store_true", help="also the full grid (long)")
    ap.add_argument("--quick", action="store_true", help="CI: 2 keys, checked")
    ap.add_argument("--keys", type=int, default=None, help="keys per case")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument(
        "--cases", default=None, help="run only the cases whose name contains this text"
    )
    args = ap.parse_args()
    t0 = time.perf_counter()
    n_keys = args.keys or (2 if args.quick else 6)
    # quick mode draws other keys than the reference run: an independent check
    seed = args.seed + (1000 if args.quick else 0)
    keys = jax.random.split(jax.random.PRNGKey(seed), n_keys)
    cases = {k: v for k, v in CUT_CASES.items()
             if not (args.quick and k in NOT_QUICK)}  # fmt: skip
    if args.full:
        cases.update(FULL_CASES)
    if args.cases:
        cases = {k: v for k, v in cases.items() if args.cases in k}
    if not cases:
        ap.error(f"--cases {args.cases!r}: no case's name contains it")
    scatter = table1_scatter()
    results = {}
    for name, change in cases.items():
        t1 = time.perf_counter()
        # the full grid and the larger cuts: 2 keys (minutes each)
        ks = keys[:2] if name in FULL_CASES or name in NOT_QUICK else keys
        results[name] = run_case({**BASE, **change}, ks)
        per = results[name]["per"]
        print(
            f"  {name}: DE {np.nanmean(per['de']):.1f} %, isolated "
            f"{np.mean(per['iso']):.1f} %, Eq. 2.5 {np.nanmean(per['lb']):.1f} % "
            f"({time.perf_counter() - t1:.1f} s)",
            flush=True,
        )
    wall = time.perf_counter() - t0

    rows, tables, head = [], {"cut": [], "full": []}, {}
    for name, res in results.items():
        s, per = res["spec"], res["per"]
        de, de_se = _mean_se(per["de"])
        lb, lb_se = _mean_se(per["lb"])
        iso, iso_se = _mean_se(per["iso"])
        hiz, _ = _mean_se(per["hiz"])
        row = dict(
            case=name, n=s["n"], m=s["m"], threshold=s["threshold"],
            order=s["order"], isolation_pct=iso, de_simulated_pct=de,
            de_table1_pct=res["table1"], de_laubscher_pct=lb, hiz_m=hiz,
            role="predict", scale=s["scale"], cell_m=s["cell_m"],
            ore_column_m=res["ore_h"],
            schedule=s["schedule"], keys=len(per["de"]), de_simulated_se_pct=de_se,
            reached_pct=float(np.mean(per["reached"])),
            de_column_pct=_mean_se(per["de_col"])[0], table1_scatter_pct=scatter,
            dcf=_mean_se(per["dcf"])[0],
        )  # fmt: skip
        rows.append(row)
        gap = de - res["table1"]
        full = name in FULL_CASES
        tables["full" if full else "cut"].append([
            name, str(len(per["de"])), f"{res['ore_h']:.0f}", f"{s['n']:g}",
            f"{s['m']:g}", s["order"],
            f"{iso:.1f}", _pm(de, de_se), f"{row['reached_pct']:.0f}",
            "outside 19-57 %" if not np.isfinite(res["table1"])
            else f"{res['table1']:.1f}",
            "" if not np.isfinite(gap) else f"{gap / scatter:+.1f}",
            _pm(lb, lb_se), f"{hiz:.1f}",
        ])  # fmt: skip
        if not full:  # the quick mode reruns the cut only
            head[f"de_simulated {name}"] = dict(value=de, se=de_se)
            # the schedule sets the isolation; a key moves it only by whole cells
            head[f"isolation {name}"] = dict(
                value=iso, tol=0.5, why="0.5 points: whole-cell rounding only"
            )
            if np.isfinite(lb):
                # H_iz comes in whole cells: two cells of it, plus 4 SE
                cell = (
                    100.0 * 2 * res["sc"].block_model.cell_size / (res["ore_h"] * SWELL)
                )
                head[f"de_laubscher {name}"] = dict(
                    value=lb, tol=cell + 4 * (lb_se or 0.0),
                    why="two cells of H_iz + 4 SE",
                )  # fmt: skip
    out = ROOT / "results" / ("quick" if args.quick else "")
    out.mkdir(parents=True, exist_ok=True)
    path = out / "mine_dilution_entry.csv"
    rows = [{k: _cell(v) for k, v in r.items()} for r in rows]
    if path.exists():  # keep the rows of cases not run now (--cases, --full)
        with open(path, newline="") as f:
            old = [r for r in csv.DictReader(f) if r.get("case") not in results]
        # a file of an earlier version: its columns kept, new ones left empty
        rows = [r for r in old if r.get("case")] + rows
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, COLUMNS, restval="", extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)
    print(f"{'case':<42} {'isol %':>7} {'DE sim':>12} {'Table 1':>8} "
          f"{'Eq. 2.5':>12} {'H_iz m':>7}")  # fmt: skip
    for t in tables["cut"] + tables["full"]:
        print(f"{t[0]:<42} {t[6]:>7} {t[7]:>12} {t[9]:>8} {t[11]:>12} {t[12]:>7}")
    a, b = planning.table1_fit()
    print(f"Table 1 line DE = {a:.2f} {b:+.4f} x isolation %, scatter (residual SD) "
          f"{scatter:.2f} points; ran {wall:.0f} s; wrote "
          f"{out / 'mine_dilution_entry.csv'}")  # fmt: skip
    notes = (
        f"Table 1 relation: DE = {a:.2f} {b:+.4f} x isolated %, our least-squares "
        "line through the thesis's four sectors, not extrapolated outside 19-57 %; "
        "its scatter (residual standard deviation, 2 degrees of freedom) is "
        f"{scatter:.2f} points. Eq. 2.5: H_dc the ore column, sf {SWELL} (medium, "
        "our choice), H_iz where the simulated movement zone covers 95 % of the "
        "plan between the drawpoints, DCF from the monthly tonnes (Eq. 2.6). "
        f"Isolated: UI >= {ISOLATED_UI:g} (our threshold). Threshold 1 throughout: "
        f"the one-cell drawpoints draw nothing with 2. Ran {wall:.0f} s."
    )
    cols = ["case", "keys", "ore column (m)", "n", "m", "order", "isolated (% of t)",
            "DE simulated (%)", "reached (% of drawpoints)", "DE Table 1 (%)",
            "simulated - Table 1 (in Table 1 scatters)", "DE Eq. 2.5 (%)",
            "H_iz (m)"]  # fmt: skip
    for part, name, what in (
        ("cut", "mine_dilution_entry", "the El Salvador-like cut at scale 0.25 "
         "(12 drawpoints; other scales where the case says)"),
        ("full", "mine_dilution_entry_full", "the full El Salvador-like grid "
         "(145 x 205 x 400 cells, 107 drawpoints)"),
    ):  # fmt: skip
        if not tables[part]:
            continue
        _docs.write_table(
            name,
            f"Dilution entry (% of the ORE column, drawpoint to the shale) on {what}; "
            "layout, column and schedule RECONSTRUCTED; 20 periods, flow only; "
            "mean +- standard error over keys; role: predict (nothing fitted "
            "here)",
            cols, tables[part], quick=args.quick,
            headline=head if part == "cut" else None, notes=notes,
        )  # fmt: skip
    if args.quick:
        _docs.finish_quick("mine_dilution_entry")


def _pm(v, se):
    if not np.isfinite(v):
        return "not reached"
    return f"{v:.1f}" if se is None else f"{v:.1f} +- {se:.1f}"


def _cell(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return "" if not np.isfinite(v) else f"{v:.15g}"
    return v


if __name__ == "__main__":
    main()
