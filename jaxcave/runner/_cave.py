"""Scenario runs with a cave that grows between periods (the ``[cave]`` table).

Parses ``[cave]`` (:func:`parse_cave`), reads the cave shapes per period
(:func:`build_cave`), runs :func:`jaxcave.flow.simulate_cave` (or its ensemble) and
writes what a planner needs to see the cave grow: ``cave_report.csv`` (cave back,
top of the broken column and air gap per period and drawbell, with the air-blast
warning), ``figures/cave_back.png`` and ``figures/air_gap.png``,
``fields/cave.nc`` and ``fields/cave_pNNN.vti`` (per period) and the ``cave``
section of ``summary.json`` (parcel balance of every replicate). Format:
``docs/cave.md``, ``docs/cli.md``.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Any

import jax
import numpy as np

from .. import flow, io
from ..flow import _cave as C
from ._scenario import ScenarioError, _Reader

__all__ = [
    "CaveScenario",
    "CaveInputs",
    "parse_cave",
    "build_cave",
    "simulate_cave_scenario",
    "cave_fields",
    "write_cave_outputs",
    "cave_summary",
]

CAVE_REPORT = "cave_report.csv"

_KEYS = frozenset(
    {
        "shapes",
        "surfaces",
        "dxf_layers",
        "missing_uncaved",
        "swell",
        "repose_deg",
        "rill_radius",
        "propagation_limit_m",
        "propagation_rate_m",
        "air_gap_warning_m",
    }
)


@dataclasses.dataclass(frozen=True)
class CaveScenario:
    """The validated ``[cave]`` table (paths absolute).

    Attributes:
        shapes: one cave-shape file per period from the first (surface CSV or DXF),
            or None.
        surfaces: one CSV of cave-back surfaces with a period column, or None.
        dxf_layers: layers of the DXF shapes (None: all).
        missing_uncaved: plan cells a surface leaves out are not caved (default:
            an error).
        swell, repose_deg, rill_radius, propagation_limit_m, propagation_rate_m:
            :class:`jaxcave.flow.CaveSpec`.
        air_gap_warning_m: air gap above which the report warns (air blast risk).
    """

    shapes: tuple[Path, ...] | None
    surfaces: Path | None
    dxf_layers: tuple[str, ...] | None
    missing_uncaved: bool
    swell: float
    repose_deg: float | None
    rill_radius: int
    propagation_limit_m: float | None
    propagation_rate_m: float | None
    air_gap_warning_m: float

    def files(self) -> dict[str, Path]:
        out = {}
        for i, p in enumerate(self.shapes or ()):
            out[f"cave_shape_{i + 1}"] = p
        if self.surfaces is not None:
            out["cave_surfaces"] = self.surfaces
        return out


@dataclasses.dataclass(frozen=True, eq=False)
class CaveInputs:
    """What a cave run needs: the spec, the shapes per schedule period (None where a
    period has no shape of its own) and the warning height (m)."""

    scenario: CaveScenario
    spec: C.CaveSpec
    shapes: tuple[np.ndarray | None, ...]
    warning_m: float


def parse_cave(path: Path, raw: Any) -> CaveScenario | None:
    """Validate a ``[cave]`` table (None: the cave is the static mask). Raises
    :class:`ScenarioError` (one line) for an unknown key or a bad value."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ScenarioError(path, "expected a table ([cave])", field="cave", value=raw)
    r = _Reader(path, {"cave": raw})
    for key in raw:
        if key not in _KEYS:
            raise r.error(
                f"cave.{key}",
                f"unknown key (expected one of {', '.join(sorted(_KEYS))})",
            )
    shapes = raw.get("shapes")
    if shapes is not None:
        if isinstance(shapes, str):
            shapes = [shapes]
        if not isinstance(shapes, list) or not shapes:
            raise r.error("cave.shapes", "expected a list of file names", shapes)
        files = []
        for i, s in enumerate(shapes):
            if not isinstance(s, str) or not s.strip():
                raise r.error("cave.shapes", f"entry {i + 1}: expected a file name", s)
            files.append(_file(r, s))
        shapes = tuple(files)
    surfaces = r.file("cave", "surfaces", required=False)
    if shapes is not None and surfaces is not None:
        raise r.error(
            "cave.surfaces", "give either cave.shapes or cave.surfaces, not both"
        )
    layers = r.strings("cave", "dxf_layers", None)
    if layers is not None and not any(
        p.suffix.lower() == ".dxf" for p in (shapes or ())
    ):
        raise r.error("cave.dxf_layers", "needs DXF files in cave.shapes", list(layers))
    swell = r.number("cave", "swell", 1.12)
    if swell < 1:
        raise r.error(
            "cave.swell", "expected a factor >= 1 (broken over in-situ volume)", swell
        )
    repose = r.number("cave", "repose_deg", None)
    if repose is not None and not 0 < repose < 90:
        raise r.error(
            "cave.repose_deg", "expected an angle in degrees in (0, 90)", repose
        )
    limit = r.number("cave", "propagation_limit_m", None, lo=0.0)
    rate = r.number("cave", "propagation_rate_m", None, gt=0.0)
    if (limit is None) != (rate is None):
        given = "propagation_limit_m" if limit is not None else "propagation_rate_m"
        other = "propagation_rate_m" if limit is not None else "propagation_limit_m"
        raise r.error(
            f"cave.{other}", f"needed with cave.{given} (the propagation rule)"
        )
    if shapes is None and surfaces is None and limit is None:
        raise r.error(
            "cave",
            "expected cave.shapes, cave.surfaces or the propagation rule "
            "(propagation_limit_m and propagation_rate_m)",
        )
    return CaveScenario(
        shapes=shapes,
        surfaces=surfaces,
        dxf_layers=layers,
        missing_uncaved=r.boolean("cave", "missing_uncaved", False),
        swell=swell,
        repose_deg=repose,
        rill_radius=r.integer("cave", "rill_radius", 4, lo=1, hi=64),
        propagation_limit_m=limit,
        propagation_rate_m=rate,
        air_gap_warning_m=r.number("cave", "air_gap_warning_m", 10.0, lo=0.0),
    )


def _file(r: _Reader, v: str) -> Path:
    p = Path(v).expanduser()
    p = p if p.is_absolute() else r.path.parent / p
    if not p.is_file():
        what = "a directory, expected a file" if p.is_dir() else "file not found"
        raise r.error("cave.shapes", f"{what} ({p})", v)
    return p.resolve()


def build_cave(scenario, table, cave, periods) -> tuple[np.ndarray, CaveInputs]:
    """Read the cave shapes of ``scenario.cave`` for the schedule's ``periods``.

    Returns ``(initial cave mask, CaveInputs)``: the initial mask is the inputs'
    cave (``inputs.cave_surface`` / ``cave_dxf``) joined with the first period's
    shape, or that shape alone.
    """
    cs = scenario.cave
    missing = -np.inf if cs.missing_uncaved else None
    P = len(periods)
    shapes: list[np.ndarray | None] = [None] * P
    if cs.shapes is not None:
        if len(cs.shapes) > P:
            raise ScenarioError(
                scenario.path,
                f"{len(cs.shapes)} cave shapes for {P} schedule periods; expected at "
                "most one per period",
                field="cave.shapes",
            )
        layers = None if cs.dxf_layers is None else list(cs.dxf_layers)
        masks = io.read_cave_shapes(cs.shapes, table, layers=layers, missing=missing)
        for p, m in enumerate(masks):
            shapes[p] = m
    if cs.surfaces is not None:
        for p, m in io.read_cave_surface_periods_csv(
            cs.surfaces, table, periods, missing=missing
        ).items():
            shapes[p] = m
    first = shapes[0]
    if cave is None and first is None:
        if cs.propagation_limit_m is None:
            raise ScenarioError(
                scenario.path,
                "the cave at the start is unknown: give inputs.cave_surface or "
                "inputs.cave_dxf, or a cave shape for the first period",
                field="cave",
            )
    init = cave if first is None else (first if cave is None else (cave | first))
    spec = C.CaveSpec(
        swell=cs.swell,
        repose_deg=cs.repose_deg,
        propagation_limit_m=cs.propagation_limit_m,
        propagation_rate_m=cs.propagation_rate_m or 0.0,
        rill_radius=cs.rill_radius,
    )
    return init, CaveInputs(cs, spec, tuple(shapes), cs.air_gap_warning_m)


def _shape_stack(ci: CaveInputs, nxyz) -> np.ndarray | None:
    """Shapes as the ``(S, nx, ny, nz)`` stack of simulate_cave: a period without a
    shape of its own repeats the one before (a no-op: caved cells never heal)."""
    last = max((p for p, m in enumerate(ci.shapes) if m is not None), default=None)
    if last is None:
        return None
    out, cur = [], np.zeros(nxyz, bool)
    for p in range(last + 1):
        if ci.shapes[p] is not None:
            cur = cur | ci.shapes[p]
        out.append(cur)
    return np.stack(out)


def simulate_cave_scenario(inputs, R, seed, key, progress, t0, backend="jax"):
    """The flow-only run with ``[cave]``: the same keys as the static-cave run."""
    from ._run import RunResult

    ci = inputs.cave
    args = (inputs.block_model, inputs.drawpoints, inputs.schedule, inputs.params)
    shapes = _shape_stack(ci, inputs.block_model.shape)
    try:
        if R == 1:
            run = C.simulate_cave(
                *args,
                ci.spec,
                key=key,
                shapes=shapes,
                progress=progress,
                backend=backend,
            )
            run = jax.tree.map(lambda x: x[None], run)
            initial = jax.tree.map(lambda x: x[0], run.initial)
        else:
            run = C.simulate_cave_ensemble(
                *args,
                ci.spec,
                keys=jax.random.split(key, R),
                shapes=shapes,
                progress=progress,
                backend=backend,
            )
            initial = run.initial
    except ValueError as e:
        raise ScenarioError(inputs.scenario.path, str(e), field="cave") from None
    jax.block_until_ready(run.history)
    balance = [
        C.parcel_balance(
            flow.replicate(run.state, r),
            jax.tree.map(lambda x, r=r: x[r], run.cave),
        )
        for r in range(R)
    ]
    ch = run.cave_history
    cave = {
        "cave_back_m": np.asarray(ch.cave_back_m),  # (R, P, nx, ny)
        "muck_top_m": np.asarray(ch.muck_top_m),
        "air_gap_m": np.asarray(ch.air_gap_m),
        "caved_cells": np.asarray(ch.caved_cells),  # (R, P)
        "fallen": np.asarray(ch.fallen),
        "rilled": np.asarray(ch.rilled),
        "rill_settled": np.asarray(ch.rill_settled),
        "initial_cave_back_m": np.asarray(initial.cave_back_m),
        "caved_period": np.asarray(run.cave.caved_period[0]).reshape(
            inputs.block_model.shape
        ),
        "balance": balance,
    }
    return RunResult(
        inputs,
        R,
        seed,
        run.state,
        run.history,
        time.perf_counter() - t0,
        cave=cave,
        backend=backend,
    )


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
    import warnings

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
    import warnings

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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.ticker import MaxNLocator

    from ._figures import section_and_plan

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
    import warnings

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
            label=f"cave back, {inp.periods[p]}",
        )
        ax.stairs(z0 + muck[p, :, j], xe, baseline=None, color=c, lw=1, ls="--")
    y = t.origin_m[1] + j * h
    ax.set_title(
        f"{inp.scenario.name}: cave back (solid) and top of the broken column "
        f"(dashed) per period\nsection at Northing {y:g} m; replicate mean",
        fontsize=9,
    )
    ax.set_xlabel("Easting (m)")
    ax.set_ylabel("Elevation (m)")
    ax.set_ylim(z0, z0 + inp.block_model.shape[2] * h)
    ax.legend(fontsize=7, loc="best")
    out.append(folder / "cave_back.png")
    fig.savefig(out[-1], dpi=110, bbox_inches="tight")
    plt.close(fig)

    show = list(range(P)) if P <= 6 else list(np.linspace(0, P - 1, 6).astype(int))
    fig, axes = plt.subplots(
        1, len(show), figsize=(3.2 * len(show), 3.2), squeeze=False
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
        a.set_title(f"period {inp.periods[p]}", fontsize=9)
        a.set_xlabel("Easting (m)")
        a.xaxis.set_major_locator(MaxNLocator(4))
    axes[0][0].set_ylabel("Northing (m)")
    fig.colorbar(im, ax=axes[0].tolist(), label="air gap (m)")
    fig.suptitle(
        f"{inp.scenario.name}: air gap per period (replicate mean; cyan: "
        f"warning at {warn:g} m; blank: no cave back)",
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
