"""Simulate a scenario: the flow, coupled and cave drivers of a run.

:func:`simulate_scenario` takes the inputs (:func:`jaxcave.runner.build_inputs`)
and returns a :class:`RunResult`; it writes nothing but checkpoints
(:mod:`._checkpoint`). The drivers: :func:`jaxcave.flow.simulate` or
``simulate_ensemble`` (flow only), :func:`jaxcave.coupled.simulate_coupled_ensemble`
(a ``[coupling]`` table; stress probes on the extraction level and the sigma_v
fields before and after the draw), :func:`jaxcave.flow.simulate_cave` (a
``[cave]`` table). With a checkpoint, flow and coupled runs go ``every`` periods
at a time through one chunk loop and one checkpoint layout.
"""

from __future__ import annotations

import dataclasses
import time

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .. import flow, planning
from ..flow import _cave as C
from ._cave import shape_stack
from ._checkpoint import Checkpoint, check_coupled_parts
from ._errors import ScenarioError
from ._inputs import FlowInputs

__all__ = [
    "RunResult",
    "simulate_scenario",
    "extraction_probes",
    "check_count",
    "SEED_MAX",
]

SEED_MAX = 2**63 - 1  # jax.random.key takes a signed 64-bit integer


def check_count(v, name: str, lo: int, hi: int | None = None) -> int:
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
        cave: ``[cave]`` runs: cave back, top of the broken column and air gap
            per replicate and period, cells caved per period and the parcel
            balance of every replicate (:func:`simulate_cave_scenario`); else None.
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
    cave: dict | None = None  # [cave] runs: the cave per period (_cave_report)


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
        checkpoint: flow-only and coupled runs: simulate ``checkpoint.every``
            periods at a time and save the run after each chunk
            (:mod:`._checkpoint`).
        resume: continue from ``checkpoint``'s saved states (bit for bit the
            uninterrupted run).
        backend: the flow kernel (``"jax"``, ``"native"``, ``"auto"``); default
            the scenario's ``[flow] backend``.
    """
    sc = inputs.scenario
    backend = sc.backend if backend is None else backend
    R = (
        sc.replicates
        if replicates is None
        else check_count(replicates, "replicates", 1)
    )
    seed = sc.seed if seed is None else check_count(seed, "seed", 0, SEED_MAX)
    key = jax.random.key(seed)
    t0 = time.perf_counter()
    if resume and checkpoint is None:
        raise ValueError("resume: needs a checkpoint")
    if inputs.cave is not None and inputs.coupling is None:
        return simulate_cave_scenario(
            inputs, R, seed, key, progress, t0, backend, checkpoint, resume
        )
    args = (inputs.block_model, inputs.drawpoints, inputs.schedule, inputs.params)
    if inputs.coupling is not None:
        res = _simulate_coupled(
            inputs, args, R, seed, key, progress, t0, workers, checkpoint, resume,
            backend,
        )  # fmt: skip
        return dataclasses.replace(res, backend=backend)
    if checkpoint is not None:
        st, h = _flow_in_chunks(args, R, key, progress, checkpoint, resume, backend)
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


def _in_chunks(ckpt: Checkpoint, P: int, done: int, carry, step, save):
    """The one chunk loop of checkpointed runs: ``carry = step(carry, start,
    stop)`` for periods ``[start, stop)``, ``ckpt.every`` at a time from ``done``,
    then :meth:`Checkpoint.save_run` of ``save(carry)``."""
    while done < P:
        stop = min(P, done + ckpt.every)
        carry = step(carry, done, stop)
        done = stop
        ckpt.save_run(*save(carry), done)
    return carry


def _flow_in_chunks(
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
        states, history, _, done = ckpt.load_run(st0, (states, history, None))
        states = jax.tree.map(jnp.asarray, states)

    def step(carry, start, stop):
        states, history = carry
        part = sched[start:stop]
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
        history = jax.tree.map(
            lambda a, b: np.concatenate([np.asarray(a), np.asarray(b)], axis=1),
            history,
            h,
        )
        return st, history

    states, history = _in_chunks(
        ckpt, P, done, (states, history), step, lambda c: (*c, None)
    )
    return states, jax.tree.map(jnp.asarray, history)


def _stacked_caves(parts):
    """The cave states of a coupled checkpoint's parts, stacked over replicates."""
    return _stack([p.cave_state for p in parts])


def _stack(trees):
    return jax.tree.map(lambda *x: np.stack([np.asarray(a) for a in x]), *trees)


def _split_runs(runs) -> tuple:
    """Coupled results as checkpoint leaves: the flow states and histories
    stacked over replicates, and the rest of each result."""
    rest = [dataclasses.replace(r, state=None, history=None) for r in runs]
    return _stack([r.state for r in runs]), _stack([r.history for r in runs]), rest


def _join_runs(states, history, rest) -> list:
    """The inverse of :func:`_split_runs`."""
    return [
        dataclasses.replace(
            part,
            state=flow.replicate(states, r),
            history=jax.tree.map(lambda x, r=r: x[r], history),
        )
        for r, part in enumerate(rest)
    ]


def _coupled_in_chunks(
    inputs, args, kw, ckpt: Checkpoint, resume: bool, init=None
) -> list:
    """The coupled run, ``ckpt.every`` periods at a time, saved after each chunk
    (every replicate's :class:`jaxcave.coupled.CoupledResult` so far)."""
    from .. import coupled  # by attribute: tests interrupt simulate_coupled_ensemble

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
    init = init or {}  # the cave runs' initial states
    big = init.get("state")
    if big is None:
        big = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched))
    R = kw["keys"].shape[0]
    done, runs = 0, None
    if resume:
        # the structure of a result: one period without draw (shapes aside, every
        # run of this scenario has it)
        one = coupled.simulate_coupled(
            bm, dps, np.zeros_like(sched[:1]), params, key=kw["keys"][0],
            stress=c.stress, fragmentation=c.fragmentation, probes=kw["probes"],
            period_days=days[:1], progress=False,
            **{k: v for k, v in kw.items() if k.startswith("cave")},
            **(init or dict(state=big)),
        )  # fmt: skip
        template = _split_runs([one] * R)
        interval = None if c.stress is None else c.stress.interval

        def check(parts, d):
            check_coupled_parts(parts, template[2][0], big, d, interval=interval)

        states, history, rest, done = ckpt.load_run(
            big,
            template,
            # only fragmentation changes the parcels' properties
            parcels_fixed=c.fragmentation is None,
            check_coupled=check,
            cave_of=None if not init else _stacked_caves,
        )
        runs = _join_runs(states, history, rest)

    def step(runs, start, stop):
        return coupled.simulate_coupled_ensemble(
            bm,
            dps,
            sched[start:stop],
            params,
            period_days=days[start:stop],
            resume=runs,
            **(kw if runs is not None else dict(kw, **(init or dict(state=big)))),
        )

    return _in_chunks(ckpt, P, done, runs, step, _split_runs)


def _simulate_coupled(
    inputs, args, R, seed, key, progress, t0, workers=None, ckpt=None, resume=False,
    backend="jax",
) -> RunResult:  # fmt: skip
    from .. import coupled  # loaded for coupled runs only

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
    start = {}
    if inputs.cave is not None:  # the cave steps around every period's draw
        ci = inputs.cave
        _, shapes, st0, cv0 = C.prepare_cave(
            *args[:3], ci.spec, shapes=shape_stack(ci, args[0].shape), solid=ci.solid
        )
        kw.update(cave=ci.spec, cave_shapes=shapes)
        start = dict(state=st0, cave_state=cv0)
    # replicates run concurrently on the CPU cores (results identical to
    # sequential runs: each depends on its key only)
    if ckpt is None:
        runs = coupled.simulate_coupled_ensemble(
            *args, period_days=c.period_days, **kw, **start
        )
    else:
        runs = _coupled_in_chunks(inputs, args, kw, ckpt, resume, start)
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
    cave = None
    if inputs.cave is not None:
        cv = jax.tree.map(lambda *x: jnp.stack(x), *[r.cave_state for r in runs])
        ch = jax.tree.map(lambda *x: jnp.stack(x), *[r.cave_history for r in runs])
        st0, cv0 = start["state"], start["cave_state"]
        cave = cave_results(inputs, st, cv, ch, C.record_cave(st0, cv0, 0, 0, 0, True))
    return RunResult(
        inputs, R, seed, st, h, time.perf_counter() - t0, frag, timings, stress,
        cave=cave,
    )  # fmt: skip


def extraction_probes(inputs: FlowInputs) -> tuple:
    """Load-cell probes on the extraction level (the lowest drawpoint level): the
    drawpoint cells (``drawpoints``) and the other caved cells of that level
    (``other_caved``, absent when there are none; in a mine these cells are
    the pillars' places, in the model they are broken rock)."""
    from ..coupled import LoadCellProbe  # loaded for coupled runs only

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


def largest_fragments(runs, fragmentation) -> np.ndarray:
    """``d_max_m`` (R, P, D) of coupled runs with a BCCM report: the largest
    fragment of each drawpoint's reported PSD (:func:`planning.largest_fragment_m`)."""
    sizes = fragmentation.report_model.sizes_mm
    return np.stack(
        [
            np.asarray(planning.largest_fragment_m(r.frag_report["fractions"], sizes))
            for r in runs
        ]
    )


def simulate_cave_scenario(
    inputs, R, seed, key, progress, t0, backend="jax", ckpt=None, resume=False
):
    """The flow-only run with ``[cave]``: the same keys as the static-cave run;
    with a checkpoint, ``ckpt.every`` periods at a time (bit for bit the same)."""
    ci = inputs.cave
    bm, dps, sched, params = (
        inputs.block_model, inputs.drawpoints, inputs.schedule, inputs.params
    )  # fmt: skip
    shapes = shape_stack(ci, bm.shape)
    keys = key[None] if R == 1 else jax.random.split(key, R)
    try:
        _, shapes, st0, cv0 = C.prepare_cave(
            bm, dps, sched, ci.spec, shapes=shapes, solid=ci.solid
        )
    except ValueError as e:
        raise ScenarioError(inputs.scenario.path, str(e), field="cave") from None
    initial = C.record_cave(st0, cv0, 0, 0, 0, True)
    bcast = lambda t: jax.tree.map(  # noqa: E731
        lambda x: jnp.broadcast_to(x, (R, *x.shape)), t
    )

    def step(carry, start, stop):
        states, caves, history, cave_history = carry
        # the chunk's surveyed shapes; past the last survey an empty stack (not
        # None), so every chunk runs the same compiled period step
        part = None if shapes is None else shapes[start:stop]
        kw = dict(shapes=part, solid=ci.solid, progress=progress, backend=backend)
        if R == 1:
            one = jax.tree.map(lambda x: x[0], (states, caves))
            run = C.simulate_cave(
                bm, dps, sched[start:stop], params, ci.spec, key=key, start=one, **kw
            )
            run = jax.tree.map(lambda x: x[None], run)
        else:
            run = C.simulate_cave_ensemble(
                bm, dps, sched[start:stop], params, ci.spec, keys=keys,
                start=(states, caves), **kw,
            )  # fmt: skip
        cat = lambda a, b: jax.tree.map(  # noqa: E731
            lambda u, v: np.concatenate([np.asarray(u), np.asarray(v)], axis=1), a, b
        )
        return (
            run.state,
            run.cave,
            cat(history, run.history),
            cat(cave_history, run.cave_history),
        )

    empty = lambda tree: jax.tree.map(  # noqa: E731
        lambda x: np.zeros((R, 0, *x.shape), x.dtype), tree
    )
    dt = st0.parcel_density.dtype
    _, _, rec, crec = eqx.filter_eval_shape(
        C.cave_period, st0, cv0, None, jnp.asarray(sched[0], dt), params, ci.spec,
        key=key,
    )  # fmt: skip
    carry = (bcast(st0), bcast(cv0), empty(rec), empty(crec))
    try:
        if ckpt is None:
            carry = step(carry, 0, sched.shape[0])
        else:
            done = 0
            if resume:
                s, h, (c, ch), done = ckpt.load_run(
                    st0, (carry[0], carry[2], (carry[1], carry[3])),
                    cave_of=lambda parts: parts[0],
                )  # fmt: skip
                carry = (*jax.tree.map(jnp.asarray, (s, c)), h, ch)
            carry = _in_chunks(
                ckpt, sched.shape[0], done, carry, step,
                lambda c: (c[0], c[2], (c[1], c[3])),
            )  # fmt: skip
    except ValueError as e:
        if isinstance(e, ScenarioError):
            raise
        raise ScenarioError(inputs.scenario.path, str(e), field="cave") from None
    states, caves, history, cave_history = carry
    history = jax.tree.map(jnp.asarray, history)
    jax.block_until_ready(history)
    cave = cave_results(inputs, states, caves, cave_history, initial)
    return RunResult(
        inputs, R, seed, states, history, time.perf_counter() - t0, cave=cave,
        backend=backend,
    )  # fmt: skip


def cave_results(inputs, states, caves, ch, initial) -> dict:
    """``RunResult.cave`` from the final states and cave states (batched over R),
    the cave records ``(R, P, ...)`` and the record of the start (unbatched)."""
    R = np.shape(states.grid)[0]
    balance = [
        C.parcel_balance(
            flow.replicate(states, r), jax.tree.map(lambda x, r=r: x[r], caves)
        )
        for r in range(R)
    ]
    shape = inputs.block_model.shape
    return {
        "cave_back_m": np.asarray(ch.cave_back_m),  # (R, P, nx, ny)
        "muck_top_m": np.asarray(ch.muck_top_m),
        "air_gap_m": np.asarray(ch.air_gap_m),
        "caved_cells": np.asarray(ch.caved_cells),  # (R, P)
        "fallen": np.asarray(ch.fallen),
        "rilled": np.asarray(ch.rilled),
        "rill_settled": np.asarray(ch.rill_settled),
        "initial_cave_back_m": np.asarray(initial.cave_back_m),
        "caved_period": np.asarray(caves.caved_period[0]).reshape(shape),
        # every replicate's (the propagation rule depends on the draw)
        "caved_periods": np.asarray(caves.caved_period).reshape((R, *shape)),
        "balance": balance,
    }
