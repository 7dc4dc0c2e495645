"""The void-diffusion transition rule (Paper 5, Eqs. 2-4) and one draw period.

The processing order is a model choice, ``FlowParams.order`` (docs/flow.md,
"Processing order"): ``"sequential"`` is :mod:`jaxcave.flow._sequential`; this module
holds the dispatch and the ``"sweep"`` order (the default).

Sweep order: time advances in *sweeps*. In a sweep every void
in flight makes at most one move, all of them against the grid as it was at the start
of the sweep (a synchronous cellular-automaton update); when two voids choose the same
cell the older void (smaller extraction index) gets it and the other waits one sweep.
Then every drawpoint that still owes tonnes draws one cell on even sweeps, so the voids
of one drawpoint climb two levels apart and never share a neighbourhood.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ._checks import check_log, check_period_inputs
from ._count import draw_bernoulli_count
from ._model import FlowParams
from ._native import resolve_backend, run_period_native
from ._sequential import _choose, run_period_sequential
from ._state import AIR, GAP, ROCK, VOID, FlowState, Geometry

__all__ = ["PathwiseGradientError", "PeriodRecord", "run_period"]

_INT_MIN = np.iinfo(np.int32).min
_CHUNK = 16  # sweeps per while-loop iteration (the batched loop test runs per chunk)


class PeriodRecord(eqx.Module):
    """Per-period outputs, per drawpoint (leading axis D) unless scalar.

    Attributes:
        tonnes: tonnes drawn (D,).
        tonnes_by_material: tonnes drawn by material id (D, M).
        cells: cells drawn (D,).
        d50: tonnage-weighted mean d50 of the drawn cells, m (D,); NaN if none.
        attributes: tonnage-weighted mean of each attribute (D, A); NaN if none.
        owed: tonnes still owed, carried to the next period (D,).
        exhausted: the drawpoint owed at least half a cell that it could not draw
            (its column is exhausted or blocked) (D,).
        sweeps: sweeps the period took () (order "sequential": rounds of draws).
        moves: void moves made in the period ().
        schedule_score: d/dt log P(this period's cell counts) per drawpoint, t the
            period's scheduled tonnes, in 1/t (D,); 0 unless
            ``FlowParams.draw_count="bernoulli"`` (:func:`~jaxcave.flow.schedule_grad`).
    """

    tonnes: jax.Array
    tonnes_by_material: jax.Array
    cells: jax.Array
    d50: jax.Array
    attributes: jax.Array
    owed: jax.Array
    exhausted: jax.Array
    sweeps: jax.Array
    moves: jax.Array
    schedule_score: jax.Array


def _offsets(geo: Geometry):
    dy, dx = np.meshgrid(np.arange(-1, 2), np.arange(-1, 2), indexing="ij")
    dy, dx = dy.reshape(-1), dx.reshape(-1)
    plane = dy * geo.sx + dx
    up = plane + geo.sx * geo.sy
    dist = np.sqrt(1.0 + dx**2 + dy**2)  # in cells; the cell size cancels in Eq. 4
    return (
        jnp.asarray(up, jnp.int32),
        jnp.asarray(np.concatenate([plane, up]), jnp.int32),
        dist,
    )


def _sweep(geo: Geometry, params: FlowParams, st: FlowState, acc, key, parity):
    """One sweep: drawpoints draw (even sweeps) and every void in flight moves at
    most once, all against the grid as it was at the start of the sweep."""
    dt = st.parcel_density.dtype
    up9, nb18, dist_np = _offsets(geo)
    oob = geo.size
    D, F, R = geo.n_drawpoints, geo.footprint, geo.ring
    grid, pos, act, birth = st.grid, st.slot_pos, st.slot_active, st.slot_birth

    # --- every read of the grid first, in ONE gather, then the scatters. Separate
    # small gathers get fused into consumers that run after the in-place scatter,
    # and XLA then copies the whole grid every sweep. ---
    V = pos.shape[0]
    fc = st.dp_cells
    parts = [(up9[:, None] + pos[None, :]).reshape(-1), jnp.maximum(fc, 0).reshape(-1)]
    if params.threshold > 1:
        parts.append((pos[:, None] + nb18[None, :]).reshape(-1))
    allg = grid[jnp.concatenate(parts)]
    # (9, V) layout: each candidate row is contiguous over voids, so the per-void
    # arithmetic below vectorises.
    cm = allg[: 9 * V].reshape(9, V)  # candidate markers/codes
    gm = jnp.where(fc >= 0, allg[9 * V : 9 * V + D * F].reshape(D, F), ROCK)
    if params.threshold > 1:
        nb = allg[9 * V + D * F :].reshape(V, 18)
        count = jnp.sum((nb == VOID) | (nb == GAP), axis=1, dtype=jnp.int32)
        ok = count >= params.threshold
    else:
        ok = True

    # --- draw: one cell per drawpoint on even sweeps, footprint cells in turn ---
    frot = (st.emit_count[:, None] + jnp.arange(F, dtype=jnp.int32)[None, :]) % F
    isg = jnp.take_along_axis(gm, frot, axis=1) >= 0
    fsel = jnp.take_along_axis(frot, jnp.argmax(isg, axis=1)[:, None], axis=1)[:, 0]
    dp_has = jnp.any(isg, axis=1)
    cell = jnp.take_along_axis(fc, fsel[:, None], axis=1)[:, 0]
    mk = jnp.take_along_axis(gm, fsel[:, None], axis=1)[:, 0]
    mk0 = jnp.maximum(mk, 0)
    t_cell = st.parcel_density[mk0] * (geo.cell_size**3 / 1000.0)
    slot = jnp.arange(D, dtype=jnp.int32) * R + st.emit_count % R
    owed = acc["owed"]
    can = parity & dp_has & ~act[slot] & (owed >= 0.5 * t_cell)

    # --- the rule, Eq. 4: P_i ~ d_i^-n d50_i^-m over granular candidates ---
    gran = cm >= 0
    logd = jnp.asarray(np.log(dist_np), dt)
    w = jnp.exp(-params.n.astype(dt) * logd)[:, None] * gran.astype(dt)

    d50c = st.parcel_d50[jnp.maximum(cm, 0)]

    def _d50_term(_):
        return jnp.where(gran, jnp.power(d50c, -params.m.astype(dt)), 0.0)

    wd = lax.cond(
        params.m == 0, lambda _: jnp.ones(cm.shape, dt), _d50_term, operand=None
    )
    w = w * wd
    # Inverse-CDF sampling over the 9 candidates (the sequential kernel's choice)
    j, total = _choose(w, jax.random.uniform(key, pos.shape, dt))
    has = total > 0
    tgt = pos + up9[j]
    mt = cm[0]
    for r in range(1, 9):
        mt = jnp.where(j == r, cm[r], mt)
    propose = act & has & ok

    # --- the score of this sweep's choices: d/dn log p_j = -ln d_j + E_p[ln d],
    # d/dm log p_j = -ln d50_j + E_p[ln d50] (Eq. 4), summed over every void that
    # drew a destination (winner or not: the draw is the random choice) ---
    # (FlowParams.score False: not accumulated, the choices are the same)
    score = st.score
    if params.score:
        lnd50 = jnp.where(gran, jnp.log(jnp.where(gran, d50c, 1.0)), 0.0)
        p = w / jnp.where(has, total, 1.0)[None, :]
        sn = jnp.sum(p * logd[:, None], axis=0)
        sm = jnp.sum(p * lnd50, axis=0)
        lnd_j = lnd50[0]
        for r in range(1, 9):
            lnd_j = jnp.where(j == r, lnd50[r], lnd_j)
        sn = sn - logd[j]
        sm = sm - lnd_j
        score = score + jnp.stack(
            [jnp.sum(jnp.where(propose, sn, 0.0)), jnp.sum(jnp.where(propose, sm, 0.0))]
        )

    # --- claims: scatter-min of the age into the target; drawpoints claim first ---
    enc = birth + jnp.int32(_INT_MIN + 1)
    cidx = jnp.concatenate([jnp.where(propose, tgt, oob), jnp.where(can, cell, oob)])
    cval = jnp.concatenate([enc, jnp.full((D,), _INT_MIN, jnp.int32)])
    claimed = grid.at[cidx].min(cval, mode="drop")
    win = propose & (claimed[tgt] == enc)

    above = cm[4]
    void_above = jnp.any(cm == VOID, axis=0)
    to_air = act & ~has & (above == AIR)
    to_gap = act & ~has & ~(above == AIR) & ~void_above
    retire = to_air | to_gap
    own_val = jnp.where(win, mt, jnp.where(to_air, AIR, GAP))
    idx = jnp.concatenate(
        [
            jnp.where(win | retire, pos, oob),
            jnp.where(win, tgt, oob),
            jnp.where(can, cell, oob),
        ]
    )
    val = jnp.concatenate(
        [own_val, jnp.full_like(own_val, VOID), jnp.full((D,), VOID, jnp.int32)]
    )
    grid = claimed.at[idx].set(val, mode="drop", unique_indices=True)

    npar = st.parcel_last_moved.shape[0]
    pidx = jnp.where(win, mt, npar)
    last_moved = st.parcel_last_moved.at[pidx].set(st.period, mode="drop")
    step_len = jnp.asarray(dist_np * geo.cell_size, dt)[j]
    distance = st.parcel_distance.at[pidx].add(step_len, mode="drop")
    pos = jnp.where(win, tgt, pos)
    act = act & ~retire
    moves = jnp.sum(win, dtype=jnp.int32)

    rank = jnp.cumsum(can, dtype=jnp.int32) - 1
    new_birth = st.log_count + rank
    sidx = jnp.where(can, slot, geo.n_slots)
    pos = pos.at[sidx].set(cell, mode="drop")
    birth = birth.at[sidx].set(new_birth, mode="drop")
    act = act.at[sidx].set(True, mode="drop")
    tc = jnp.where(can, t_cell, 0.0)
    mat = st.parcel_material[mk0]
    acc = dict(
        owed=owed - tc,
        tonnes=acc["tonnes"] + tc,
        by_mat=acc["by_mat"].at[jnp.arange(D), mat].add(tc),
        cells=acc["cells"] + can.astype(jnp.int32),
        d50=acc["d50"] + tc * st.parcel_d50[mk0],
        attrs=acc["attrs"] + tc[:, None] * st.parcel_attributes[:, mk0].T,
        ref=jnp.where(dp_has, t_cell, acc["ref"]),
    )
    lidx = jnp.where(can, new_birth, geo.log_capacity)
    st = eqx.tree_at(
        lambda s: (
            s.grid,
            s.slot_pos,
            s.slot_birth,
            s.slot_active,
            s.parcel_last_moved,
            s.parcel_distance,
            s.emit_count,
            s.log_marker,
            s.log_drawpoint,
            s.log_period,
            s.log_count,
            s.score,
        ),
        st,
        (
            grid,
            pos,
            birth,
            act,
            last_moved,
            distance,
            st.emit_count + can.astype(jnp.int32),
            st.log_marker.at[lidx].set(mk, mode="drop"),
            st.log_drawpoint.at[lidx].set(jnp.arange(D, dtype=jnp.int32), mode="drop"),
            st.log_period.at[lidx].set(st.period, mode="drop"),
            st.log_count + jnp.sum(can, dtype=jnp.int32),
            score,
        ),
    )
    progress = (moves > 0) | jnp.any(retire) | jnp.any(can)
    return st, acc, moves, progress


class PathwiseGradientError(TypeError):
    """``jax.grad``/``jax.jvp`` of a flow output with respect to ``FlowParams``: the
    automaton's outputs are piecewise constant in n and m, so the pathwise
    derivative is 0 almost everywhere and says nothing about how the *expected*
    output changes. Use :func:`jaxcave.flow.expected_grad` (score function)."""


_PATHWISE_MSG = (
    "jax.grad / jax.jvp through the gravity-flow automaton with respect to "
    "FlowParams (n, m) is not defined: every output is piecewise constant in the "
    "parameters, so the pathwise derivative is 0 almost everywhere. Use "
    "jaxcave.flow.expected_grad(loss, params, keys, ...) for an unbiased estimate "
    "of the gradient of the expected loss (score-function estimator)."
)


@jax.custom_jvp
def _guard(x):
    return x


@_guard.defjvp
def _guard_jvp(primals, tangents):
    raise PathwiseGradientError(_PATHWISE_MSG)


_PATHWISE_T_MSG = (
    "jax.grad / jax.jvp through the gravity-flow automaton with respect to the "
    "scheduled tonnes under FlowParams(draw_count='bernoulli') is not defined: the "
    "cells drawn are random whole numbers, so every output is piecewise constant in "
    "the tonnes. Use jaxcave.flow.schedule_grad(loss, params, keys, ...) for an "
    "unbiased estimate of the gradient of the expected loss (score function)."
)


@jax.custom_jvp
def _guard_tonnes(x):
    return x


@_guard_tonnes.defjvp
def _guard_tonnes_jvp(primals, tangents):
    raise PathwiseGradientError(_PATHWISE_T_MSG)


def _no_pathwise_gradient(params: FlowParams) -> FlowParams:
    """Pass n and m through an identity whose derivative rule raises, so that
    differentiating the automaton in its parameters fails loudly, not with 0."""
    return eqx.tree_at(
        lambda p: (p.n, p.m), params, (_guard(params.n), _guard(params.m))
    )


def run_period(
    state: FlowState,
    tonnes: jax.Array,
    params: FlowParams,
    *,
    key: jax.Array,
    backend: str = "jax",
) -> tuple[FlowState, PeriodRecord]:
    """Draw one period of the schedule and let every void settle (pure; jit/vmap).

    Args:
        state: the state before the period (``state.period`` is its index).
        tonnes: tonnes scheduled per drawpoint this period (D,).
        params: the rule parameters; ``params.order`` is the processing order of
            the period's voids (``"sweep"`` or ``"sequential"``, the default), the
            same model in either backend; ``params.draw_count="bernoulli"`` draws
            a random whole number of cells with the tonnes as its mean (before
            either backend runs, from its own stream of ``key``; see
            :mod:`jaxcave.flow._count`).
        key: the run's key; the period uses ``fold_in(key, state.period)`` and sweep
            (order ``"sweep"``) or round (``"sequential"``) ``s`` of it
            ``fold_in(that, s)``, so any period replays from its state.
        backend: ``"jax"`` (the pure-JAX reference kernels; default), ``"native"``
            (the compiled CPU kernel, an XLA custom call built at install, see
            ``jaxcave.flow._native``; without the prebuilt module it warns once
            and runs the JAX kernel) or ``"auto"`` (native on CPU, JAX on GPU).
            For one ``params.order`` both follow the same law (docs/flow.md; a
            native kernel without ``_native.native_supports`` runs the sequential
            order whatever ``params.order`` says); their random streams differ,
            each reproducible from ``key``.

    Returns:
        The state after the period and its :class:`PeriodRecord`.
    """
    state, tonnes, params = check_period_inputs(state, tonnes, params)
    geo = state.geometry
    params = _no_pathwise_gradient(params)
    dt = state.parcel_density.dtype
    sscore = jnp.zeros((geo.n_drawpoints,), dt)
    if params.draw_count == "bernoulli":
        # the count is drawn here, before either backend: the kernel then owes
        # N whole cells and no new tonnes (jaxcave.flow._count)
        state, sscore = draw_bernoulli_count(state, _guard_tonnes(tonnes), key)
        tonnes = jnp.zeros_like(tonnes)
    if resolve_backend(backend) == "native":
        # params (order included) go to the native kernel unchanged
        st, acc, s, moves = run_period_native(state, tonnes, params, key=key)
        return _finish(st, acc, s, moves, sscore)
    kp = jax.random.fold_in(key, state.period)
    acc0 = _start_accumulators(state, tonnes)
    if params.order == "sequential":
        return _finish(*run_period_sequential(geo, params, state, acc0, kp), sscore)

    def sweep_body(_, carry):
        st, acc, s, moves, prog = carry
        st, acc, mv, p = _sweep(
            geo, params, st, acc, jax.random.fold_in(kp, s), (s % 2) == 0
        )
        return st, acc, s + 1, moves + mv, prog | p

    def chunk(carry):
        st, acc, s, moves, _ = carry
        return lax.fori_loop(0, _CHUNK, sweep_body, (st, acc, s, moves, False))

    init = (state, acc0, jnp.int32(0), jnp.int32(0), jnp.asarray(True))
    st, acc, s, moves, _ = lax.while_loop(lambda c: c[4], chunk, init)
    return _finish(st, acc, s, moves, sscore)


def _start_accumulators(state: FlowState, tonnes):
    """A JAX period's running sums: tonnes owed (those of the period added),
    drawn by drawpoint (tonnes, by material, cells, tonnes x d50, tonnes x
    attributes) and each drawpoint's reference cell tonnes."""
    geo = state.geometry
    dt = state.parcel_density.dtype
    D, M, A = geo.n_drawpoints, geo.n_materials, len(geo.attribute_names)
    return dict(
        owed=state.owed + jnp.asarray(tonnes, dt),
        tonnes=jnp.zeros((D,), dt),
        by_mat=jnp.zeros((D, M), dt),
        cells=jnp.zeros((D,), jnp.int32),
        d50=jnp.zeros((D,), dt),
        attrs=jnp.zeros((D, A), dt),
        ref=state.ref_tonnes,
    )


def _finish(st: FlowState, acc, s, moves, sscore) -> tuple[FlowState, PeriodRecord]:
    with_t = acc["tonnes"] > 0
    safe = jnp.where(with_t, acc["tonnes"], 1.0)
    rec = PeriodRecord(
        tonnes=acc["tonnes"],
        tonnes_by_material=acc["by_mat"],
        cells=acc["cells"],
        d50=jnp.where(with_t, acc["d50"] / safe, jnp.nan),
        attributes=jnp.where(with_t[:, None], acc["attrs"] / safe[:, None], jnp.nan),
        owed=acc["owed"],
        exhausted=acc["owed"] >= 0.5 * acc["ref"],
        sweeps=s,
        moves=moves,
        schedule_score=sscore,
    )
    st = eqx.tree_at(
        lambda x: (x.owed, x.ref_tonnes, x.period),
        st,
        (acc["owed"], acc["ref"], st.period + 1),
    )
    return check_log(st), rec
