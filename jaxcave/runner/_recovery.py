"""Ore and metal recovery: what was drawn as a share of what lay in the draw column.

Definitions (also in ``summary.json``'s ``drawpoint_summary`` and in
``docs/cli.md``, "Recovery"), on the one draw column of :mod:`._draw_column`:

- **Ore**: the tonnes of non-diluent material (``[dilution] diluent`` are the
  diluent). **Metal** of a grade ``g``: tonnes x ``g``, in the unit the grade's
  name gives (:func:`metal_unit`): a % grade gives t of metal (t x g / 100), a
  g/t or ppm grade g (t x g), any other grade t x grade. Metal is counted in all
  the material drawn or in situ, diluent included (a diluent with a grade, read
  or given by ``[dilution] waste_grades``, carries metal both ways).
- **Missing grades** (sparse exports, :mod:`._sparse`) are unknown, not zero:
  metal is summed over the tonnes of known grade only, drawn and in situ alike,
  so ``<G>_metal_recovery_pct`` is the recovery of the metal of known grade;
  ``<G>_column_unknown_t`` are the column's in-situ tonnes of unknown grade
  (``<G>_unknown_t``: those drawn). ``waste_grades`` fills them where given, so
  they count as known.
- **Per drawpoint** (``drawpoint_report.csv`` per period, cumulative to its
  end; ``drawpoint_summary.csv`` over the run): ``ore_recovery_pct`` = 100 x ore
  drawn by the drawpoint / in-situ ore of its draw column, and
  ``<G>_metal_recovery_pct`` = 100 x metal drawn / in-situ metal of the column.
  What a drawpoint draws from outside its column (lateral flow from a
  neighbour's column or from beyond the tributary radius) counts as drawn, so a
  drawpoint's recovery can exceed 100 %: kept, not clipped (it says the
  drawpoint drew its neighbours' ore).
- **Over the footprint** (``summary.json``, ``recovery.footprint``): 100 x ore
  drawn by any drawpoint *whose original cell lies in the union of the draw
  columns* / in-situ ore of that union (likewise the metal), from the
  extraction log's origin cells. The tributary areas partition the plan (each
  plan cell has one owner, :attr:`DrawColumns.owner`; a footprint cell is its
  own drawpoint's only), so the columns never overlap and the union's in-situ
  ore is the sum of the columns'; every cell is drawn at most once, so the
  footprint recovery lies in [0, 100]. Ore drawn from outside the union (cells
  of no tributary area, below a drawpoint's level) is reported apart
  (``ore_drawn_outside_columns_t``).
- **Periods**: the recovery at the end of period ``p`` is the cumulative drawn
  over the column of period ``p``. Without ``[cave]`` the column is fixed and the
  recovery never falls; in a ``[cave]`` run the column grows with the cave
  (:func:`jaxcave.runner._report.cave_columns`'s cave per period), so a period
  whose cave adds more ore than is drawn lowers the recovery.
"""

from __future__ import annotations

import dataclasses
import warnings
from collections.abc import Sequence

import numpy as np

from .. import flow
from ._draw_column import DrawColumns
from ._sparse import known_name

__all__ = [
    "Recovery",
    "column_sums",
    "definition",
    "footprint_json",
    "metal_unit",
    "recovery",
    "recovery_columns",
]


def metal_unit(grade: str) -> tuple[float, str]:
    """``(factor, unit)``: metal = tonnes x grade x factor, in ``unit``, from the
    grade's name (``_pct``: %, t of metal; ``_gt``/``_gpt``/``_ppm``: g; else t x
    grade)."""
    low = grade.lower()
    if low.endswith(("_pct", "pct", "_percent", "%")):
        return 0.01, "t"
    if low.endswith(("_gt", "_gpt", "_g_t", "gpt", "_ppm", "ppm")):
        return 1.0, "g"
    return 1.0, "t x grade"


def column_sums(dc: DrawColumns, caved: np.ndarray, values: dict) -> dict:
    """Sums over each drawpoint's draw column of cell fields ``{name: (nx, ny,
    nz)}``, ``{name: (D,)}``: the cells of its tributary area (``dc.owner``) from
    its level up that are in ``caved`` (the column of :func:`draw_columns`)."""
    caved = np.asarray(caved, bool)
    D = len(dc.level)
    owner = np.asarray(dc.owner)
    level = np.where(owner >= 0, np.asarray(dc.level)[np.maximum(owner, 0)], 0)
    k = np.arange(caved.shape[2])
    # each cell's column (-1: none); the tributary areas partition the plan, so a
    # cell is in one column at most and one bincount per field sums them all
    col = np.where(
        (owner >= 0)[:, :, None] & (k[None, None, :] >= level[:, :, None]) & caved,
        owner[:, :, None],
        -1,
    ).reshape(-1)
    ok = col >= 0
    return {
        name: np.bincount(
            col[ok], weights=np.asarray(v, float).reshape(-1)[ok], minlength=D
        )[:D]
        for name, v in values.items()
    }


def _cell_fields(inputs) -> tuple[dict, dict]:
    """In-situ tonnes of ore, metal and unknown-grade tonnes per cell, and the
    metal factors."""
    bm = inputs.block_model
    t = np.asarray(bm.cell_tonnes, float)
    ore = ~np.isin(np.asarray(bm.material), list(inputs.diluent_ids))
    f = {"ore_t": np.where(ore, t, 0.0)}
    factors = {}
    attrs = bm.attributes
    for g in inputs.grade_names:
        factors[g], _ = metal_unit(g)
        a = np.asarray(attrs[g], float)  # 0 where unknown (grade_attributes)
        f[f"metal:{g}"] = t * np.where(np.isfinite(a), a, 0.0) * factors[g]
        if g in inputs.grade_gaps:
            f[f"unknown:{g}"] = t * (1.0 - np.asarray(attrs[known_name(g)], float))
    return f, factors


def _caves(inputs, caved_period):
    """A function ``(r, p) -> (key, caved mask)``: the cells that can be drawn at
    the end of period ``p`` (without ``[cave]``: the block model's cave)."""
    bm = inputs.block_model
    air = np.asarray(bm.air, bool)
    if caved_period is None:
        g = np.asarray(bm.granular, bool)
        return lambda r, p: (b"static", g)
    cp = np.asarray(caved_period)

    def cave(r, p):
        c = (cp[r] >= 0) & (cp[r] <= p) & ~air  # granular of that period's cave
        return np.packbits(c).tobytes(), c

    return cave


@dataclasses.dataclass(frozen=True, eq=False)
class Recovery:
    """Recovery of a run (see the module).

    Attributes:
        by_period: per drawpoint, cumulative to the end of each period, ``(R, P,
            D)``: ``ore_drawn_t``, ``ore_recovery_pct``, ``<G>_metal_drawn``,
            ``<G>_metal_recovery_pct``; and the column in situ ``column_ore_t``,
            ``<G>_column_metal``, ``<G>_column_unknown_t`` (grades with gaps).
        footprint: per replicate and period ``(R, P)``: ``ore_recovery_pct``,
            ``<G>_metal_recovery_pct``, ``column_ore_t``, ``ore_drawn_t`` (from
            the union), ``ore_drawn_outside_columns_t``; NaN where the extraction
            log is incomplete.
        metal_units: the unit of each grade's metal.
    """

    by_period: dict
    footprint: dict
    metal_units: dict


def recovery(inputs, states, hist, dc: DrawColumns, *, caved_period=None) -> Recovery:
    """Ore and metal recovery per drawpoint and period and over the footprint.

    Args:
        inputs: the run's inputs (:class:`jaxcave.runner.FlowInputs`).
        states: final flow states batched over replicates (their extraction logs
            give the footprint's origin cells).
        hist: the history ``(R, P, D)``.
        dc: the draw columns (only the tributary areas and levels are used: they
            do not depend on the cave).
        caved_period: ``[cave]`` runs: ``(R, nx, ny, nz)``, the period before
            whose draw each block caved (-1 never); the column of period ``p``
            holds the cells caved by its end.
    """
    t = np.asarray(hist.tonnes, float)
    R, P, D = t.shape
    tbm = np.asarray(hist.tonnes_by_material, float)
    ore_p = t - tbm[..., list(inputs.diluent_ids)].sum(axis=-1)
    attrs = np.asarray(hist.attributes, float)
    names = tuple(inputs.block_model.attributes)
    cells, factors = _cell_fields(inputs)
    units = {g: metal_unit(g)[1] for g in inputs.grade_names}
    cave = _caves(inputs, caved_period)
    memo: dict[bytes, dict] = {}
    col = {name: np.zeros((R, P, D)) for name in cells}
    for r in range(R):
        for p in range(P):
            key, c = cave(r, p)
            if key not in memo:
                memo[key] = column_sums(dc, c, cells)
            for name in cells:
                col[name][r, p] = memo[key][name]
    drawn = {"ore_t": np.cumsum(ore_p, axis=1)}
    for g in inputs.grade_names:
        a = attrs[..., names.index(g)]  # tonnage-weighted, 0 where unknown
        m = np.where(t > 0, t * np.where(np.isfinite(a), a, 0.0), 0.0)
        drawn[f"metal:{g}"] = np.cumsum(m * factors[g], axis=1)

    def pct(num, den):
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(den > 0, 100.0 * num / np.where(den > 0, den, 1.0), np.nan)

    by = {
        "ore_drawn_t": drawn["ore_t"],
        "column_ore_t": col["ore_t"],
        "ore_recovery_pct": pct(drawn["ore_t"], col["ore_t"]),
    }
    for g in inputs.grade_names:
        by[f"{g}_metal_drawn"] = drawn[f"metal:{g}"]
        by[f"{g}_column_metal"] = col[f"metal:{g}"]
        by[f"{g}_metal_recovery_pct"] = pct(drawn[f"metal:{g}"], col[f"metal:{g}"])
        if g in inputs.grade_gaps:
            by[f"{g}_column_unknown_t"] = col[f"unknown:{g}"]
    foot = _footprint(inputs, states, dc, cave, R, P, cells, factors, col)
    return Recovery(by, foot, units)


def _footprint(inputs, states, dc, cave, R, P, cells, factors, col):
    """The footprint's recovery ``(R, P)`` from the extraction logs' origins."""
    union = {name: v.sum(axis=-1) for name, v in col.items()}  # disjoint columns
    num = {n: np.full((R, P), np.nan) for n in cells if not n.startswith("unknown:")}
    outside = np.full((R, P), np.nan)
    diluent = list(inputs.diluent_ids)
    attrs = {n: np.asarray(a, float) for n, a in inputs.block_model.attributes.items()}
    for r in range(R):
        st = flow.replicate(states, r)
        if int(st.log_count) > st.geometry.log_capacity:
            continue  # the log lost cells: the origins are not all known (NaN)
        log = flow.extraction_log(st)
        i, j, k = log["i"], log["j"], log["k"]
        own = dc.owner[i, j]
        level = np.where(own >= 0, dc.level[np.maximum(own, 0)], 0)
        in_area = (own >= 0) & (k >= level)
        ore = ~np.isin(log["material"], diluent)
        for p in range(P):
            _, c = cave(r, p)
            inside = in_area & c[i, j, k] & (log["period"] <= p)
            num["ore_t"][r, p] = log["tonnes"][inside & ore].sum()
            drawn_p = log["period"] <= p
            outside[r, p] = log["tonnes"][~inside & ore & drawn_p].sum()
            for g in inputs.grade_names:
                a = attrs[g][i, j, k]
                m = log["tonnes"] * np.where(np.isfinite(a), a, 0.0) * factors[g]
                num[f"metal:{g}"][r, p] = m[inside].sum()

    def pct(n, d):
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.where(d > 0, 100.0 * n / np.where(d > 0, d, 1.0), np.nan)

    out = {
        "ore_recovery_pct": pct(num["ore_t"], union["ore_t"]),
        "column_ore_t": union["ore_t"],
        "ore_drawn_t": num["ore_t"],
        "ore_drawn_outside_columns_t": outside,
    }
    for g in inputs.grade_names:
        out[f"{g}_metal_recovery_pct"] = pct(num[f"metal:{g}"], union[f"metal:{g}"])
        out[f"{g}_column_metal"] = union[f"metal:{g}"]
    return out


def recovery_columns(rec: Recovery, grades) -> dict:
    """The report's recovery columns per (replicate, period, drawpoint) ``(R, P,
    D)``: ``ore_recovery_pct`` and ``<G>_metal_recovery_pct``, cumulative."""
    keys = ["ore_recovery_pct"] + [f"{g}_metal_recovery_pct" for g in grades]
    return {k: rec.by_period[k] for k in keys}


def footprint_json(rec: Recovery, periods, percentiles: Sequence[float]) -> dict:
    """``summary.json``'s ``recovery``: the footprint's recovery over the run and
    at the end of each period (ensembles: mean and percentiles over replicates)."""
    R = next(iter(rec.footprint.values())).shape[0]

    def stats(v):  # v: (R,) or (R, P)
        v = np.asarray(v, float)
        if R == 1:
            return _floats(v[0])
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all NaN: log incomplete
            out = {"mean": _floats(np.nanmean(v, axis=0))}
            for q in percentiles:
                out[f"p{q:g}"] = _floats(np.nanpercentile(v, q, axis=0))
        return out

    return {
        "metal_units": dict(rec.metal_units),
        "footprint": {k: stats(v[:, -1]) for k, v in rec.footprint.items()},
        "footprint_by_period": {
            "periods": list(periods),
            **{k: stats(v) for k, v in rec.footprint.items()},
        },
    }


def _floats(v):
    """JSON-ready floats (NaN -> None)."""
    v = np.asarray(v, float)
    if v.ndim == 0:
        return None if not np.isfinite(v) else float(v)
    return [None if not np.isfinite(x) else float(x) for x in v]


def definition(metal_units: dict) -> dict:
    """The recovery's definitions, JSON-ready (``summary.json``)."""
    d = {
        "ore": "tonnes of non-diluent material ([dilution] diluent)",
        "ore_recovery_pct": (
            "100 x ore drawn by the drawpoint (cumulative) / in-situ ore of its draw "
            "column (column_ore_t); ore drawn from outside the column (lateral flow) "
            "counts, so a drawpoint can exceed 100 %"
        ),
        "metal": (
            "tonnes x grade of everything drawn or in situ, diluent included; % "
            "grades give t of metal (t x grade / 100), g/t and ppm grades g"
        ),
        "metal_units": dict(metal_units),
        "metal_recovery_pct": (
            "<G>_metal_recovery_pct = 100 x metal drawn / in-situ metal of the draw "
            "column; missing grades are unknown: both are summed over the tonnes of "
            "known grade (<G>_column_unknown_t: the column's tonnes of unknown "
            "grade); [dilution] waste_grades fills them where given"
        ),
        "footprint_recovery": (
            "summary.json recovery.footprint: 100 x ore (metal) drawn whose original "
            "cell lies in the union of the draw columns / in-situ ore (metal) of the "
            "union; the tributary areas partition the plan, so columns do not "
            "overlap and nothing is counted twice; 0-100 %; ore drawn from outside "
            "the union: ore_drawn_outside_columns_t"
        ),
        "recovery_by_period": (
            "drawpoint_report.csv: cumulative to the end of the period over that "
            "period's column (fixed without [cave]; a [cave] run's column grows "
            "with the cave, so its recovery can fall in a period)"
        ),
    }
    return d
