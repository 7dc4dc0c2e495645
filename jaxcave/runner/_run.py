"""Run a scenario and write its outputs, all or nothing.

Outputs follow the one output contract of :class:`jaxcave._fs.OutputFolder`: the
target is locked for the whole run and vetted before the simulation, everything is
written into a hidden sibling ``.NAME.partial-XXXX`` and renamed to ``NAME`` when
complete (the manifest ``.jaxcave-manifest.json`` last). An existing folder is
replaced only when it is empty or holds exactly the files an earlier jaxcave run
recorded in its manifest; anything else is refused, or moved aside with ``force``.
A file jaxcave did not write is never deleted.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import platform
import sys
import time
from importlib import metadata
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import flow
from .._fs import OutputError, OutputFolder
from ..io import write_csv, write_netcdf, write_vti
from ._checkpoint import Checkpoint, check_flow_states
from ._inputs import FlowInputs, build_inputs
from ._report import (
    CSV_FLOATS,
    drawpoint_summary,
    ensemble_report_columns,
    field_metadata,
    grade_fields,
    input_notes,
    report_columns,
)
from ._scenario import Scenario, ScenarioError, load_scenario

__all__ = [
    "RunResult",
    "simulate_scenario",
    "run_fields",
    "write_outputs",
    "run",
    "coupling_note",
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
SEED_MAX = 2**63 - 1  # jax.random.key takes a signed 64-bit integer


def _count(v, name: str, lo: int, hi: int | None = None) -> int:
    """An integer option in ``[lo, hi]`` (bools and floats refused)."""
    if isinstance(v, bool) or not isinstance(v, int | np.integer):
        raise ValueError(f"{name}: expected an integer, got {v!r}")
    v = int(v)
    if v < lo or (hi is not None and v > hi):
        rng = f">= {lo}" if hi is None else f"in [{lo}, {hi}]"
        raise ValueError(f"{name}: expected an integer {rng}, got {v}")
    return v


@dataclasses.dataclass(frozen=True, eq=False)
class RunResult:
    """A finished simulation.

    Attributes:
        inputs: the inputs.
        replicates: number of replicates R.
        seed: the integer seed; replicate ``r`` of an ensemble used
            ``jax.random.split(jax.random.key(seed), R)[r]``, a single run
            ``jax.random.key(seed)`` itself.
        states: final :class:`jaxcave.flow.FlowState`, batched (leading axis R).
        history: :class:`jaxcave.flow.PeriodRecord`, batched ``(R, P, ...)``.
        seconds: wall time of the simulation (compilation included).
        frag_report: coupled runs with fragmentation: the BCCM report of
            :func:`jaxcave.coupled.simulate_coupled` per replicate and period,
            arrays ``(R, P, D)`` (``d10_m``, ``d50_m``, ``d80_m``, ``tonnes``,
            ``stress_time_MPa_day``, ``d50_cell_m``); else None.
        coupled_timings: coupled runs: wall seconds in flow, stress and
            fragmentation summed over replicates (which run concurrently, so
            the sum can exceed ``seconds``); else None.
        stress: coupled runs with stress, replicate 0: ``sigma_v0_Pa`` (the
            static field before the draw) and ``sigma_v_Pa`` (after the last
            period), (nx, ny, nz) with NaN where there is no parcel; and the
            extraction-level probes ``probes`` (``names``, ``period``,
            ``mass_drawn_t``, ``ratio`` (T, n)); else None.
        backend: the flow kernel that ran (``"jax"``, ``"native"``, ``"auto"``).
    """

    inputs: FlowInputs
    replicates: int
    seed: int
    states: flow.FlowState
    history: flow.PeriodRecord
    seconds: float
    frag_report: dict | None = None
    coupled_timings: dict | None = None
    stress: dict | None = None
    backend: str = "jax"
    cave: dict | None = None  # [cave] runs: jaxcave.runner._cave outputs


def simulate_scenario(
    inputs: FlowInputs,
    *,
    replicates: int | None = None,
    seed: int | None = None,
    progress: bool | None = None,
    workers: int | None = None,
    checkpoint: Checkpoint | None = None,
    resume: bool = False,
    backend: str | None = None,
) -> RunResult:
    """Simulate the scenario's schedule (``jaxcave.flow.simulate`` or, for several
    replicates, ``simulate_ensemble``; with a ``[coupling]`` table
    ``jaxcave.coupled.simulate_coupled_ensemble``, with the same keys).

    Args:
        inputs: from :func:`build_inputs`.
        replicates: override the scenario's ``run.replicates`` (>= 1).
        seed: override the scenario's ``run.seed`` (>= 0).
        progress: tqdm bar over periods (default: on for terminals).
        workers: coupled runs: replicates run at once in host threads (default:
            the CPU cores); flow-only ensembles are sharded over devices instead.
        checkpoint: flow-only runs: simulate ``checkpoint.every`` periods at a
            time and save the states after each chunk (:mod:`._checkpoint`).
        resume: continue from ``checkpoint``'s saved states (bit for bit the
            uninterrupted run).
        backend: the flow kernel (``"jax"``, ``"native"``, ``"auto"``); default
            the scenario's ``[flow] backend``.
    """
    sc = inputs.scenario
    backend = sc.backend if backend is None else backend
    R = sc.replicates if replicates is None else _count(replicates, "replicates", 1)
    seed = sc.seed if seed is None else _count(seed, "seed", 0, SEED_MAX)
    key = jax.random.key(seed)
    t0 = time.perf_counter()
    if inputs.cave is not None:
        if checkpoint is not None:
            raise ScenarioError(sc.path, "checkpoints do not cover [cave] runs yet")
        from ._cave import simulate_cave_scenario

        return simulate_cave_scenario(inputs, R, seed, key, progress, t0, backend)
    args = (inputs.block_model, inputs.drawpoints, inputs.schedule, inputs.params)
    if resume and checkpoint is None:
        raise ValueError("resume: needs a checkpoint")
    if inputs.coupling is not None:
        res = _simulate_coupled(
            inputs, args, R, seed, key, progress, t0, workers, checkpoint, resume,
            backend,
        )  # fmt: skip
        return dataclasses.replace(res, backend=backend)
    if checkpoint is not None:
        st, h = _simulate_in_chunks(args, R, key, progress, checkpoint, resume, backend)
        jax.block_until_ready(h)
        return RunResult(
            inputs, R, seed, st, h, time.perf_counter() - t0, backend=backend
        )
    if R == 1:
        st, h = flow.simulate(*args, key=key, progress=progress, backend=backend)
        st, h = jax.tree.map(lambda x: x[None], (st, h))
    else:
        st, h = flow.simulate_ensemble(
            *args, keys=jax.random.split(key, R), progress=progress, backend=backend
        )
    jax.block_until_ready(h)
    return RunResult(inputs, R, seed, st, h, time.perf_counter() - t0, backend=backend)


def _simulate_in_chunks(
    args, R, key, progress, ckpt: Checkpoint, resume: bool, backend: str = "jax"
):
    """The flow-only run, ``ckpt.every`` periods at a time, saved after each."""
    bm, dps, sched, params = args
    P = sched.shape[0]
    keys = key[None] if R == 1 else jax.random.split(key, R)
    st0 = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    states = jax.tree.map(lambda x: jnp.broadcast_to(x, (R, *x.shape)), st0)
    dt = st0.parcel_density.dtype
    _, rec = eqx.filter_eval_shape(
        flow.run_period, st0, jnp.asarray(sched[0], dt), params, key=keys[0]
    )

    done = 0
    history = jax.tree.map(lambda s: np.zeros((R, 0, *s.shape), s.dtype), rec)
    if resume:
        if not ckpt.exists():
            raise ScenarioError(
                ckpt.dir, "--resume: no checkpoint of this output folder to resume"
            )
        (states, history), done = ckpt.load(
            (states, history),
            validate=lambda t, d: check_flow_states(t[0], t[1], st0, d),
        )
        states = jax.tree.map(jnp.asarray, states)
    while done < P:
        stop = min(P, done + ckpt.every)
        part = sched[done:stop]
        if R == 1:
            one = jax.tree.map(lambda x: x[0], states)
            st, h = flow.simulate(
                bm, dps, part, params, key=key, state=one, progress=progress,
                backend=backend,
            )  # fmt: skip
            st, h = jax.tree.map(lambda x: x[None], (st, h))
        else:
            st, h = flow.simulate_ensemble(
                bm, dps, part, params, keys=keys, states=states, progress=progress,
                backend=backend,
            )  # fmt: skip
        states = st
        history = jax.tree.map(
            lambda a, b: np.concatenate([np.asarray(a), np.asarray(b)], axis=1),
            history,
            h,
        )
        done = stop
        ckpt.save((states, history), done)
    return states, jax.tree.map(jnp.asarray, history)


def _coupled_in_chunks(inputs, args, kw, ckpt: Checkpoint, resume: bool) -> list:
    """The coupled run, ``ckpt.every`` periods at a time, saved after each chunk
    (every replicate's :class:`jaxcave.coupled.CoupledResult` so far)."""
    from ..coupled import simulate_coupled, simulate_coupled_ensemble

    c = inputs.coupling
    bm, dps, sched, params = args
    P = sched.shape[0]
    days = np.broadcast_to(np.asarray(c.period_days, float), (P,))
    if c.stress is not None and c.fragmentation is not None:
        if ckpt.every % c.stress.interval:
            raise ScenarioError(
                inputs.scenario.path,
                f"--checkpoint-every {ckpt.every}: expected a multiple of the stress "
                f"interval ({c.stress.interval} periods), so that each chunk ends on "
                "a stress reading",
                field="coupling.stress.interval",
            )
    big = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    R = kw["keys"].shape[0]
    done, runs = 0, None
    if resume:
        if not ckpt.exists():
            raise ScenarioError(
                ckpt.dir, "--resume: no checkpoint of this output folder to resume"
            )
        # the structure of a result: one period without draw (shapes aside, every
        # run of this scenario has it)
        template = simulate_coupled(
            bm, dps, np.zeros_like(sched[:1]), params, key=kw["keys"][0],
            stress=c.stress, fragmentation=c.fragmentation, probes=kw["probes"],
            period_days=days[:1], state=big, progress=False,
        )  # fmt: skip
        fixed = c.fragmentation is None  # only fragmentation changes parcels

        def check(runs, d):
            for r in runs:
                st = jax.tree.map(lambda x: np.asarray(x)[None], r.state)
                h = jax.tree.map(lambda x: np.asarray(x)[None], r.history)
                check_flow_states(st, h, big, d, parcels_fixed=fixed)

        runs, done = ckpt.load([template] * R, validate=check)
    while done < P:
        stop = min(P, done + ckpt.every)
        runs = simulate_coupled_ensemble(
            bm,
            dps,
            sched[done:stop],
            params,
            period_days=days[done:stop],
            resume=runs,
            **(kw if runs is not None else dict(kw, state=big)),
        )
        done = stop
        ckpt.save(runs, done)
    return runs


def _simulate_coupled(
    inputs, args, R, seed, key, progress, t0, workers=None, ckpt=None, resume=False,
    backend="jax",
) -> RunResult:  # fmt: skip
    from ..coupled import simulate_coupled_ensemble

    c = inputs.coupling
    keys = key[None] if R == 1 else jax.random.split(key, R)
    probes = () if c.stress is None else extraction_probes(inputs)
    kw = dict(
        keys=keys,
        stress=c.stress,
        fragmentation=c.fragmentation,
        progress=progress,
        probes=probes,
        workers=workers,
        backend=backend,
    )
    # replicates run concurrently on the CPU cores (results identical to
    # sequential runs: each depends on its key only)
    if ckpt is None:
        runs = simulate_coupled_ensemble(*args, period_days=c.period_days, **kw)
    else:
        runs = _coupled_in_chunks(inputs, args, kw, ckpt, resume)
    st, h = jax.tree.map(lambda *x: jnp.stack(x), *[(r.state, r.history) for r in runs])
    jax.block_until_ready(h)
    frag = None
    if c.fragmentation is not None:
        # frag_report is stacked over periods already: (P, D) per entry
        frag = {
            k: np.stack([np.asarray(r.frag_report[k]) for r in runs])
            for k in runs[0].frag_report
            if k != "fractions"
        }
        if inputs.draw_control is not None:  # hang-up ratios need the largest class
            from ._draw_control import largest_fragments

            frag["d_max_m"] = largest_fragments(runs, c.fragmentation)
    timings = {
        k: float(sum(r.timings[k] for r in runs)) for k in ("flow", "stress",
                                                             "fragmentation")
    }  # fmt: skip
    stress = None
    if c.stress is not None:
        stress = _stress_fields(inputs, runs[0].state, keys[0])
        ps = runs[0].probes
        stress["probes"] = {
            "names": list(ps.names),
            "period": np.asarray(ps.period),
            "mass_drawn_t": np.asarray(ps.mass_drawn_t),
            "ratio": np.asarray(ps.ratio),
        }
    return RunResult(
        inputs, R, seed, st, h, time.perf_counter() - t0, frag, timings, stress
    )


def extraction_probes(inputs: FlowInputs) -> tuple:
    """Load-cell probes on the extraction level (the lowest drawpoint level): the
    drawpoint cells (``drawpoints``) and the other caved cells of that level
    (``other_caved``, absent when there are none; in a mine these cells are
    the pillars' places, in the model they are broken rock)."""
    from ..coupled import LoadCellProbe

    k0 = min(c[2] for fp in inputs.drawpoints.cells for c in fp)
    dp = sorted({(i, j) for fp in inputs.drawpoints.cells for i, j, k in fp if k == k0})
    gran = np.asarray(inputs.block_model.granular)[:, :, k0]
    pil = [(int(i), int(j)) for i, j in np.argwhere(gran) if (i, j) not in set(dp)]
    probes = [LoadCellProbe("drawpoints", dp, level=k0)]
    if pil:
        probes.append(LoadCellProbe("other_caved", pil, level=k0))
    return tuple(probes)


@eqx.filter_jit
def _sigma_v(state, coupling, eps):
    from ..coupled import coupled_stress, stress_grid

    grid, h = stress_grid(state, coupling.window, coupling.E_min.values.dtype)
    res = coupled_stress(grid, h, coupling, key=None, eps=eps, save_field=True)
    parcel = flow.cell_markers(state) >= 0
    return jnp.where(parcel, res.stress_Pa, jnp.nan)


def _stress_fields(inputs: FlowInputs, final: flow.FlowState, key) -> dict:
    """sigma_v before the draw and after it (one replicate), the same s field as
    the coupled run (:func:`jaxcave.coupled.stress_key_for`): two fields, not one
    per reading, so a mine grid costs two arrays."""
    from ..coupled import s_field_normals, stress_key_for

    c = inputs.coupling.stress
    bm = inputs.block_model
    eps = s_field_normals(stress_key_for(key), bm.shape, c.E_min.values.dtype)
    st0 = flow.init_state(bm, inputs.drawpoints, log_capacity=1)
    return {
        "sigma_v0_Pa": np.asarray(_sigma_v(st0, c, eps)),
        "sigma_v_Pa": np.asarray(_sigma_v(final, c, eps)),
    }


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


def coupling_note(scenario: Scenario | None = None) -> str:
    """What a scenario's ``[coupling]`` table does: the run is driven by
    ``jaxcave.coupled.simulate_coupled`` with the parts it switches on."""
    parts = []
    spec = None if scenario is None else scenario.coupled
    if spec is not None:
        if spec.stress is not None:
            parts.append("CA stress during draw")
        if spec.fragmentation is not None:
            parts.append("fragmentation during flow with the BCCM size report")
        what = " and ".join(parts) or "no stress or fragmentation (flow only)"
    else:
        what = "stress and fragmentation as configured"
    return f"[coupling] coupled run (jaxcave.coupled.simulate_coupled): {what}"


def _sha256(path: Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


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
    cols = report_columns(inp, result.history, replicate_column=R > 1, frag=frag)
    if R == 1:
        with folder.writing(REPORT) as p:
            files.append(write_csv(p, cols))
    else:
        with folder.writing(REPLICATE_REPORT) as p:
            files.append(write_csv(p, cols))
        ens = ensemble_report_columns(inp, result.history, sc.percentiles, frag=frag)
        with folder.writing(REPORT) as p:
            files.append(write_csv(p, ens))
    if inp.draw_control is not None:
        from ._draw_control import draw_control_note, write_draw_control

        with folder.writing("draw_control_report.csv"):
            files += write_draw_control(result, stage)
        notes.append(draw_control_note(inp))
    summ = drawpoint_summary(inp, result.states, result.history, sc.percentiles)
    with folder.writing(DRAWPOINT_SUMMARY) as p:
        files.append(write_csv(p, summ.columns))
    fields = run_fields(result) if (sc.figures or sc.fields) else None
    if result.cave is not None and fields is not None:
        from ._cave import cave_fields

        fields.update(cave_fields(result))
    if sc.figures:
        from ._figures import write_figures

        P, D = inp.schedule.shape
        bands = {
            k: np.asarray(cols[k], float).reshape(R, P, D)
            for k in ("cum_tonnes", "cum_dilution_pct")
        }
        bands["percentiles"] = sc.percentiles
        probes = None if result.stress is None else result.stress["probes"]
        with folder.writing("figures") as p:
            files += write_figures(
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
        from ._cave import write_cave_outputs

        with folder.writing("cave_report.csv"):
            files += write_cave_outputs(result, stage, sc.figures, sc.fields)
    if sc.coupling is not None:
        notes.append(coupling_note(sc))
    notes += input_notes(inp)
    timing = dict(timings or {})
    timing["simulate_s"] = result.seconds
    if result.coupled_timings is not None:
        timing["coupled_s"] = result.coupled_timings
    timing["write_s"] = time.perf_counter() - t0
    summary = {
        "jaxcave_run": True,
        "complete": True,
        "scenario": sc.name,
        "command": sys.argv,
        "inputs": {
            role: {"path": str(p), "sha256": _sha256(p)}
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
        "parameters": {"n": sc.n, "m": sc.m, "threshold": sc.threshold},
        "backend": result.backend,
        "block_model_read": None if inp.sparse is None else inp.sparse.counts,
        "drawpoint_summary": summ.definition,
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
        from ._cave import cave_summary

        summary["cave"] = cave_summary(result)
    with folder.writing(SUMMARY) as p:
        p.write_text(json.dumps(summary, indent=2) + "\n")
    return folder.commit()


def _refuse_inputs_inside(sc: Scenario, out: Path) -> None:
    """An output folder that holds the scenario's own inputs is never replaced
    (nor moved aside), whatever ``force`` says."""
    t = Path(out).absolute().resolve()
    for role, p in sc.input_files().items():
        q = Path(p).resolve()
        if q == t or t in q.parents:
            raise OutputError(
                out,
                f"--out holds the scenario's input {role} ({q.name}); choose "
                "another output folder",
            )


def run(
    scenario: str | Path | Scenario,
    out: str | Path,
    *,
    replicates: int | None = None,
    seed: int | None = None,
    progress: bool | None = None,
    workers: int | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    force: bool = False,
    backend: str | None = None,
) -> Path:
    """Load, check, simulate and write a scenario: the ``jaxcave run`` command.

    Every input is read and checked, and the output folder locked, vetted and
    staged (:class:`jaxcave._fs.OutputFolder`), before the simulation starts. With
    ``checkpoint_every`` (periods), the run saves its states to
    ``.OUT.checkpoint/`` after every chunk; ``resume`` continues from there (bit
    for bit the uninterrupted run). The checkpoint is removed once the outputs
    are complete. ``force`` moves an output folder that is not an unchanged
    earlier jaxcave output aside instead of refusing it. Returns the output
    folder.
    """
    t0 = time.perf_counter()
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    inputs = build_inputs(sc)
    _refuse_inputs_inside(sc, Path(out))
    R = sc.replicates if replicates is None else _count(replicates, "replicates", 1)
    seed = sc.seed if seed is None else _count(seed, "seed", 0, SEED_MAX)
    with OutputFolder(out, force=force) as folder:
        t_read = time.perf_counter() - t0
        ckpt = None
        if checkpoint_every is not None or resume:
            identity = {
                "inputs": {r: _sha256(p) for r, p in sc.input_files().items()},
                "seed": seed,
                "replicates": R,
                "periods": len(inputs.periods),
                # another kernel draws other cells: a resume must use the same one
                "backend": sc.backend if backend is None else backend,
            }
            every = (
                len(inputs.periods) if checkpoint_every is None else checkpoint_every
            )
            ckpt = Checkpoint(out, every, identity)
        result = simulate_scenario(
            inputs,
            replicates=R,
            seed=seed,
            progress=progress,
            workers=workers,
            checkpoint=ckpt,
            resume=resume,
            backend=backend,
        )
        path = write_outputs(result, out, timings={"read_s": t_read}, folder=folder)
        if ckpt is not None:
            ckpt.remove()  # the outputs are complete
    return path
