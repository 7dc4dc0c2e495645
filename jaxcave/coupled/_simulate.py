"""The coupled driver: flow period -> stress (every ``interval``) -> fragmentation.

``simulate_coupled`` runs the same periods as :func:`jaxcave.flow.simulate` (same
jitted :func:`jaxcave.flow.run_period`, same keys: period ``p`` uses
``fold_in(key, p)``), and after each period

1. every ``stress.interval`` periods recomputes the CA vertical stress of the new
   flow state (:func:`jaxcave.coupled.vertical_stress`: voids carry no load, recently
   displaced parcels are moving cells with ``R`` and ``E_min(h)``) and reads the
   load-cell probes;
2. calls the fragmentation hook with the stress at each parcel and the distance it
   travelled in the period (the hook may lower ``parcel_d50``, which the flow rule
   reads in the next period).

With ``stress=None`` and ``fragmentation=None`` nothing but the flow runs, so the
result equals :func:`jaxcave.flow.simulate` exactly. With fragmentation but no
stress model the hook gets the lithostatic overburden of the current state
(:func:`jaxcave.coupled.lithostatic_stress`, no arching: an upper bound).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from tqdm import tqdm

from ..flow import (
    BlockModel,
    Drawpoints,
    FlowParams,
    FlowState,
    PeriodRecord,
    init_state,
    log_capacity_for,
    make_schedule,
    run_period,
)
from ..flow._cave import CaveSpec, cave_after_draw, cave_before_draw
from ._probes import LoadCellProbe, ProbeSeries, probe_stress
from ._stress import (
    StressCoupling,
    coupled_stress,
    lithostatic_stress,
    s_field_normals,
    stress_grid,
)

__all__ = ["CoupledResult", "simulate_coupled", "stress_key_for"]

_run_period_jit = eqx.filter_jit(run_period)
_cave_before_jit = eqx.filter_jit(cave_before_draw)
_cave_after_jit = eqx.filter_jit(cave_after_draw)


def stress_key_for(key: jax.Array) -> jax.Array:
    """The default key of the stress model's s field for a run key.

    ``split(key, 1)[0]`` is a different derivation from the flow's
    ``fold_in(key, p)``, so the stress field does not reuse a flow stream. The same
    key is used at every recomputation: one s realisation per replicate (common
    random numbers over time, so changes in sigma_v come from the flow)."""
    return jax.random.split(key, 1)[0]


@eqx.filter_jit
def _stress_eval(state, coupling, eps, probes, save_field):
    grid, h = stress_grid(state, coupling.window, coupling.E_min.values.dtype)
    res = coupled_stress(grid, h, coupling, key=None, eps=eps, save_field=save_field)
    field = res.stress_Pa if save_field else None
    sums = jnp.stack(
        [res.weight_N, res.base_load_N.sum(), res.retained_N, res.dropped_N]
        + [res.stranded_N]
    )
    return probe_stress(probes, res), field, (grid, h), sums


@eqx.filter_jit
def _frag_step(frag, state, fstate, field, prev_distance, dt_days, record):
    from ._fragmentation import field_at_parcels

    sigma = field_at_parcels(state, field)
    moved = state.parcel_distance - prev_distance
    state, fstate = frag.update(state, fstate, sigma, moved, dt_days)
    return state, fstate, frag.report(state, fstate, record)


_lithostatic_jit = eqx.filter_jit(lithostatic_stress)
_normals_jit = jax.jit(s_field_normals, static_argnums=(1, 2))


class CoupledResult(eqx.Module):
    """Output of :func:`simulate_coupled`.

    Fields:
        state: final :class:`jaxcave.flow.FlowState`.
        history: :class:`jaxcave.flow.PeriodRecord` stacked over periods (P, ...).
        probes: :class:`ProbeSeries` (``None`` without stress or probes); row 0 is
            the state before draw, then one row per stress recomputation.
        stress_fields: (T, nx, ny, nz) sigma_v in Pa at each reading
            (``save_fields=True``), else ``None``.
        grids: the stress grids and movement heights ``(StressGrid, h)`` stacked
            over readings (``save_grids=True``; the fixed flow history used by
            :func:`jaxcave.coupled.calibrate_flow_condition`), else ``None``.
        load_balance: (T, 5) ``weight, base, retained, dropped, stranded`` (N) of
            each recomputation (``weight = base + retained + dropped + stranded``).
        frag_state: the fragmentation state at the end (or ``None``).
        frag_report: per-period hook reports stacked over periods (or ``None``).
        timings: wall seconds spent in ``flow``, ``stress``, ``fragmentation``.
        cave_state: with ``cave``: the :class:`jaxcave.flow.CaveState` at the end
            (else ``None``).
        cave_history: with ``cave``: the :class:`jaxcave.flow.CaveRecord` of
            every period stacked (P, ...) (else ``None``).
    """

    state: FlowState
    history: PeriodRecord
    probes: ProbeSeries | None
    stress_fields: Any
    grids: Any
    load_balance: Any
    frag_state: Any
    frag_report: Any
    timings: dict
    cave_state: Any = None
    cave_history: Any = None


def _stack(xs):
    return jax.tree.map(lambda *a: jnp.stack(a), *xs)


def simulate_coupled(
    block_model: BlockModel,
    drawpoints: Drawpoints,
    schedule,
    flow_params: FlowParams,
    *,
    key: jax.Array,
    stress: StressCoupling | None = None,
    fragmentation=None,
    probes: Sequence[LoadCellProbe] = (),
    progress: bool | None = None,
    backend: str = "jax",
    period_days=1.0,
    stress_key: jax.Array | None = None,
    save_fields: bool = False,
    save_grids: bool = False,
    state: FlowState | None = None,
    resume: CoupledResult | None = None,
    cave: CaveSpec | None = None,
    cave_shapes=None,
    cave_state=None,
) -> CoupledResult:
    """Flow, stress during draw and fragmentation during flow, coupled per period.

    Arguments:
        block_model, drawpoints, schedule, flow_params: as
            :func:`jaxcave.flow.simulate` (schedule: tonnes (P, D) or a mapping).
        key: run key; the flow of period ``p`` uses ``fold_in(key, p)`` exactly as
            the uncoupled simulator.
        stress: :class:`StressCoupling` (``None``: no stress model).
        fragmentation: a ``jaxcave.coupled.AbstractFragmentation`` (``None``: off).
        probes: :class:`LoadCellProbe` s read at every stress recomputation.
        progress: tqdm bar over periods (default: tqdm's choice).
        backend: flow kernel backend, passed to :func:`jaxcave.flow.run_period`.
        period_days: length of each period in days, scalar or (P,) (the hook's
            ``dt_days``).
        stress_key: key of the s field (default :func:`stress_key_for` ``(key)``).
        save_fields: keep the 3-D sigma_v field of every reading.
        save_grids: keep the stress grids (moving masks) of every reading.
        state: start from this flow state instead of a fresh one (e.g. one made
            with the log capacity of a longer schedule, for a run in chunks).
        resume: continue a run: the result of the same call (same key, models,
            probes and options) over the earlier periods; ``schedule`` and
            ``period_days`` are then the remaining periods, and the result covers
            all periods, bit for bit the result of one call over the whole
            schedule. With both stress and fragmentation, the earlier periods must
            end on a stress reading (a multiple of ``stress.interval``).
        cave: a growing cave (:class:`jaxcave.flow.CaveSpec`): the cave steps of
            :func:`jaxcave.flow.simulate_cave` around every period's draw
            (growth, propagation and free fall before it, free fall and rilling
            after it), so stress and fragmentation see the cave of each period.
        cave_shapes: with ``cave``: ``(S, nx, ny, nz)`` booleans, the cave shape
            of period ``p < S`` of the whole run (resumed runs too).
        cave_state: with ``cave``: the cave state to start from, made with
            ``state`` by :func:`jaxcave.flow.prepare_cave` (a resumed run
            carries its own).

    Returns:
        :class:`CoupledResult`.
    """
    sched = make_schedule(drawpoints, schedule)
    P = sched.shape[0]
    probes = tuple(probes)
    for pr in probes:
        if not isinstance(pr, LoadCellProbe):
            raise ValueError(f"probes: expected LoadCellProbe, got {pr!r}")
        pr.validate(block_model.shape)
    names = tuple(p.name for p in probes)
    if len(set(names)) != len(names):
        raise ValueError(f"probes: duplicate names in {names}")
    if stress is not None and not isinstance(stress, StressCoupling):
        raise ValueError(f"stress: expected a StressCoupling or None, got {stress!r}")
    days = np.broadcast_to(np.asarray(period_days, float), (P,))
    if np.any(~np.isfinite(days) | (days <= 0)):
        raise ValueError(f"period_days: expected finite values > 0, got {period_days}")
    P0 = 0
    if resume is not None:
        if state is not None or cave_state is not None:
            raise ValueError("state and resume: give one (resume carries its state)")
        _check_resume(resume, stress, fragmentation, names)
        state = resume.state
        cave_state = resume.cave_state
        P0 = int(resume.history.tonnes.shape[0])
    elif state is None:
        state = init_state(
            block_model, drawpoints, log_capacity=log_capacity_for(block_model, sched)
        )
    if (cave is None) != (cave_state is None):
        raise ValueError(
            "cave and cave_state: give both (prepare_cave makes the states) or neither"
        )
    dt = state.parcel_density.dtype
    skey = stress_key_for(key) if stress_key is None else stress_key
    eps = None
    if stress is not None:
        # The s field is fixed over the run: draw its normals once.
        eps = _normals_jit(skey, block_model.shape, stress.E_min.values.dtype)
    save_field = (
        fragmentation is not None
        or save_fields
        or any(p.level is not None for p in probes)
    )
    timings = {"flow": 0.0, "stress": 0.0, "fragmentation": 0.0}
    readings, periods, masses, fields, grids, balance = [], [], [], [], [], []
    last_field = None
    cum_mass = 0.0
    if resume is not None:
        # the same float sequence as the uninterrupted run's running sum
        for t in resume.history.tonnes:
            cum_mass += float(jnp.sum(t))

    def read(st, period):
        nonlocal last_field
        t0 = time.perf_counter()
        vals, field, grid, sums = _stress_eval(st, stress, eps, probes, save_field)
        jax.block_until_ready((vals, field, sums))
        timings["stress"] += time.perf_counter() - t0
        readings.append(vals)
        periods.append(period)
        masses.append(cum_mass)
        balance.append(sums)
        if save_fields:
            fields.append(field)
        if save_grids:
            grids.append(grid)
        last_field = field

    fstate, reports = None, []
    if resume is None:
        if stress is not None:
            read(state, 0)
        if fragmentation is not None:
            fstate = fragmentation.init(state)
    else:
        fstate = resume.frag_state
        if stress is not None and fragmentation is not None:
            if P0 % stress.interval:
                raise ValueError(
                    f"resume: the earlier run has {P0} periods, not a multiple of "
                    f"stress.interval = {stress.interval}; the fragmentation needs "
                    "the stress field of the last reading"
                )
            # the field of the reading at period P0: the same state, s field and
            # compiled function give it bit for bit
            last_field = _stress_eval(state, stress, eps, probes, save_field)[1]
    records, cave_records = [], []
    bar = tqdm(
        range(P),
        desc="coupled periods",
        disable=None if progress is None else not progress,
    )
    t_loop = time.perf_counter()
    for p in bar:
        prev_distance = state.parcel_distance
        t0 = time.perf_counter()
        if cave is not None:
            q = P0 + p
            mask = None
            if cave_shapes is not None and q < len(cave_shapes):
                mask = jnp.asarray(cave_shapes[q])
            state, cave_state, n_caved, fallen = _cave_before_jit(
                state, cave_state, mask, cave
            )
        state, rec = _run_period_jit(
            state, jnp.asarray(sched[p], dt), flow_params, key=key, backend=backend
        )
        if cave is not None:
            state, crec = _cave_after_jit(state, cave_state, cave, n_caved, fallen)
            cave_records.append(crec)
        if stress is not None or fragmentation is not None:
            jax.block_until_ready(state.grid)
            timings["flow"] += time.perf_counter() - t0
        records.append(rec)
        if stress is not None or probes:
            cum_mass += float(jnp.sum(rec.tonnes))
        if stress is not None and (P0 + p + 1) % stress.interval == 0:
            read(state, P0 + p + 1)
        if fragmentation is not None:
            t0 = time.perf_counter()
            if stress is None:
                field = _lithostatic_jit(state)
            else:
                field = last_field
            state, fstate, rep = _frag_step(
                fragmentation,
                state,
                fstate,
                field,
                prev_distance,
                jnp.asarray(days[p], dt),
                rec,
            )
            jax.block_until_ready(state.parcel_d50)
            timings["fragmentation"] += time.perf_counter() - t0
            reports.append(rep)
    if stress is None and fragmentation is None:
        jax.block_until_ready(state.grid)
        timings["flow"] = time.perf_counter() - t_loop
    series = None
    if stress is not None:
        series = ProbeSeries(
            names=names,
            period=jnp.asarray(periods, jnp.int32),
            mass_drawn_t=jnp.asarray(masses, dt),
            sigma_v_Pa=jnp.stack(readings) if readings else None,
        )
    out = CoupledResult(
        state=state,
        history=_stack(records),
        probes=series,
        stress_fields=jnp.stack(fields) if fields else None,
        grids=_stack(grids) if grids else None,
        load_balance=jnp.stack(balance) if balance else None,
        frag_state=fstate,
        frag_report=_stack(reports) if reports else None,
        timings=timings,
        cave_state=cave_state,
        cave_history=_stack(cave_records) if cave_records else None,
    )
    return out if resume is None else _join(resume, out)


def _check_resume(resume, stress, fragmentation, names) -> None:
    if not isinstance(resume, CoupledResult):
        raise ValueError(f"resume: expected a CoupledResult, got {type(resume)}")
    if (resume.probes is None) != (stress is None):
        raise ValueError("resume: the earlier run and this one differ in stress=")
    if (resume.frag_state is None) != (fragmentation is None):
        raise ValueError(
            "resume: the earlier run and this one differ in fragmentation="
        )
    if resume.probes is not None and tuple(resume.probes.names) != names:
        raise ValueError(
            f"resume: probes {names} differ from the earlier run's "
            f"{tuple(resume.probes.names)}"
        )


def _join(a: CoupledResult, b: CoupledResult) -> CoupledResult:
    """``a`` (earlier periods) followed by ``b`` (the rest), as one run."""

    def cat(x, y):
        if x is None or y is None:
            return x if y is None else y
        return jax.tree.map(lambda u, v: jnp.concatenate([u, v]), x, y)

    probes = None
    if a.probes is not None:
        probes = ProbeSeries(
            names=a.probes.names,
            period=cat(a.probes.period, b.probes.period),
            mass_drawn_t=cat(a.probes.mass_drawn_t, b.probes.mass_drawn_t),
            sigma_v_Pa=cat(a.probes.sigma_v_Pa, b.probes.sigma_v_Pa),
        )
    return CoupledResult(
        state=b.state,
        history=cat(a.history, b.history),
        probes=probes,
        stress_fields=cat(a.stress_fields, b.stress_fields),
        grids=cat(a.grids, b.grids),
        load_balance=cat(a.load_balance, b.load_balance),
        frag_state=b.frag_state,
        frag_report=cat(a.frag_report, b.frag_report),
        timings={k: a.timings.get(k, 0.0) + v for k, v in b.timings.items()},
        cave_state=b.cave_state,
        cave_history=cat(a.cave_history, b.cave_history),
    )
