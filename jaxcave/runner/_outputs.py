"""Write a run's outputs into an output folder, all or nothing.

:func:`write_outputs` writes every file of a finished simulation
(:class:`jaxcave.runner.RunResult`): the drawpoint report(s) and per-drawpoint
summary (:mod:`._report`), the figures (:mod:`._figures`), the 3D fields
(:func:`run_fields`, netCDF and VTK), the ``[draw_control]`` and ``[cave]``
reports (:mod:`._draw_control_report`, :mod:`._cave_report`) and
``summary.json``.

Outputs follow the one output contract of :class:`jaxcave._fs.OutputFolder`: the
target is locked for the whole run and vetted before the simulation, everything is
written into a hidden sibling ``.NAME.partial-XXXX`` and renamed to ``NAME`` when
complete (the manifest ``.jaxcave-manifest.json`` last). An existing folder is
replaced only when it is empty or holds exactly the files an earlier jaxcave run
recorded in its manifest; anything else is refused, or moved aside with ``force``.
A file jaxcave did not write is never deleted.
"""

from __future__ import annotations

import json
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import flow
from .._fs import OutputFolder
from ..io import write_csv, write_netcdf, write_vti
from . import _figures
from ._cave_report import CAVE_REPORT, cave_fields, cave_summary, write_cave_outputs
from ._coupling_spec import coupling_note
from ._draw_control import draw_control_note
from ._draw_control_report import REPORT as DRAW_CONTROL_REPORT, write_draw_control
from ._grade_tonnage import GRADE_TONNAGE, grade_tonnage_columns
from ._recovery import footprint_json
from ._report import (
    CSV_FLOATS,
    drawpoint_summary,
    ensemble_report_columns,
    field_metadata,
    grade_fields,
    input_notes,
    report_columns,
)
from ._simulate import RunResult

__all__ = [
    "REPORT",
    "REPLICATE_REPORT",
    "DRAWPOINT_SUMMARY",
    "SUMMARY",
    "run_fields",
    "write_outputs",
]

REPORT = "drawpoint_report.csv"
# units of the 3D fields of run_fields (netCDF attributes; "1": a fraction)
FIELD_UNITS = {
    "d50_m": "m",
    "d50_final_m": "m",
    "origin_elevation_m": "m",
    "extraction_zone": "1",
    "movement_zone": "1",
    "sigma_v_MPa": "MPa",
    "sigma_v_ratio": "1",
}
REPLICATE_REPORT = "drawpoint_report_replicates.csv"
DRAWPOINT_SUMMARY = "drawpoint_summary.csv"
SUMMARY = "summary.json"


def run_fields(result: RunResult) -> dict[str, np.ndarray]:
    """3D fields ``(nx, ny, nz)`` at the blocks' original positions or now.

    ``material``, ``d50_m``, ``cave``: the block model; ``material_final``,
    ``d50_final_m``, ``origin_elevation_m``: what is in each cell after the draw
    (replicate 0; -1 / NaN where the cell is empty, air or solid); and
    ``extraction_zone``, ``movement_zone``: the fraction of replicates in which the
    block was extracted / moved (0 or 1 for a single run). Coupled runs with
    stress add ``sigma_v_MPa`` (vertical stress after the draw, replicate 0, NaN
    where there is no parcel) and ``sigma_v_ratio`` (that over the static
    pre-draw sigma_v of the same cell; NaN where either is undefined or the
    pre-draw stress is 0).
    """
    inp, st = result.inputs, result.states
    bm = inp.block_model
    st0 = flow.replicate(st, 0)
    cm = np.asarray(flow.cell_markers(st0))
    full = cm >= 0
    safe = np.where(full, cm, 0)
    nz = bm.shape[2]
    z0, h = inp.table.origin_m[2], inp.table.cell_size_m
    axes = (flow.replicate_axes(st),)  # the shared parcel tables have no replicate axis
    iez = jax.vmap(flow.extraction_zone, in_axes=axes)(st)
    imz = jax.vmap(flow.movement_zone, in_axes=axes)(st)
    out = {
        "material": np.asarray(bm.material),
        "d50_m": np.asarray(bm.d50),
        "cave": np.asarray(bm.cave),
        "material_final": np.where(
            full, np.asarray(st0.parcel_material)[safe], -1
        ).astype(np.int32),
        "d50_final_m": np.where(full, np.asarray(st0.parcel_d50)[safe], np.nan),
        "origin_elevation_m": np.where(full, z0 + (safe % nz) * h, np.nan),
        "extraction_zone": np.asarray(jnp.mean(iez.astype(jnp.float32), axis=0)),
        "movement_zone": np.asarray(jnp.mean(imz.astype(jnp.float32), axis=0)),
    }
    if result.stress is not None:
        s0 = np.asarray(result.stress["sigma_v0_Pa"], float)
        s1 = np.asarray(result.stress["sigma_v_Pa"], float)
        ok = np.isfinite(s0) & np.isfinite(s1) & (s0 > 0)
        out["sigma_v_MPa"] = s1 / 1e6
        out["sigma_v_ratio"] = np.where(ok, s1 / np.where(ok, s0, 1.0), np.nan)
    return out


def _versions() -> dict[str, str]:
    out = {"python": platform.python_version()}
    for pkg in (
        "jaxcave", "jax", "jaxlib", "equinox", "numpy", "scipy", "matplotlib",
        "pyevtk", "ezdxf",
    ):  # fmt: skip
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            out[pkg] = None
    return out


def write_outputs(
    result: RunResult,
    out: str | Path,
    *,
    timings: dict | None = None,
    force: bool = False,
    folder: OutputFolder | None = None,
) -> Path:
    """Write the report(s), figures, fields and summary into ``out`` atomically.

    Args:
        result: the simulation (:func:`simulate_scenario`).
        out: the output folder: absent, empty or an unchanged earlier jaxcave
            output (else :class:`jaxcave._fs.OutputError`, unless ``force`` moves
            it aside to ``OUT.replaced-TIMESTAMP``).
        timings: extra timings for ``summary.json`` (s).
        force: see ``out``.
        folder: an :class:`jaxcave._fs.OutputFolder` already open on ``out``
            (:func:`run` opens it before the simulation).

    Returns:
        The output folder. Files: ``drawpoint_report.csv`` (ensemble: means and
        percentiles, plus ``drawpoint_report_replicates.csv``), ``figures/*.png``,
        ``fields/blocks.nc`` (netCDF), ``fields/blocks.vti`` (VTK),
        ``summary.json`` and the manifest ``.jaxcave-manifest.json`` (last).
    """
    if folder is None:
        with OutputFolder(out, force=force) as f:
            return write_outputs(result, out, timings=timings, folder=f)
    inp, sc = result.inputs, result.inputs.scenario
    t0 = time.perf_counter()
    stage = folder.stage
    notes = []
    files = []
    R = result.replicates
    frag = result.frag_report
    summ = drawpoint_summary(
        inp,
        result.states,
        result.history,
        sc.percentiles,
        caved_period=None if result.cave is None else result.cave["caved_periods"],
    )
    rec = summ.recovery
    cols = report_columns(
        inp, result.history, replicate_column=R > 1, frag=frag, recovery=rec
    )
    if R == 1:
        with folder.writing(REPORT) as p:
            files.append(write_csv(p, cols))
    else:
        with folder.writing(REPLICATE_REPORT) as p:
            files.append(write_csv(p, cols))
        ens = ensemble_report_columns(
            inp, result.history, sc.percentiles, frag=frag, recovery=rec
        )
        with folder.writing(REPORT) as p:
            files.append(write_csv(p, ens))
    if inp.draw_control is not None:
        with folder.writing(DRAW_CONTROL_REPORT):
            files += write_draw_control(result, stage)
        notes.append(draw_control_note(inp))
    with folder.writing(DRAWPOINT_SUMMARY) as p:
        files.append(write_csv(p, summ.columns))
    if inp.grade_names:
        try:
            gt = grade_tonnage_columns(inp, result.states, sc.percentiles)
        except ValueError as e:  # an extraction log too short for the draw
            notes.append(f"{GRADE_TONNAGE} not written: {e}")
        else:
            with folder.writing(GRADE_TONNAGE) as p:
                files.append(write_csv(p, gt))
    fields = run_fields(result) if (sc.figures or sc.fields) else None
    if result.cave is not None and fields is not None:
        fields.update(cave_fields(result))
    if sc.figures:
        P, D = inp.schedule.shape
        bands = {
            k: np.asarray(cols[k], float).reshape(R, P, D)
            for k in ("cum_tonnes", "cum_dilution_pct")
        }
        bands["percentiles"] = sc.percentiles
        probes = None if result.stress is None else result.stress["probes"]
        with folder.writing("figures") as p:
            files += _figures.write_figures(
                inp, fields, bands, p, probes=probes, summary=summ,
                history=result.history, states=result.states,
            )  # fmt: skip
    if sc.fields:
        with folder.writing("fields") as p:
            p.mkdir()
        fields = {**fields, **grade_fields(inp)}  # the grades as read
        with folder.writing("fields/blocks.nc") as p:
            files.append(
                write_netcdf(
                    p,
                    fields,
                    origin_m=inp.table.origin_m,
                    cell_size_m=inp.table.cell_size_m,
                    units={k: u for k, u in FIELD_UNITS.items() if k in fields},
                    variables=field_metadata(inp),
                    attributes={
                        "title": sc.name,
                        "source": f"jaxcave {_versions()['jaxcave']}",
                    },
                )
            )
        try:
            with folder.writing("fields/blocks.vti") as p:
                files.append(
                    write_vti(
                        p,
                        fields,
                        origin_m=inp.table.origin_m,
                        cell_size_m=inp.table.cell_size_m,
                    )
                )
        except ImportError as e:
            notes.append(f"3D fields not written: {e}")
    if result.cave is not None:
        with folder.writing(CAVE_REPORT):
            files += write_cave_outputs(result, stage, sc.figures, sc.fields)
    if sc.coupling is not None:
        notes.append(coupling_note(sc))
    notes += input_notes(inp)
    timing = dict(timings or {})
    timing["simulate_s"] = result.seconds
    if result.coupled_timings is not None:
        timing["coupled_s"] = result.coupled_timings
    timing["write_s"] = time.perf_counter() - t0
    sha = sc.input_sha256()
    summary = {
        "jaxcave_run": True,
        "complete": True,
        "scenario": sc.name,
        "command": sys.argv,
        "inputs": {
            role: {"path": str(p), "sha256": sha[role]}
            for role, p in sc.input_files().items()
        },
        "grid": {
            "shape": list(inp.block_model.shape),
            "cell_size_m": inp.table.cell_size_m,
            "origin_m": list(inp.table.origin_m),
        },
        "materials": list(inp.material_labels),
        "diluent": list(sc.diluent),
        "grades": list(inp.grade_names),
        "drawpoints": list(inp.drawpoints.names),
        "footprints": {
            "footprint_m": None if sc.footprint_m is None else list(sc.footprint_m),
            "drawbells": sc.drawbells,
            "cells": {
                name: [list(c) for c in fp]
                for name, fp in zip(
                    inp.drawpoints.names, inp.drawpoints.cells, strict=True
                )
            },
        },
        "periods": list(inp.periods),
        "parameters": {
            "n": sc.n,
            "m": sc.m,
            "threshold": sc.threshold,
            "order": sc.order,
        },  # fmt: skip
        "backend": result.backend,
        "block_model_read": None if inp.sparse is None else inp.sparse.counts,
        "drawpoint_summary": summ.definition,
        "recovery": footprint_json(rec, inp.periods, sc.percentiles),
        "csv_floats": CSV_FLOATS,
        "replicates": R,
        "seed": result.seed,
        "key": f"jax.random.key({result.seed})"
        + ("" if R == 1 else f", split into {R}"),
        "percentiles": list(sc.percentiles),
        "coupling": (sc.coupling if inp.coupling is None else inp.coupling.parameters),
        "totals_t": {
            "scheduled": float(inp.schedule.sum()),
            "drawn_mean": float(
                np.asarray(result.history.tonnes).sum(axis=(1, 2)).mean()
            ),
        },
        "files": sorted(str(p.relative_to(stage)) for p in files),
        "notes": notes,
        "versions": _versions(),
        "device": str(jax.devices()[0]),
        # replicates are sharded over these (flow-only ensembles)
        "n_devices": jax.device_count(),
        "x64": bool(jax.config.jax_enable_x64),
        "timings_s": timing,
    }
    if result.cave is not None:
        summary["cave"] = cave_summary(result)
    with folder.writing(SUMMARY) as p:
        p.write_text(json.dumps(summary, indent=2) + "\n")
    return folder.commit()
