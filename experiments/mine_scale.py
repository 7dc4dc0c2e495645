"""Mine-scale scenario in the spirit of El Salvador, Inca Central Este (Paper 5 §5),
with stress during draw and fragmentation during flow coupled, as an ensemble.

python experiments/mine_scale.py           # small cut (scale 0.25), about a minute
python experiments/mine_scale.py --full    # the full 145 x 205 x 400 grid (long)

The drawpoint layout, ore column height and schedule are RECONSTRUCTIONS (the thesis
gives no tables for them); see jaxcave/scenarios/_el_salvador.py and
docs/fragmentation_during_flow.md. Writes tables and figures to results/mine_scale/,
and the table the docs include to results/mine_scale.json. The flow is n 3.4, m 0.4
(Paper 5), threshold 1, sequential order (``EL_SALVADOR``, all explicit).

``--quick`` (CI): the default cut with 2 replicates into results/quick/mine_scale/;
the mean dilution entry (coupled and flow only) and the final cumulative dilution
are checked against docs/generated/mine_scale.json within 4 combined standard
errors over replicates (the replicate means' spread; drawpoints of one replicate
share a flow history, so the replicate is the unit).
"""

from __future__ import annotations

import argparse
import csv
import pathlib

import numpy as np

from jaxcave import _docs
from jaxcave.scenarios import run_mine_scale

ROOT = pathlib.Path(__file__).resolve().parents[1]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--full", action="store_true", help="the full grid (scale 1)")
    ap.add_argument("--scale", type=float, default=None)
    ap.add_argument("--replicates", type=int, default=None)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    scale = 1.0 if args.full else (0.25 if args.scale is None else args.scale)
    reps = args.replicates or (2 if args.full or args.quick else 3)
    out = ROOT / "results" / ("quick" if args.quick else "") / "mine_scale"
    s = run_mine_scale(
        scale=scale,
        replicates=reps,
        key=args.seed,
        out_dir=out,
        progress=args.full or None,
    )
    print("wrote " + ", ".join(pathlib.Path(p).name for p in s["paths"].values()))
    print(f"ran {s['run_time_s']:.0f} s")
    _table(s, out, args.quick)
    if args.quick:
        _docs.finish_quick("mine_scale")


def _per_replicate(path, column):
    """Mean over drawpoints of ``column`` per replicate (NaN: not reached)."""
    with open(path) as f:
        rows = list(csv.DictReader(f))
    by = {}
    for r in rows:
        v = float(r[column]) if r[column] not in ("", "nan") else np.nan
        by.setdefault(r["replicate"], []).append(v)
    return np.array([np.nanmean(v) for v in by.values()])


def _table(s, out, quick):
    de = _per_replicate(out / "dilution_entry.csv", "dilution_entry_pct_coupled")
    fo = _per_replicate(out / "dilution_entry.csv", "dilution_entry_pct_flow_only")
    R = len(de)
    se = lambda x: float(np.nanstd(x, ddof=1) / np.sqrt(R)) if R > 1 else None  # noqa: E731
    rows = [
        ["dilution entry, coupled (% of the ore column, to the shale)",
         f"{np.nanmean(de):.1f}", f"{s['dilution_entry_pct_p10']:.1f}",
         f"{s['dilution_entry_pct_p90']:.1f}"],
        ["dilution entry, flow only (same keys)", f"{np.nanmean(fo):.1f}", "", ""],
        ["cumulative dilution at the end (%)",
         f"{s['final_cum_dilution_pct_mean']:.1f}", "", ""],
        ["d50 BCCM at the drawpoints, first -> last quarter (m)",
         f"{s['d50_bccm_first_m']:.3f} -> {s['d50_bccm_last_m']:.3f}", "", ""],
        ["d50 of the cells drawn, first -> last quarter (m)",
         f"{s['d50_cell_first_m']:.3f} -> {s['d50_cell_last_m']:.3f}", "", ""],
    ] + [
        [f"sigma_v / sigma_v0 at the end, {k}", f"{v:.2f}", "", ""]
        for k, v in s["stress_ratio_final"].items()
    ]  # fmt: skip
    head = {
        "dilution entry coupled": dict(value=float(np.nanmean(de)), se=se(de)),
        "dilution entry flow only": dict(value=float(np.nanmean(fo)), se=se(fo)),
    }
    shape = " x ".join(str(n) for n in s["shape"])
    _docs.write_table(
        "mine_scale",
        f"El Salvador-like coupled ensemble (layout, column, schedule "
        f"RECONSTRUCTED), scale {s['scale']:g}: {shape} cells, {s['drawpoints']} "
        f"drawpoints, {s['periods']} periods, {s['replicates']} replicates; n 3.4, "
        "m 0.4, threshold 1, sequential order; role: predict",
        ["quantity", "mean", "p10", "p90"],
        rows, quick=quick, headline=head,
        notes=f"Ran {s['run_time_s']:.0f} s.",
    )  # fmt: skip


if __name__ == "__main__":
    main()
