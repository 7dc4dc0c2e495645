"""Drivers: simulate a schedule, replicate ensembles, checkpoint and resume."""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ..parallel._sharding import (
    REPLICATE_AXIS,
    _global_batch,
    pad_batch,
    replicate_mesh,
)
from ._checkpoint import load_checkpoint, save_checkpoint
from ._kernel import PeriodRecord, run_period
from ._model import BlockModel, Drawpoints, FlowParams, make_schedule
from ._native import resolve_backend
from ._state import (
    _RANK,
    SHARED_FIELDS,
    FlowState,
    batch_states,
    init_state,
    replicate_axes,
)

__all__ = [
    "simulate",
    "simulate_ensemble",
    "simulate_scan",
    "log_capacity_for",
    "save_checkpoint",
    "load_checkpoint",
]

_run_period_jit = eqx.filter_jit(run_period)
_KEPT = (*SHARED_FIELDS, "dp_cells")  # never donated: they may be the caller's arrays


def _vmapped(states, tonnes, params, keys, backend):
    # shared parcel tables (no replicate axis) enter every replicate as one copy
    axes = replicate_axes(states)
    return jax.vmap(
        lambda s, k: run_period(s, tonnes, params, key=k, backend=backend),
        in_axes=(axes, 0),
        out_axes=(axes, 0),
    )(states, keys)


@eqx.filter_jit
def _run_period_vmap(states, tonnes, params, keys, backend="jax"):
    return _vmapped(states, tonnes, params, keys, backend)


def _split(state):
    """(donatable, kept) parts of a state or batch of states: the buffers a period
    rewrites, and the parcel tables and drawpoint cells it only reads."""
    spec = dataclasses.replace(state, **{n: n not in _KEPT for n in _RANK})
    return eqx.partition(state, spec)


@functools.partial(eqx.filter_jit, donate="all-except-first")
def _period_donated(keep, mine):
    # ``mine`` (donated) holds only our own buffers, so the native kernel updates
    # the grid in place instead of copying it; the outputs rebuild the same split.
    kept, tonnes, params, key, backend, batched = keep
    state = eqx.combine(mine, kept)
    if batched:
        new, rec = _vmapped(state, tonnes, params, key, backend)
    else:
        new, rec = run_period(state, tonnes, params, key=key, backend=backend)
    return _split(new)[0], rec


def _step_donated(state, tonnes, params, key, backend, batched=False):
    mine, kept = _split(state)
    mine, rec = _period_donated((kept, tonnes, params, key, backend, batched), mine)
    return eqx.combine(mine, kept), rec


def log_capacity_for(
    block_model: BlockModel, schedule: np.ndarray, draw_count: str = "nearest"
) -> int:
    """An upper bound on the cells a schedule can extract (size of the origin log).

    With draws rounded to the nearest cell (``draw_count="nearest"``), a
    drawpoint draws at most ``floor(total / t_min + 1/2)`` cells, ``t_min`` the
    lightest cell. With the Bernoulli count (``"bernoulli"``) a period may owe up
    to one cell more than its tonnes, and a drawpoint's carry is at least minus
    half a cell, so it draws at most ``(total + (1.5 P + 1) t_max) / t_min``
    cells over P periods. No schedule extracts more cells than the block
    model's granular cells (each cell leaves once), so the log never exceeds the
    cave whatever the tonnes.
    """
    gran = np.asarray(block_model.granular)
    n_gran = int(gran.sum())
    t = np.asarray(block_model.cell_tonnes)[gran]
    t_min = float(t.min())
    sched = np.asarray(schedule, float)
    with np.errstate(over="ignore"):
        if draw_count == "bernoulli":
            extra = (1.5 * sched.shape[0] + 1.0) * float(t.max())
            per_dp = np.floor((sched.sum(axis=0) + extra) / t_min) + 1
        elif draw_count == "nearest":
            per_dp = np.floor(sched.sum(axis=0) / t_min + 0.5) + 1
        else:
            raise ValueError(
                f"draw_count={draw_count!r}: expected 'nearest' or 'bernoulli'"
            )
    return int(min(float(per_dp.sum()), n_gran)) + 1


def _fit_log(
    state: FlowState, block_model: BlockModel, sched, batched: bool, draw_count
):
    """A state whose extraction log can hold ``sched`` on top of what it logged:
    grown (entries -1) when it was built for a shorter schedule."""
    done = int(np.max(np.asarray(state.log_count)))
    need = min(
        done + log_capacity_for(block_model, sched, draw_count),
        int(np.asarray(block_model.granular).sum()) + 1,
    )
    L = state.geometry.log_capacity
    if need <= L:
        return state
    pad = [(0, 0)] * batched + [(0, need - L)]
    grow = {
        f: jnp.pad(getattr(state, f), pad, constant_values=-1)
        for f in ("log_marker", "log_drawpoint", "log_period")
    }
    geo = dataclasses.replace(state.geometry, log_capacity=need)
    return dataclasses.replace(state, geometry=geo, **grow)


def _stack(records: list[PeriodRecord]) -> PeriodRecord:
    return jax.tree.map(lambda *xs: jnp.stack(xs), *records)


def simulate(
    block_model: BlockModel,
    drawpoints: Drawpoints,
    schedule,
    params: FlowParams,
    *,
    key: jax.Array,
    state: FlowState | None = None,
    progress: bool | None = None,
    backend: str = "jax",
) -> tuple[FlowState, PeriodRecord]:
    """Run a draw schedule through the void-diffusion automaton (Paper 5, Eq. 4).

    Args:
        block_model: the block model.
        drawpoints: the drawpoints.
        schedule: tonnes per period and drawpoint (array ``(P, D)`` or mapping
            ``name -> tonnes per period``, see :func:`make_schedule`).
        params: :class:`FlowParams` (n, m, threshold).
        key: a ``jax.random`` key; period ``p`` uses ``fold_in(key, p)``.
        state: resume from this state (e.g. a loaded checkpoint); the schedule is
            then the remaining periods. Default: a fresh state. A state whose
            extraction log is too short for the remaining schedule gets a longer
            one (same contents).
        progress: show a tqdm bar over periods (default: tqdm's own choice, on
            for terminals).
        backend: ``"jax"`` (reference, default), ``"native"`` (compiled sequential
            CPU kernel) or ``"auto"``; see :func:`run_period`.

    Returns:
        ``(final_state, history)``, history a :class:`PeriodRecord` stacked over
        periods (leading axis P).
    """
    sched = make_schedule(drawpoints, schedule)
    backend = resolve_backend(backend)
    fresh = state is None
    if fresh:
        cap = log_capacity_for(block_model, sched, params.draw_count)
        state = init_state(block_model, drawpoints, log_capacity=cap)
    else:  # the caller's state is left intact: its own buffers are copied once,
        # so every period runs the one donated step (one compilation, not two)
        state = _own_copy(_fit_log(state, block_model, sched, False, params.draw_count))
    dt = state.parcel_density.dtype
    records = []
    bar = tqdm(
        range(sched.shape[0]),
        desc="flow periods",
        disable=None if progress is None else not progress,
    )
    for p in bar:
        t = jnp.asarray(sched[p], dt)
        state, rec = _step_donated(state, t, params, key, backend)
        records.append(rec)
    return state, _stack(records)


def _own_copy(state: FlowState) -> FlowState:
    """``state`` with fresh copies of the buffers a donated step consumes (the
    parts :func:`_split` gives it), so a caller's arrays are never donated."""
    mine, kept = _split(state)
    return eqx.combine(jax.tree.map(jnp.copy, mine), kept)


def simulate_ensemble(
    block_model: BlockModel,
    drawpoints: Drawpoints,
    schedule,
    params: FlowParams,
    *,
    keys: jax.Array,
    states: FlowState | None = None,
    progress: bool | None = None,
    backend: str = "jax",
    mesh=None,
) -> tuple[FlowState, PeriodRecord]:
    """Replicates of :func:`simulate`, one per key, vmapped in one compiled call per
    period, sharded over devices.

    Args:
        block_model, drawpoints, schedule, params: as :func:`simulate`.
        keys: ``(R,)`` keys, replicate ``r`` uses ``keys[r]`` exactly as
            ``simulate(..., key=keys[r])``.
        states: resume from these batched states (leading axis R, e.g. the
            states of an earlier call); the schedule is then the remaining
            periods. Default: R fresh states.
        progress: tqdm bar over periods.
        backend: ``"jax"`` (default): the replicate axis is sharded over the
            devices of ``mesh`` (a 1-D mesh with axis ``"replicate"``, see
            :func:`jaxcave.parallel.replicate_mesh`; default ``None``: every
            device of the job, across hosts after ``jax.distributed.initialize()``).
            States and keys are laid out with ``NamedSharding(mesh,
            PartitionSpec("replicate"))`` (R padded to a multiple of the device
            count by repeating the first keys; the padding is dropped) and each
            device runs ``vmap`` of the period on its own replicates
            (``jax.shard_map``, no communication). With one device this is the
            plain vmapped call. ``"native"``: the replicates of a period run in one
            custom call on a thread pool (one thread per CPU core,
            ``$JAXCAVE_FLOW_THREADS`` caps it).

    Returns:
        The batched final states and histories (leading axis R; sharded over the
        mesh when it has several devices). The parcel tables every replicate shares
        (material, density, d50, attributes) are kept as one copy, without the
        replicate axis; ``flow.replicate(states, r)`` is replicate ``r`` and
        ``flow.replicate_axes(states)`` the ``vmap`` axes of the batch. Integer
        results (cell moves, markers, the extraction log) are identical to the
        unsharded run; floats agree to a few ulp (XLA may vectorise a batch
        differently per device).
    """
    sched = make_schedule(drawpoints, schedule)
    backend = resolve_backend(backend)
    R = keys.shape[0]
    if R < 1:
        raise ValueError(f"keys: expected at least one replicate, got {keys.shape}")
    step, keys, R_pad = _ensemble_step(backend, mesh, keys)
    own = states is None  # our own buffers may be donated to the next period
    if own:
        cap = log_capacity_for(block_model, sched, params.draw_count)
        st0 = init_state(block_model, drawpoints, log_capacity=cap)
        # the parcel tables stay one copy, shared by every replicate
        states = batch_states(st0, R_pad)
    else:
        axes = replicate_axes(states)
        lead = {getattr(states, n).shape[0] for n in _RANK if getattr(axes, n) == 0}
        if lead != {R}:
            raise ValueError(
                f"states: expected a leading replicate axis of {R} (one per key), "
                f"got {sorted(lead)}"
            )
        states = _fit_log(states, block_model, sched, True, params.draw_count)
        if R_pad != R:  # padded like the keys: repeating the first replicates
            states = _map_batched(lambda x: pad_batch(x, R_pad)[0], states)
    if step is not _run_period_vmap:
        states = step.place(states)
    elif not own:  # the caller's states: copied once, then every period donates
        states = _own_copy(states)
    dt = states.parcel_density.dtype
    records = []
    for p in tqdm(
        range(sched.shape[0]),
        desc="flow periods",
        disable=None if progress is None else not progress,
    ):
        t = jnp.asarray(sched[p], dt)
        if step is _run_period_vmap:
            states, rec = _step_donated(states, t, params, keys, backend, True)
        else:
            states, rec = step(states, t, params, keys, backend)
        records.append(rec)
    history = jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *records)
    if R_pad != R:
        states = _map_batched(lambda x: x[:R], states)
        history = jax.tree.map(lambda x: x[:R], history)
    return states, history


def _map_batched(f, states: FlowState) -> FlowState:
    """``f`` applied to the fields of a batch of states that have a replicate axis."""
    axes = replicate_axes(states)
    return dataclasses.replace(
        states,
        **{n: f(getattr(states, n)) for n in _RANK if getattr(axes, n) == 0},
    )


class _ShardedPeriod:
    """``_run_period_vmap`` with the replicate axis split over a device mesh."""

    def __init__(self, mesh):
        from jax.sharding import NamedSharding, PartitionSpec

        spec = PartitionSpec(REPLICATE_AXIS)
        self.sharding = NamedSharding(mesh, spec)

        self._replicated = NamedSharding(mesh, PartitionSpec())

        @eqx.filter_jit
        def step(states, tonnes, params, keys, backend="jax"):
            arrays, static = eqx.partition(params, eqx.is_array)
            axes = replicate_axes(states)
            sspec = dataclasses.replace(
                states,
                **{
                    n: (spec if getattr(axes, n) == 0 else PartitionSpec())
                    for n in _RANK
                },
            )

            def body(st, t, arr, k):
                prm = eqx.combine(arr, static)
                return _vmapped(st, t, prm, k, backend)

            return jax.shard_map(
                body,
                mesh=mesh,
                in_specs=(sspec, PartitionSpec(), PartitionSpec(), spec),
                out_specs=(sspec, spec),
                check_vma=False,
            )(states, tonnes, arrays, keys)

        self._step = step

    def place(self, states: FlowState) -> FlowState:
        """Batched fields split over the mesh, shared tables replicated."""
        axes = replicate_axes(states)
        return dataclasses.replace(
            states,
            **{
                n: (
                    _global_batch(getattr(states, n), self.sharding)
                    if getattr(axes, n) == 0
                    else jax.device_put(getattr(states, n), self._replicated)
                )
                for n in _RANK
            },
        )

    def __call__(self, states, tonnes, params, keys, backend):
        return self._step(states, tonnes, params, keys, backend)


@functools.lru_cache(maxsize=8)
def _sharded_period(mesh) -> _ShardedPeriod:
    # one compiled step per mesh, reused by later ensembles of the same shapes
    return _ShardedPeriod(mesh)


def _ensemble_step(backend, mesh, keys):
    """The per-period call, the (padded, placed) keys and the padded count."""
    if backend != "jax":
        return _run_period_vmap, keys, keys.shape[0]
    m = replicate_mesh() if mesh is None else mesh
    if m.axis_names != (REPLICATE_AXIS,):
        raise ValueError(
            f"mesh: expected one axis named {REPLICATE_AXIS!r}, got {m.axis_names}"
        )
    n_dev = m.devices.size
    if n_dev == 1:
        return _run_period_vmap, keys, keys.shape[0]
    keys, pad = pad_batch(keys, n_dev)
    step = _sharded_period(m)
    return step, _global_batch(keys, step.sharding), keys.shape[0]


def simulate_scan(
    state: FlowState,
    schedule: jax.Array,
    params: FlowParams,
    *,
    key: jax.Array,
    backend: str = "jax",
) -> tuple[FlowState, PeriodRecord]:
    """Pure ``lax.scan`` over periods (no progress bar): jit, vmap or nest it.

    Args:
        state: initial state (from :func:`init_state`).
        schedule: tonnes ``(P, D)``, already validated (:func:`make_schedule`).
        params: rule parameters.
        key: random key.
        backend: see :func:`run_period`.
    """

    def body(st, t):
        return run_period(st, t, params, key=key, backend=backend)

    return jax.lax.scan(body, state, schedule)
