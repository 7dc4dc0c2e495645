"""What a ``[cave]`` run writes: how the cave grew, period by period.

``cave_report.csv`` (cave back, top of the broken column and air gap per period
and drawpoint, with the air-blast warning), ``figures/cave_back.png`` and
``figures/air_gap.png``, ``fields/cave.nc`` and ``fields/cave_pNNN.vti`` (per
period), the 3D fields added to ``fields/blocks.*`` (:func:`cave_fields`) and the
``cave`` section of ``summary.json`` (:func:`cave_summary`, the parcel balance of
every replicate). Format: ``docs/cave.md``, ``docs/cli.md``.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np

from .. import io
from ..flow import _cave as C
from ._figures import section_and_plan

__all__ = ["CAVE_REPORT", "cave_fields", "write_cave_outputs", "cave_summary"]

CAVE_REPORT = "cave_report.csv"


def _elev0(inputs) -> float:
    """Elevation of the grid's bottom face (m)."""
    return inputs.table.origin_m[2] - inputs.table.cell_size_m / 2


def cave_fields(result) -> dict[str, np.ndarray]:
    """3D fields added to ``fields/blocks.*``: ``caved_period`` (int: the period
    index before whose draw the block caved, 0 the start, -1 never) and
    ``cave_final`` (the cave after the last period)."""
    cp = result.cave["caved_period"].astype(np.int32)
    return {"caved_period": cp, "cave_final": cp >= 0}


def _period_fields(result, p: int) -> dict[str, np.ndarray]:
    """3D fields of period ``p``: ``caved`` (cells caved during it), ``air_gap_m``
    (the column's air gap on the cells between the broken column and the cave back,
    replicate mean; NaN elsewhere)."""
    inp = result.inputs
    nx, ny, nz = inp.block_model.shape
    h = inp.table.cell_size_m
    cp = result.cave["caved_period"]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: open columns
        back = np.nanmean(result.cave["cave_back_m"][:, p], axis=0)
        muck = np.nanmean(result.cave["muck_top_m"][:, p], axis=0)
        gap = np.nanmean(result.cave["air_gap_m"][:, p], axis=0)
    zc = (np.arange(nz) + 0.5) * h
    inside = (zc[None, None, :] > muck[..., None]) & (
        zc[None, None, :] < back[..., None]
    )
    return {
        "caved": (cp >= 0) & (cp <= p),
        "air_gap_m": np.where(inside, gap[..., None], np.nan),
    }


def write_cave_outputs(result, stage: Path, figures: bool, fields: bool) -> list[Path]:
    """``cave_report.csv``, the cave figures and the per-period fields (see the
    module docstring). Returns the files written."""
    inp = result.inputs
    cv = result.cave
    files = []
    R, P = cv["air_gap_m"].shape[:2]
    z0 = _elev0(inp)
    dps = inp.drawpoints
    mean_fp, max_fp = C.drawpoint_air_gap(cv["air_gap_m"], dps)  # (R, P, D)
    back_fp, _ = C.drawpoint_air_gap(cv["cave_back_m"], dps)
    muck_fp, _ = C.drawpoint_air_gap(cv["muck_top_m"], dps)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: open columns
        cols = {
            "period": np.repeat(np.asarray(inp.periods), len(dps)),
            "drawpoint": np.tile(np.asarray(dps.names), P),
            "cave_back_elevation_m": (z0 + np.nanmean(back_fp, axis=0)).reshape(-1),
            "muck_top_elevation_m": (z0 + np.nanmean(muck_fp, axis=0)).reshape(-1),
            "air_gap_mean_m": np.nanmean(mean_fp, axis=0).reshape(-1),
            "air_gap_max_m": np.nanmax(max_fp, axis=0).reshape(-1),
        }
    warn = cols["air_gap_max_m"] > inp.cave.warning_m
    cols["air_blast_warning"] = np.where(warn, "yes", "no")
    files.append(io.write_csv(stage / CAVE_REPORT, cols))
    if figures:
        files += _figures(result, stage / "figures")
    if fields:
        (stage / "fields").mkdir(exist_ok=True)
        per = {}
        for p in range(P):
            f = _period_fields(result, p)
            lab = _label(inp.periods[p])
            per.update({f"{k}_p{lab}": v for k, v in f.items()})
            try:
                files.append(
                    io.write_vti(
                        stage / "fields" / f"cave_p{lab}.vti",
                        f,
                        origin_m=inp.table.origin_m,
                        cell_size_m=inp.table.cell_size_m,
                    )
                )
            except ImportError:
                pass  # write_outputs notes the missing VTK writer for blocks.vti
        files.append(
            io.write_netcdf(
                stage / "fields" / "cave.nc",
                per,
                origin_m=inp.table.origin_m,
                cell_size_m=inp.table.cell_size_m,
                units={k: "m" for k in per if k.startswith("air_gap_m")},
                attributes={"title": f"{inp.scenario.name}: cave per period"},
            )
        )
    return files


def _label(p: str) -> str:
    s = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in str(p))
    return s.zfill(3) if s.isdigit() else s


def _figures(result, folder: Path) -> list[Path]:
    import matplotlib  # matplotlib: only when drawing

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._plot_style import coordinate_ticks, legend_outside

    inp = result.inputs
    cv = result.cave
    folder.mkdir(exist_ok=True)
    t = inp.table
    h, z0 = t.cell_size_m, _elev0(inp)
    nx, ny, _ = inp.block_model.shape
    j, _ = section_and_plan(inp)
    P = cv["air_gap_m"].shape[1]
    xe = t.origin_m[0] - h / 2 + np.arange(nx + 1) * h
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        back = np.nanmean(cv["cave_back_m"], axis=0)  # (P, nx, ny)
        muck = np.nanmean(cv["muck_top_m"], axis=0)
        gap = np.nanmean(cv["air_gap_m"], axis=0)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    init = cv["initial_cave_back_m"][:, j]
    ax.stairs(z0 + init, xe, baseline=None, color="k", ls=":", label="cave back, start")
    for p in range(P):
        c = plt.cm.viridis(p / max(P - 1, 1))
        ax.stairs(
            z0 + back[p, :, j],
            xe,
            baseline=None,
            color=c,
            lw=2,
            label=f"end of period {inp.periods[p]}",
        )
        ax.stairs(z0 + muck[p, :, j], xe, baseline=None, color=c, lw=1, ls="--")
    y = t.origin_m[1] + j * h
    from matplotlib.lines import Line2D

    ax.add_line(Line2D([], [], color="0.3", lw=2, label="cave back (solid)"))
    ax.add_line(Line2D([], [], color="0.3", lw=1, ls="--",
                       label="top of the broken rock (dashed)"))  # fmt: skip
    R = cv["cave_back_m"].shape[0]
    ax.set_title(
        f"{inp.scenario.name}\ncave back and top of the broken rock at the end of "
        f"each period; section at Northing {y:g} m"
        + ("" if R == 1 else f"; mean of {R} replicates"),
        fontsize=9,
    )
    ax.set_xlabel("Easting (m)")
    ax.set_ylabel("Elevation (m)")
    ax.set_ylim(z0, z0 + inp.block_model.shape[2] * h)
    coordinate_ticks(ax)
    legend_outside(ax, fontsize=7)
    out.append(folder / "cave_back.png")
    fig.savefig(out[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    show = list(range(P)) if P <= 6 else list(np.linspace(0, P - 1, 6).astype(int))
    fig, axes = plt.subplots(
        1,
        len(show),
        figsize=(3.4 * len(show), 3.2),
        squeeze=False,
        gridspec_kw={"wspace": 0.3},  # room between the panels' Easting labels
    )
    ext = [xe[0], xe[-1], t.origin_m[1] - h / 2, t.origin_m[1] - h / 2 + ny * h]
    vmax = max(float(np.nanmax(gap)) if np.isfinite(gap).any() else 0.0, h)
    warn = inp.cave.warning_m
    for a, p in zip(axes[0], show, strict=True):
        im = a.imshow(
            gap[p].T, origin="lower", extent=ext, vmin=0, vmax=vmax, cmap="magma_r"
        )
        if np.nanmax(np.nan_to_num(gap[p], nan=0.0)) > warn:
            a.contour(
                np.where(np.isfinite(gap[p]), gap[p], 0.0).T,
                levels=[warn],
                colors="c",
                extent=ext,
                origin="lower",
            )
        a.set_title(f"end of period {inp.periods[p]}", fontsize=9)
        a.set_xlabel("Easting (m)")
        coordinate_ticks(a, n=3)  # narrow panels side by side: labels never touch
        if a is not axes[0][0]:
            a.tick_params(labelleft=False)
    axes[0][0].set_ylabel("Northing (m)")
    fig.colorbar(im, ax=axes[0].tolist(), label="air gap (m)")
    fig.suptitle(
        f"{inp.scenario.name}\nair gap between the broken rock and the cave back "
        f"at the end of each period (mean of replicates; cyan line: the "
        f"{warn:g} m warning; white: no cave back)",
        fontsize=9,
    )
    out.append(folder / "air_gap.png")
    fig.savefig(out[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)
    return out


def cave_summary(result) -> dict:
    """The ``cave`` section of ``summary.json``."""
    inp = result.inputs
    cv = result.cave
    cs = inp.cave.scenario
    mean_fp, max_fp = C.drawpoint_air_gap(cv["air_gap_m"], inp.drawpoints)
    with np.errstate(invalid="ignore"):
        worst = np.nanmax(np.where(np.isfinite(max_fp), max_fp, -np.inf), axis=(0, 2))
    warn = [
        str(inp.periods[p])
        for p in range(len(inp.periods))
        if worst[p] > inp.cave.warning_m
    ]
    bal = cv["balance"]
    return {
        "swell": cs.swell,
        "repose_deg": cs.repose_deg,
        "propagation": None
        if cs.propagation_limit_m is None
        else {
            "limit_m": cs.propagation_limit_m,
            "rate_m_per_period": cs.propagation_rate_m,
        },
        "air_gap_warning_m": inp.cave.warning_m,
        "periods_with_warning": warn,
        "max_air_gap_m": [None if not np.isfinite(w) else float(w) for w in worst],
        "caved_cells_per_period": np.asarray(cv["caved_cells"]).mean(axis=0).tolist(),
        "rilled_parcels_per_period": np.asarray(cv["rilled"]).mean(axis=0).tolist(),
        "rill_settled": bool(np.all(cv["rill_settled"])),
        "parcels_conserved": all(b["ok"] for b in bal),
        "parcel_balance_replicate_0": bal[0],
    }
