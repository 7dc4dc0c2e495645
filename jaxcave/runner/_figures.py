"""PNG figures of a run (matplotlib, Agg backend).

Vertical sections are Easting-Elevation planes through the row of blocks holding
the most drawpoints; plan views are Easting-Northing planes a quarter of the model
height above the drawpoint level. Both are stated in each figure's title.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.ticker import MaxNLocator

from ._inputs import FlowInputs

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


def _show(ax, inputs, field, j, k, view, **kw):
    if view == "section":
        img, ext, yl = field[:, j, :].T, _extent(inputs, 0, 2), _NAMES[2]
        y = inputs.table.origin_m[1] + j * inputs.table.cell_size_m
        ax.set_title(f"{kw.pop('title')}\nsection at Northing {y:g} m", fontsize=9)
    else:
        img, ext, yl = field[:, :, k].T, _extent(inputs, 0, 1), _NAMES[1]
        z = inputs.table.origin_m[2] + k * inputs.table.cell_size_m
        ax.set_title(f"{kw.pop('title')}\nplan at Elevation {z:g} m", fontsize=9)
    im = ax.imshow(img, origin="lower", extent=ext, interpolation="nearest", **kw)
    ax.set_xlabel(_NAMES[0])
    ax.set_ylabel(yl)
    ax.xaxis.set_major_locator(MaxNLocator(5))
    return im


def _material_plot(ax, inputs, mat, j, k, view, title):
    from matplotlib import colors

    labels = inputs.material_labels
    cmap = colors.ListedColormap(
        [f"C{m % 10}" for m in range(len(labels))]
    ).with_extremes(under="lightgrey")
    masked = np.where(mat >= 0, mat, -1).astype(float)
    im = _show(
        ax, inputs, masked, j, k, view, title=title, cmap=cmap,
        vmin=-0.5, vmax=len(labels) - 0.5,
    )  # fmt: skip
    cb = ax.figure.colorbar(im, ax=ax, ticks=range(len(labels)), shrink=0.8)
    cb.ax.set_yticklabels(labels)


def _footprint_outlines(ax, inputs):
    """Outline each footprint cell, one colour per drawpoint (a one-cell footprint
    is the cell under the marker)."""
    from matplotlib.patches import Rectangle

    t = inputs.table
    h = t.cell_size_m
    for d, fp in enumerate(inputs.drawpoints.cells):
        for i, j, _ in fp:
            x = t.origin_m[0] + (i - 0.5) * h
            y = t.origin_m[1] + (j - 0.5) * h
            ax.add_patch(
                Rectangle((x, y), h, h, fill=False, lw=1.5, ec=f"C{(d + 3) % 10}")
            )


def write_figures(
    inputs: FlowInputs,
    fields: dict,
    bands: dict,
    out: Path,
    *,
    probes: dict | None = None,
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
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out.mkdir(parents=True, exist_ok=True)
    j, k = section_and_plan(inputs)
    R = bands["cum_tonnes"].shape[0]
    paths = []

    def save(fig, name):
        fig.tight_layout()
        p = out / name
        fig.savefig(p, dpi=110)
        plt.close(fig)
        paths.append(p)

    # drawpoint layout on the drawpoint level
    fig, ax = plt.subplots(figsize=(6, 4.5))
    k0 = int(min(fp[0][2] for fp in inputs.drawpoints.cells))
    _material_plot(
        ax, inputs, np.where(fields["cave"], fields["material"], -1), j, k0, "plan",
        "drawpoint layout and footprints on the material (grey: solid rock)",
    )  # fmt: skip
    _footprint_outlines(ax, inputs)
    for r in inputs.records:
        ax.plot(r.easting_m, r.northing_m, "k^", ms=8)
        ax.annotate(r.name, (r.easting_m, r.northing_m), xytext=(4, 4),
                    textcoords="offset points", fontsize=8)  # fmt: skip
    save(fig, "drawpoint_layout.png")

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    for col, (key, when) in enumerate(
        [("material", "before"), ("material_final", "after")]
    ):
        mat = np.where(fields["cave"], fields[key], -1) if col == 0 else fields[key]
        for row, view in enumerate(("section", "plan")):
            _material_plot(
                axes[row, col], inputs, mat, j, k, view, f"material {when} the draw"
                + ("" if col == 0 or R == 1 else " (replicate 0)"),
            )  # fmt: skip
    save(fig, "material.png")

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for ax, view in zip(axes, ("section", "plan"), strict=True):
        im = _show(ax, inputs, fields["origin_elevation_m"], j, k, view,
                   title="original elevation of the material now here (m)",
                   cmap="viridis")  # fmt: skip
        fig.colorbar(im, ax=ax, shrink=0.8)
    save(fig, "marker_origin.png")

    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    what = "fraction of replicates" if R > 1 else "in zone"
    for row, (key, name) in enumerate(
        [
            ("extraction_zone", "extraction zone (IEZ)"),
            ("movement_zone", "movement zone (IMZ)"),
        ]
    ):
        for col, view in enumerate(("section", "plan")):
            im = _show(
                axes[row, col], inputs, fields[key], j, k, view,
                title=f"{name}: {what}", cmap="magma", vmin=0, vmax=1,
            )  # fmt: skip
            fig.colorbar(im, ax=axes[row, col], shrink=0.8)
    save(fig, "zones.png")

    fig, ax = plt.subplots(figsize=(7, 4.5))
    ct, cd = bands["cum_tonnes"], bands["cum_dilution_pct"]
    qlo, qhi = bands["percentiles"][0], bands["percentiles"][-1]
    for d, name in enumerate(inputs.drawpoints.names):
        x = np.nanmedian(ct[:, :, d], axis=0)
        y = np.nanmedian(cd[:, :, d], axis=0)
        ax.plot(x, y, "-o", ms=3, color=f"C{d % 10}", label=name)
        if R > 1:
            lo = np.nanpercentile(cd[:, :, d], qlo, axis=0)
            hi = np.nanpercentile(cd[:, :, d], qhi, axis=0)
            ax.fill_between(x, lo, hi, color=f"C{d % 10}", alpha=0.2)
    band = f"; bands p{qlo:g}-p{qhi:g} of {R} replicates" if R > 1 else ""
    ax.set_title(f"cumulative dilution per drawpoint{band}", fontsize=9)
    ax.set_xlabel("cumulative tonnes drawn (t)")
    ax.set_ylabel("cumulative dilution (%)")
    ax.legend(fontsize=8)
    save(fig, "dilution.png")

    if "sigma_v_MPa" in fields:
        _stress_figures(inputs, fields, probes, j, k, R, plt, save)
    return paths


def _stress_figures(inputs, fields, probes, j, k, R, plt, save):
    rep = "" if R == 1 else " (replicate 0)"
    fig, axes = plt.subplots(2, 2, figsize=(11, 8))
    s = fields["sigma_v_MPa"]
    ratio = fields["sigma_v_ratio"]
    finite = ratio[np.isfinite(ratio)]
    top = max(2.0, float(np.nanpercentile(finite, 99))) if finite.size else 2.0
    for row, (f, name, unit, kw) in enumerate(
        [
            (s, "vertical stress after the draw", "sigma_v (MPa)",
             {"cmap": "viridis", "vmin": 0.0}),
            (ratio, "sigma_v / pre-draw sigma_v after the draw", "ratio (-)",
             {"cmap": "RdBu_r", "vmin": 0.0, "vmax": top}),
        ]
    ):  # fmt: skip
        for col, view in enumerate(("section", "plan")):
            ax = axes[row, col]
            im = _show(ax, inputs, f, j, k, view, title=name + rep, **kw)
            ax.set_facecolor("lightgrey")
            fig.colorbar(im, ax=ax, shrink=0.8, label=unit)
    save(fig, "stress.png")

    fig, ax = plt.subplots(figsize=(7, 4.5))
    if probes is not None and len(probes["period"]) > 1:
        k0 = min(c[2] for fp in inputs.drawpoints.cells for c in fp)
        z = inputs.table.origin_m[2] + k0 * inputs.table.cell_size_m
        x = np.asarray(probes["mass_drawn_t"], float)
        for n, name in enumerate(probes["names"]):
            ax.plot(x, np.asarray(probes["ratio"])[:, n], "-o", ms=3, label=name)
        ax.axhline(1.0, color="grey", lw=0.8)
        ax.set_xlabel("cumulative tonnes drawn (t)")
        ax.set_ylabel("sigma_v / pre-draw sigma_v (-)")
        ax.set_title(
            "mean vertical stress ratio on the extraction level\n"
            f"(Elevation {z:g} m): drawpoint cells vs the other caved cells{rep}",
            fontsize=9,
        )
        ax.legend(fontsize=8)
    else:
        ax.set_axis_off()
        ax.text(0.5, 0.5, "one stress reading only", ha="center")
    save(fig, "stress_extraction_level.png")
