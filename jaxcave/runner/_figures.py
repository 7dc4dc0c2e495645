"""PNG figures of a run (matplotlib, Agg backend).

Vertical sections are Easting-Elevation planes through the row of blocks holding
the most drawpoints; plan views are Easting-Northing planes a quarter of the model
height above the drawpoint level. Both are stated in each figure's title. Every
colour is labelled: a colour bar with its quantity and unit, or a legend entry
(solid rock, air and empty cells each have their own colour).

Planners' figures: ``grade_tonnage.png`` (tonnes drawn above a cut-off grade and
their mean grade, per drawpoint and for the mine), ``drawn_vs_scheduled.png``
(tonnes per period), ``hod_map.png`` (height of draw at the end of each period) and
``dilution_entry_map.png``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .. import flow
from .._plot_style import (
    coordinate_ticks,
    drawpoint_styles,
    legend_outside,
    period_ticks,
)
from ._inputs import FlowInputs
from ._sparse import known_name

__all__ = ["write_figures", "section_and_plan"]


def section_and_plan(inputs: FlowInputs) -> tuple[int, int]:
    """The row ``j`` of the vertical section and the level ``k`` of the plan view."""
    cells = np.array([fp[0] for fp in inputs.drawpoints.cells])
    j = int(np.bincount(cells[:, 1]).argmax())
    nz = inputs.block_model.shape[2]
    k = int(min(cells[:, 2].min() + max(1, nz // 4), nz - 1))
    return j, k


def _extent(inputs: FlowInputs, a: int, b: int):
    t = inputs.table
    h = t.cell_size_m
    lo = [o - h / 2 for o in t.origin_m]
    return [lo[a], lo[a] + t.shape[a] * h, lo[b], lo[b] + t.shape[b] * h]


_NAMES = ("Easting (m)", "Northing (m)", "Elevation (m)")
_TURNED = ("model x (m)", "model y (m)", "Elevation (m)")


def _names(inputs) -> tuple[str, str, str]:
    """Axis labels: Easting/Northing, or the model frame of a turned model."""
    return _TURNED if inputs.table.bearing_deg else _NAMES


def _plan_xy(inputs, r) -> tuple[float, float]:
    """A drawpoint's plan position in the figures' frame (the model's)."""
    x, y = inputs.table.to_model_frame(r.easting_m, r.northing_m)
    return float(x), float(y)


def _show(ax, inputs, field, j, k, view, **kw):
    if view == "section":
        img, ext, yl = field[:, j, :].T, _extent(inputs, 0, 2), _names(inputs)[2]
        y = inputs.table.origin_m[1] + j * inputs.table.cell_size_m
        along = "model y" if inputs.table.bearing_deg else "Northing"
        ax.set_title(f"{kw.pop('title')}\nsection at {along} {y:g} m", fontsize=9)
    else:
        img, ext, yl = field[:, :, k].T, _extent(inputs, 0, 1), _names(inputs)[1]
        z = inputs.table.origin_m[2] + k * inputs.table.cell_size_m
        ax.set_title(f"{kw.pop('title')}\nplan at Elevation {z:g} m", fontsize=9)
    im = ax.imshow(img, origin="lower", extent=ext, interpolation="nearest", **kw)
    ax.set_xlabel(_names(inputs)[0])
    ax.set_ylabel(yl)
    coordinate_ticks(ax)  # mine coordinates in full, never colliding
    return im


# cell states that hold no material, each with its own colour (material_codes)
_STATES = (("solid rock", "dimgrey"), ("air", "lightskyblue"), ("empty", "white"))
_ROCK, _AIR, _EMPTY = -1, -2, -3


def material_codes(inputs: FlowInputs, fields: dict, states=None) -> tuple:
    """Material ids before and after the draw with the cells that hold no material
    coded ``-1`` solid rock, ``-2`` air, ``-3`` empty (a void or an air gap left by
    the draw); after the draw from replicate 0 of ``states``."""

    bm = inputs.block_model
    cave, air = np.asarray(bm.cave), np.asarray(bm.air)
    before = np.where(cave, np.asarray(fields["material"]), _ROCK)
    before = np.where(cave & air, _AIR, before)
    after = np.asarray(fields["material_final"]).copy()
    if states is not None:
        cm = np.asarray(flow.cell_markers(flow.replicate(states, 0)))
        after = np.where(cm == flow.ROCK, _ROCK, after)
        after = np.where(cm == flow.AIR, _AIR, after)
        after = np.where((cm == flow.VOID) | (cm == flow.GAP), _EMPTY, after)
    else:
        after = np.where(after < 0, _EMPTY, after)
        after = np.where(~cave, _ROCK, after)
    return before.astype(int), after.astype(int)


def _material_plot(ax, inputs, mat, j, k, view, title):
    from matplotlib import colors

    labels = list(inputs.material_labels)
    n = len(_STATES)
    # codes -3..-1 then the materials: one colour and one colour-bar tick each
    cmap = colors.ListedColormap(
        [c for _, c in _STATES[::-1]] + [f"C{m % 10}" for m in range(len(labels))]
    )
    im = _show(
        ax, inputs, np.asarray(mat, float), j, k, view, title=title, cmap=cmap,
        vmin=-n - 0.5, vmax=len(labels) - 0.5,
    )  # fmt: skip
    cb = ax.figure.colorbar(im, ax=ax, ticks=range(-n, len(labels)), shrink=0.8)
    cb.ax.set_yticklabels([s for s, _ in _STATES[::-1]] + labels)
    cb.set_label("material")


def _footprint_outlines(ax, inputs):
    """Outline each footprint cell in black (a one-cell footprint is the cell under
    the marker), with a legend entry."""
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    t = inputs.table
    h = t.cell_size_m
    for fp in inputs.drawpoints.cells:
        for i, j, _ in fp:
            x = t.origin_m[0] + (i - 0.5) * h
            y = t.origin_m[1] + (j - 0.5) * h
            ax.add_patch(Rectangle((x, y), h, h, fill=False, lw=1.2, ec="k"))
    ax.legend(
        handles=[
            Line2D([], [], marker="^", color="k", ls="", label="drawpoint"),
            Rectangle((0, 0), 1, 1, fill=False, ec="k",
                      label="cells each drawpoint draws from"),
        ],
        fontsize=7, loc="upper left", bbox_to_anchor=(0.0, -0.2), ncol=2,
    )  # fmt: skip


def write_figures(
    inputs: FlowInputs,
    fields: dict,
    bands: dict,
    out: Path,
    *,
    probes: dict | None = None,
    summary=None,
    history=None,
    states=None,
) -> list:
    """Write the figures into ``out`` and return their paths.

    Args:
        inputs: the run's inputs.
        fields: 3D fields of the run (see :func:`jaxcave.runner.run_fields`).
        bands: cumulative tonnes and dilution per replicate, ``(R, P, D)`` arrays
            under ``cum_tonnes`` and ``cum_dilution_pct``.
        out: the folder.
        probes: coupled runs with stress: the extraction-level probe series
            (``names``, ``period``, ``mass_drawn_t``, ``ratio`` (T, n)).
        summary: the per-drawpoint summary (:class:`._report.DrawpointSummary`):
            adds the HOD and dilution-entry maps.
        history: the run's history ``(R, P, D)``: adds drawn vs scheduled tonnes.
        states: the final states (batched): adds the grade-tonnage curves and
            tells solid rock, air and empty cells apart after the draw.
    """
    with warnings.catch_warnings():
        # a drawpoint that drew nothing has NaN dilution and grades (gaps in the
        # curves, '-' on the maps): expected, not worth a warning
        warnings.filterwarnings(
            "ignore", "All-NaN slice|Mean of empty slice", RuntimeWarning
        )
        return _write_figures(
            inputs, fields, bands, out, probes=probes, summary=summary,
            history=history, states=states,
        )  # fmt: skip


def _write_figures(
    inputs, fields, bands, out, *, probes, summary, history, states
) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    j, k = section_and_plan(inputs)
    R = bands["cum_tonnes"].shape[0]
    paths = []

    def save(fig, name):
        if fig.get_layout_engine() is None:  # constrained layouts lay out alone
            fig.tight_layout()
        p = out / name
        # tight: titles and the legends placed outside the axes are kept whole
        fig.savefig(p, dpi=110, bbox_inches="tight")
        plt.close(fig)
        paths.append(p)

    # drawpoint layout on the drawpoint level
    fig, ax = plt.subplots(figsize=(6, 4.5))
    k0 = int(min(fp[0][2] for fp in inputs.drawpoints.cells))
    before, after = material_codes(inputs, fields, states)
    _material_plot(
        ax, inputs, before, j, k0, "plan",
        "drawpoints and the cells they draw from,\non the material of their level",
    )  # fmt: skip
    _footprint_outlines(ax, inputs)
    for r in inputs.records:
        xy = _plan_xy(inputs, r)
        ax.plot(*xy, "k^", ms=8)
        ax.annotate(r.name, xy, xytext=(4, 4), textcoords="offset points",
                    fontsize=8)  # fmt: skip
    save(fig, "drawpoint_layout.png")

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for col, (_key, when) in enumerate(
        [("material", "before"), ("material_final", "after")]
    ):
        mat = before if col == 0 else after
        for row, view in enumerate(("section", "plan")):
            _material_plot(
                axes[row, col], inputs, mat, j, k, view, f"material {when} the draw"
                + ("" if col == 0 or R == 1 else " (replicate 0)"),
            )  # fmt: skip
    save(fig, "material.png")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4))
    _origin_plot(fig, axes, inputs, fields, after, j, k, R)
    save(fig, "marker_origin.png")

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    what = f"share of the {R} replicates" if R > 1 else "1: yes, 0: no"
    for row, (key, name) in enumerate(
        [
            ("extraction_zone", "rock that was drawn (extraction zone)"),
            ("movement_zone", "rock that moved (movement zone)"),
        ]
    ):
        for col, view in enumerate(("section", "plan")):
            im = _show(
                axes[row, col], inputs, fields[key], j, k, view,
                title=f"{name}, where it lay before the draw", cmap="magma",
                vmin=0, vmax=1,
            )  # fmt: skip
            fig.colorbar(im, ax=axes[row, col], shrink=0.8, label=what)
    save(fig, "zones.png")

    fig = _dilution_curves(plt, inputs, bands)
    save(fig, "dilution.png")

    if history is not None:
        fig, ax = plt.subplots(figsize=(7, 4.5))
        _drawn_vs_scheduled(ax, inputs, history, bands["percentiles"])
        save(fig, "drawn_vs_scheduled.png")
    if states is not None and inputs.grade_names:
        fig = _grade_tonnage(plt, inputs, states)
        save(fig, "grade_tonnage.png")
    if summary is not None and summary.recovery is not None:
        fig = _recovery_curves(plt, inputs, summary, bands["percentiles"])
        save(fig, "recovery.png")
    if summary is not None:
        fig = _hod_maps(plt, inputs, summary)
        save(fig, "hod_map.png")
        fig, ax = plt.subplots(figsize=(6.5, 4.8))
        _dilution_entry_map(ax, inputs, summary)
        save(fig, "dilution_entry_map.png")
    if "sigma_v_MPa" in fields:
        _stress_figures(inputs, fields, probes, j, k, R, plt, save)
    return paths


def _diluent_words(inputs) -> str:
    """The diluent materials in words ("waste", "cap and waste")."""
    names = [str(inputs.material_labels[i]) for i in inputs.diluent_ids]
    return " and ".join(names) if names else "diluent"


def _dilution_curves(plt, inputs, bands):
    """Cumulative dilution against cumulative tonnes, per drawpoint (median over
    replicates, the outer percentiles as a band for highlighted drawpoints)."""
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    ct, cd = bands["cum_tonnes"], bands["cum_dilution_pct"]
    R = ct.shape[0]
    qlo, qhi = bands["percentiles"][0], bands["percentiles"][-1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        final = np.nanmedian(cd[:, -1, :], axis=0)
    styles = drawpoint_styles(inputs.drawpoints.names, final)
    for d, st in enumerate(styles):
        x = np.nanmedian(ct[:, :, d], axis=0)
        y = np.nanmedian(cd[:, :, d], axis=0)
        ax.plot(x, y, "-o" if st["highlighted"] else "-", ms=3, color=st["color"],
                lw=st["lw"], alpha=st["alpha"], zorder=st["zorder"],
                label=st["label"])  # fmt: skip
        if R > 1 and st["highlighted"]:
            lo = np.nanpercentile(cd[:, :, d], qlo, axis=0)
            hi = np.nanpercentile(cd[:, :, d], qhi, axis=0)
            ax.fill_between(x, lo, hi, color=st["color"], alpha=0.15, lw=0)
    band = f"\nmedian of {R} replicates; shaded: p{qlo:g} to p{qhi:g}" if R > 1 else ""
    ax.set_title(
        f"dilution: share of {_diluent_words(inputs)} in everything each drawpoint "
        f"has drawn{band}",
        fontsize=9,
    )
    ax.set_xlabel("tonnes drawn by the drawpoint (t)")
    ax.set_ylabel(f"cumulative dilution (% {_diluent_words(inputs)})")
    ax.set_ylim(bottom=0)
    legend_outside(ax, title="drawpoint")
    return fig


def _recovery_curves(plt, inputs, summary, percentiles):
    """Ore recovery and each grade's metal recovery at the end of each period:
    per drawpoint (median over replicates) and over the footprint (with the
    outer percentiles as a band)."""
    rec = summary.recovery
    by, foot = rec.by_period, rec.footprint
    keys = [("ore_recovery_pct", "ore recovery")] + [
        (f"{g}_metal_recovery_pct", f"{g} metal recovery") for g in inputs.grade_names
    ]
    n = len(keys)
    fig, axes = plt.subplots(1, n, figsize=(5.2 * n + 1.8, 4.2), squeeze=False)
    R, P, _ = by["ore_recovery_pct"].shape
    x = np.arange(1, P + 1)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        final = np.nanmedian(by["ore_recovery_pct"][:, -1, :], axis=0)
    styles = drawpoint_styles(inputs.drawpoints.names, final)
    qlo, qhi = percentiles[0], percentiles[-1]
    for ax, (k, what) in zip(axes[0], keys, strict=True):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            med = np.nanmedian(by[k], axis=0)  # (P, D)
            f = foot[k]  # (R, P)
            fm = np.nanmedian(f, axis=0)
        for d, st in enumerate(styles):
            ax.plot(x, med[:, d], "-", color=st["color"], lw=st["lw"],
                    alpha=st["alpha"], zorder=st["zorder"],
                    label=st["label"])  # fmt: skip
        if R > 1:
            lo, hi = np.nanpercentile(f, qlo, axis=0), np.nanpercentile(f, qhi, axis=0)
            ax.fill_between(x, lo, hi, color="k", alpha=0.15, lw=0,
                            label=f"footprint p{qlo:g} to p{qhi:g}")  # fmt: skip
        ax.plot(x, fm, "k-o", lw=2.2, ms=3, zorder=4, label="whole footprint")
        ax.set_title(what, fontsize=9)
        ax.set_xlabel("end of period")
        ax.set_ylabel(f"{what} (%)")
        period_ticks(ax, x, inputs.periods)
        ax.set_ylim(bottom=0)
    legend_outside(axes[0, -1], title="drawpoint")
    rep = "" if R == 1 else f"; drawpoints: median of {R} replicates"
    cave = "" if inputs.scenario.cave is None else "; the columns grow with the cave"
    fig.suptitle(
        "recovery: drawn so far, % of what lay in situ in the draw columns"
        f"{rep}{cave}\n(a drawpoint can pass 100 % by drawing ore from its "
        "neighbours' columns; the whole footprint cannot)",
        fontsize=9,
    )
    return fig


def _origin_plot(fig, axes, inputs, fields, after, j, k, R):
    """Original elevation of the material in each cell; cells with no material
    (solid rock, air, empty) drawn in their own labelled colours underneath."""
    from matplotlib import colors
    from matplotlib.patches import Patch

    codes = np.where(after < 0, after, np.nan).astype(float)
    cmap = colors.ListedColormap([c for _, c in _STATES[::-1]])
    rep = "" if R == 1 else " (replicate 0)"
    for ax, view in zip(axes, ("section", "plan"), strict=True):
        _show(ax, inputs, codes, j, k, view, title="", cmap=cmap, vmin=-3.5,
              vmax=-0.5)  # fmt: skip
        im = _show(
            ax, inputs, fields["origin_elevation_m"], j, k, view,
            title=f"original elevation of the material now here{rep}",
            cmap="viridis",
        )  # fmt: skip
        fig.colorbar(im, ax=ax, shrink=0.8, label="original elevation (m)")
    axes[0].legend(
        handles=[Patch(fc=c, ec="k", lw=0.5, label=f"no material: {n}")
                 for n, c in _STATES],
        fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=3,
    )  # fmt: skip


def _period_labels(inputs) -> list[str]:
    return [str(p) for p in inputs.periods]


def _drawn_vs_scheduled(ax, inputs, history, percentiles):
    """Mine tonnes per period: what the schedule asked, what the draw-control rule
    gave (with ``[draw_control]``) and what was drawn (ensembles: mean, with the
    outer percentiles as an error bar); the title gives the shortfall against
    the schedule."""
    t = np.asarray(history.tonnes, float).sum(axis=-1)  # (R, P)
    R, P = t.shape
    x = np.arange(P)
    plan = inputs.draw_control
    asked = (plan["requested_t"] if plan is not None else inputs.schedule).sum(1)
    bars = [(asked, "asked by the schedule", "lightgrey")]
    if plan is not None:
        bars.append((inputs.schedule.sum(axis=1), "given by the draw-control rule",
                     "C1"))  # fmt: skip
    w = 0.8 / (len(bars) + 1)
    for b, (v, label, c) in enumerate(bars):
        ax.bar(x + (b - len(bars) / 2) * w, v, w, color=c, ec="k", lw=0.5,
               label=label)  # fmt: skip
    mean = t.mean(axis=0)
    xd = x + (len(bars) / 2) * w
    if R > 1:
        lo = np.percentile(t, percentiles[0], axis=0)
        hi = np.percentile(t, percentiles[-1], axis=0)
        err = np.stack([mean - lo, hi - mean])
        label = (
            f"drawn (mean of {R} replicates; bars p{percentiles[0]:g}-"
            f"p{percentiles[-1]:g})"
        )
        ax.bar(xd, mean, w, yerr=err, color="C0", label=label, capsize=2)
    else:
        ax.bar(xd, mean, w, color="C0", label="drawn")
    period_ticks(ax, x, _period_labels(inputs))
    ax.set_xlabel("period (as in the schedule)")
    ax.set_ylabel("tonnes, all drawpoints (t)")
    short = asked - mean
    worst = int(np.argmax(short)) if P else 0
    half_cell = 0.5 * float(np.max(np.asarray(inputs.block_model.cell_tonnes)))
    note = f"asked {asked.sum():,.0f} t, drawn {mean.sum():,.0f} t"
    if P and short[worst] > half_cell:
        note += (
            f"; largest shortfall against the schedule {short[worst]:,.0f} t in "
            f"period {inputs.periods[worst]}"
        )
    ax.set_title(f"tonnes per period, all drawpoints\n{note}", fontsize=9)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))


def _grade_tonnage(plt, inputs, states):
    """Grade-tonnage curves of what was drawn (replicate 0): for each cut-off
    grade, the tonnes drawn at or above it (per drawpoint and for the mine) and
    the mean grade of those tonnes (mine). Cells of unknown grade are left out."""

    st = flow.replicate(states, 0)
    log = flow.extraction_log(st)
    names = tuple(inputs.block_model.attributes)
    attrs = np.asarray(st.parcel_attributes)
    G = len(inputs.grade_names)
    fig, axes = plt.subplots(1, G, figsize=(7.0 * G, 5.2), squeeze=False)
    R = np.shape(states.grid)[0]
    for ax, g in zip(axes[0], inputs.grade_names, strict=True):
        grade = attrs[names.index(g)][log["marker"]]
        ok = np.ones(grade.shape, bool)
        if g in inputs.grade_gaps:
            ok = attrs[names.index(known_name(g))][log["marker"]] > 0
        t, grade, dp = log["tonnes"][ok], grade[ok], log["drawpoint"][ok]
        if t.size == 0:
            ax.set_axis_off()
            ax.text(0.5, 0.5, f"{g}: nothing of known grade drawn", ha="center")
            continue
        cut = np.linspace(grade.min(), grade.max(), 60)
        drawn = np.bincount(dp, weights=t, minlength=len(inputs.drawpoints))
        styles = drawpoint_styles(inputs.drawpoints.names, drawn)
        for d, st in enumerate(styles):
            sel = dp == d
            above = [(t[sel] * (grade[sel] >= c)).sum() for c in cut]
            ax.plot(cut, above, "-", lw=min(st["lw"], 1.2), color=st["color"],
                    alpha=st["alpha"], zorder=st["zorder"],
                    label=st["label"])  # fmt: skip
        mine = np.array([(t * (grade >= c)).sum() for c in cut])
        ax.plot(cut, mine, "k-", lw=2, label="all drawpoints")
        unit = _unit_words(g)
        ax.set_xlabel(f"cut-off grade {g}{unit}")
        ax.set_ylabel("tonnes drawn at or above the cut-off (t)")
        ax.set_ylim(bottom=0)
        ax2 = ax.twinx()
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.array([(t * grade)[grade >= c].sum() for c in cut]) / mine
        lab = f"all drawpoints: mean {g} above the cut-off (right axis)"
        ax2.plot(cut, mean, "k--", lw=1.5, label=lab)
        ax2.set_ylabel(f"mean grade above the cut-off, {g}{unit}")
        rep = "" if R == 1 else " (replicate 0)"
        unk = "" if g not in inputs.grade_gaps else "\ncells of unknown grade left out"
        ax.set_title(f"grade-tonnage curve of the material drawn{rep}{unk}", fontsize=9)
        h1, l1 = ax.get_legend_handles_labels()
        h2, l2 = ax2.get_legend_handles_labels()
        # outside, under the axes (the right of the axes holds the mean grade's)
        order = sorted(range(len(l1)), key=lambda i: l1[i].startswith("other "))
        ax.legend([h1[i] for i in order] + h2, [l1[i] for i in order] + l2,
                  fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.14),
                  ncol=3)  # fmt: skip
    return fig


def _unit_words(grade: str) -> str:
    """`` (%)``, `` (g/t)``, `` (ppm)`` from a grade's name, else nothing."""
    low = grade.lower()
    if low.endswith(("_pct", "pct", "_percent")):
        return " (%)"
    if low.endswith(("_gt", "_gpt", "_g_t", "gpt")):
        return " (g/t)"
    if low.endswith("ppm"):
        return " (ppm)"
    return ""


def _footprint_image(inputs, values, owner=None) -> np.ndarray:
    """A plan image (nx, ny) with each drawpoint's footprint cells (or, with
    ``owner`` (nx, ny), its tributary area) set to its value (NaN elsewhere)."""
    nx, ny, _ = inputs.block_model.shape
    if owner is not None:
        v = np.asarray(values, float)
        return np.where(owner >= 0, v[np.maximum(owner, 0)], np.nan)
    img = np.full((nx, ny), np.nan)
    for d, fp in enumerate(inputs.drawpoints.cells):
        for i, j, _ in fp:
            img[i, j] = values[d]
    return img


def _plan_values(ax, inputs, values, cmap, vmin, vmax, fmt, owner=None):
    t = inputs.table
    img = _footprint_image(inputs, values, owner)
    ax.set_facecolor("whitesmoke")
    im = ax.imshow(
        img.T, origin="lower", extent=_extent(inputs, 0, 1), interpolation="nearest",
        cmap=cmap, vmin=vmin, vmax=vmax,
    )  # fmt: skip
    for r, v in zip(inputs.records, values, strict=True):
        xy = _plan_xy(inputs, r)
        ax.plot(*xy, "k^", ms=5)
        txt = "-" if not np.isfinite(v) else fmt.format(v)
        ax.annotate(f"{r.name}\n{txt}", xy, xytext=(3, 3),
                    textcoords="offset points", fontsize=6)  # fmt: skip
    ax.set_xlabel(_names(inputs)[0])
    ax.set_ylabel(_names(inputs)[1])
    coordinate_ticks(ax)
    del t
    return im


def _hod_maps(plt, inputs, summary):
    """HOD (m: cumulative tonnes / tonnes per metre, the draw-control rule's HOD)
    at the end of each period, one plan panel each (at most 12: evenly chosen
    periods, named in the panel titles); the tributary areas shaded."""
    hod = np.nanmean(summary.per_replicate["hod_m_by_period"], axis=0)  # (P, D)
    P = hod.shape[0]
    show = np.unique(np.linspace(0, P - 1, min(P, 12)).round().astype(int))
    ncol = min(4, show.size)
    nrow = -(-show.size // ncol)
    fig, axes = plt.subplots(
        nrow, ncol, figsize=(3.6 * ncol + 1.2, 3.2 * nrow), squeeze=False,
        layout="constrained",
    )  # fmt: skip
    top = float(np.nanmax(hod)) if np.isfinite(hod).any() else 1.0
    top = top if top > 0 else 1.0
    im = None
    for ax, p in zip(axes.flat, show, strict=False):
        im = _plan_values(ax, inputs, hod[p], "YlOrRd", 0.0, top, "{:.1f} m",
                          owner=summary.draw_columns.owner)  # fmt: skip
        ax.set_title(f"end of period {inputs.periods[p]}", fontsize=8)
    fig.get_layout_engine().set(wspace=0.06)  # room between Easting labels
    for n, ax in enumerate(axes.flat):
        if n % ncol:  # the coordinates are labelled once per row
            ax.set_ylabel("")
            ax.tick_params(labelleft=False)
        if n + ncol < show.size:  # and once per column
            ax.set_xlabel("")
            ax.tick_params(labelbottom=False)
    for ax in list(axes.flat)[show.size :]:
        ax.set_axis_off()
    R = summary.per_replicate["hod_m_by_period"].shape[0]
    fig.suptitle(
        "height of draw at the end of each period (m: tonnes drawn / tonnes per "
        "metre of the drawpoint's area"
        + ("" if R == 1 else f"; mean of {R} replicates")
        + ")\neach drawpoint's area coloured by its height of draw; light grey: "
        "no drawpoint's area",
        fontsize=9,
    )
    fig.colorbar(im, ax=axes, shrink=0.8, label="HOD (m)")
    return fig


def _dilution_entry_map(ax, inputs, summary):
    de = summary.per_replicate["dilution_entry_pct"]  # (R, D)
    R = de.shape[0]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: no entry yet
        v = np.nanmean(de, axis=0)
    top = max(100.0, float(np.nanmax(v))) if np.isfinite(v).any() else 100.0
    im = _plan_values(ax, inputs, v, "viridis", 0.0, top, "{:.0f} %",
                      owner=summary.draw_columns.owner)  # fmt: skip
    ax.set_title(
        f"dilution entry: % of the ore column drawn when {_diluent_words(inputs)} "
        "first reports"
        + ("" if R == 1 else f"\n(mean of the {R} replicates where it did)")
        + "\neach drawpoint's area coloured; '-': none drawn yet; light grey: "
        "no drawpoint's area",
        fontsize=8,
    )
    ax.figure.colorbar(im, ax=ax, shrink=0.8, label="dilution entry (% of ore column)")


def _stress_figures(inputs, fields, probes, j, k, R, plt, save):
    rep = "" if R == 1 else " (replicate 0)"
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    s = fields["sigma_v_MPa"]
    ratio = fields["sigma_v_ratio"]
    finite = ratio[np.isfinite(ratio)]
    top = max(2.0, float(np.nanpercentile(finite, 99))) if finite.size else 2.0
    for row, (f, name, unit, kw) in enumerate(
        [
            (s, "vertical stress after the draw", "vertical stress (MPa)",
             {"cmap": "viridis", "vmin": 0.0}),
            (ratio, "vertical stress after the draw / before it",
             "ratio (1: unchanged)", {"cmap": "RdBu_r", "vmin": 0.0, "vmax": top}),
        ]
    ):  # fmt: skip
        for col, view in enumerate(("section", "plan")):
            ax = axes[row, col]
            im = _show(ax, inputs, f, j, k, view, title=name + rep, **kw)
            ax.set_facecolor("lightgrey")
            fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
    from matplotlib.patches import Patch

    axes[1, 0].legend(
        handles=[Patch(fc="lightgrey", ec="k", lw=0.5,
                       label="no parcel (empty, air or solid rock): no stress")],
        loc="upper center", bbox_to_anchor=(0.5, -0.18), fontsize=8,
    )  # fmt: skip
    save(fig, "stress.png")

    fig, ax = plt.subplots(figsize=(7, 4.5))
    if probes is not None and len(probes["period"]) > 1:
        k0 = min(c[2] for fp in inputs.drawpoints.cells for c in fp)
        z = inputs.table.origin_m[2] + k0 * inputs.table.cell_size_m
        x = np.asarray(probes["mass_drawn_t"], float)
        plain = {"drawpoints": "drawpoint cells",
                 "other_caved": "the other broken-rock cells of the level"}  # fmt: skip
        for n, name in enumerate(probes["names"]):
            ax.plot(x, np.asarray(probes["ratio"])[:, n], "-o", ms=3,
                    label=plain.get(name, name))  # fmt: skip
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.set_xlabel("tonnes drawn so far, all drawpoints (t)")
        ax.set_ylabel("vertical stress / vertical stress before the draw")
        ax.set_ylim(bottom=0)
        ax.set_title(
            "mean vertical stress on the extraction level "
            f"(Elevation {z:g} m){rep}\nat each stress update, as a share of the "
            "stress before the draw",
            fontsize=9,
        )
        legend_outside(ax)
    else:
        ax.set_axis_off()
        ax.text(0.5, 0.5, "one stress reading only", ha="center")
    save(fig, "stress_extraction_level.png")
