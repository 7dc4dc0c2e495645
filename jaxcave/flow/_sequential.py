"""The sequential processing order in pure JAX: the reference for its law.

``FlowParams(order="sequential")`` with ``backend="jax"`` (docs/flow.md, "Processing
order"). A period is a sequence of *rounds*. In a round the drawpoints d = 0..D-1 in
turn each draw one cell if they can (a granular footprint cell, taken in turn from
``emit_count``; a free slot ``d * R + emit_count % R``; at least half that cell's
tonnes owed), and the new void is carried up, move after move against the current
grid, until it leaves as air (no granular candidate, air directly above), settles as
a gap (no granular candidate, no void among the 9 cells above) or must wait (fewer
than ``threshold`` voids and gaps in its 3x3x2 neighbourhood, or no granular
candidate but a void above). After the draws of a round, the waiting voids (also
those carried over from the last period) are retried oldest first (by
``slot_birth``), each carried as far as it goes, in passes repeated until a pass
changes nothing. The period ends after a round in which nothing changed. This is the
native kernel's order (``jaxcave/flow/native/flow_ffi.cc``), move for move.

Implementation (why: XLA copies a carried grid whenever a value read from it is
consumed after the next write to it, and a vmapped ``while_loop`` selects over its
whole carry every iteration): one void at a time is a state machine. Each *step*
either lets the void being carried make one move (or end its carry), or makes the
next draw attempt of the round, or picks the next waiting void of a retry pass (and
makes its first attempt), or closes a pass or a round. A step is branch-free: all
grid reads first, in one gather, then one scatter of at most three cells, so XLA
updates the grid in place (no grid-sized copy per step, tested). Steps run in
fixed-trip chunks inside a ``while_loop``, so under ``vmap`` the batched loop test
(a select over the whole carry) runs once per chunk, not per move; a finished
replicate's steps write nothing.

Randomness: step ``t`` of a period uses ``uniform(fold_in(fold_in(key, period),
t))``, so the same key gives the same run, any period replays from its state, and
the result does not depend on the chunk length.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from ._model import FlowParams
from ._state import AIR, GAP, ROCK, VOID, FlowState, Geometry

__all__ = ["run_period_sequential"]

_INT_MIN = np.iinfo(np.int32).min
_INT_MAX = np.iinfo(np.int32).max
_CHUNK = 32  # steps per while-loop iteration


class _Machine(eqx.Module):
    """Scalars of the state machine (all int32/bool, ())."""

    cur: jax.Array  # slot being carried, -1 for none
    d: jax.Array  # next drawpoint of the round's draws; D = the retry passes
    rcur: jax.Array  # birth of the last void picked in this retry pass
    pass_changed: jax.Array  # this retry pass moved or retired a void
    progress: jax.Array  # this round drew, moved or retired
    done: jax.Array
    rounds: jax.Array
    moves: jax.Array
    t: jax.Array  # steps taken (the random stream's counter)


def _offsets(geo: Geometry):
    dy, dx = np.meshgrid(np.arange(-1, 2), np.arange(-1, 2), indexing="ij")
    dy, dx = dy.reshape(-1), dx.reshape(-1)
    plane = dy * geo.sx + dx
    up = plane + geo.sx * geo.sy
    dist = np.sqrt(1.0 + dx**2 + dy**2)  # in cells; the cell size cancels in Eq. 4
    return up.astype(np.int32), np.concatenate([plane, up]).astype(np.int32), dist


def _step(geo: Geometry, params: FlowParams, kp, st: FlowState, acc, mc: _Machine):
    dt = st.parcel_density.dtype
    up9_np, nb18_np, dist_np = _offsets(geo)
    up9, nb18 = jnp.asarray(up9_np), jnp.asarray(nb18_np)
    D, F, R, V = geo.n_drawpoints, geo.footprint, geo.ring, geo.n_slots
    oob = geo.size
    thr = params.threshold
    act, birth, spos = st.slot_active, st.slot_birth, st.slot_pos
    live = ~mc.done
    carrying = mc.cur >= 0
    drawing = mc.d < D  # the round's draws, else its retry passes

    # --- which void (if any) makes an attempt this step: the one being carried,
    # or in a retry pass the oldest waiting void not yet tried in this pass ---
    key_b = jnp.where(act & (birth > mc.rcur), birth, _INT_MAX)
    nxt = jnp.argmin(key_b).astype(jnp.int32)
    has_nxt = key_b[nxt] < _INT_MAX
    pick = live & ~carrying & ~drawing & has_nxt
    s_eff = jnp.where(carrying, mc.cur, nxt)
    attempt = live & (carrying | pick)
    v = spos[s_eff]

    # --- every read of the grid first, in one gather ---
    dd = jnp.minimum(mc.d, D - 1)
    fc = st.dp_cells[dd]  # (F,)
    parts = [v + up9, jnp.maximum(fc, 0)]
    if thr > 1:
        parts.append(v + nb18)
    allg = st.grid[jnp.concatenate(parts)]
    cm = allg[:9]
    gm = jnp.where(fc >= 0, allg[9 : 9 + F], ROCK)

    # --- the move attempt: Eq. 4 over the granular candidates ---
    gran = cm >= 0
    d50c = jnp.where(gran, st.parcel_d50[jnp.maximum(cm, 0)].astype(dt), 1.0)
    lnd50 = jnp.where(gran, jnp.log(d50c), 0.0)
    logd = jnp.asarray(np.log(dist_np), dt)
    w = jnp.where(
        gran, jnp.exp(-params.n.astype(dt) * logd - params.m.astype(dt) * lnd50), 0.0
    )
    csum = jnp.cumsum(w)
    total = csum[-1]
    has = total > 0
    if thr > 1:
        nb = allg[9 + F :]
        ok = jnp.sum((nb == VOID) | (nb == GAP), dtype=jnp.int32) >= thr
    else:
        ok = True
    u = jax.random.uniform(jax.random.fold_in(kp, mc.t), (), dt) * total
    last = jnp.max(jnp.where(w > 0, jnp.arange(9, dtype=jnp.int32), 0))
    # Round-off can put u on the total: fall back to the last positive weight.
    j = jnp.minimum(jnp.sum(csum <= u, dtype=jnp.int32), last)
    move = attempt & has & ok
    to_air = attempt & ~has & (cm[4] == AIR)
    to_gap = attempt & ~has & (cm[4] != AIR) & ~jnp.any(cm == VOID)
    retire = to_air | to_gap
    tgt = v + up9[j]
    mt = cm[j]

    # --- the draw attempt of drawpoint d (footprint cells in turn) ---
    try_draw = live & ~carrying & drawing
    e = st.emit_count[dd]
    frot = (e + jnp.arange(F, dtype=jnp.int32)) % F
    isg = gm[frot] >= 0
    fsel = frot[jnp.argmax(isg)]
    dp_has = jnp.any(isg)
    cell = fc[fsel]
    mk = gm[fsel]
    mk0 = jnp.maximum(mk, 0)
    t_cell = st.parcel_density[mk0].astype(dt) * (geo.cell_size**3 / 1000.0)
    slot = dd * R + e % R
    can = try_draw & dp_has & ~act[slot] & (acc["owed"][dd] >= 0.5 * t_cell)

    # --- one scatter into the grid (a move, a retirement or a draw: exclusive) ---
    gidx = jnp.stack(
        [jnp.where(move | retire, v, oob), jnp.where(move, tgt, oob),
         jnp.where(can, cell, oob)]
    )  # fmt: skip
    gval = jnp.stack(
        [jnp.where(move, mt, jnp.where(to_air, AIR, GAP)), jnp.int32(VOID),
         jnp.int32(VOID)]
    )  # fmt: skip
    grid = st.grid.at[gidx].set(gval, mode="drop")

    # --- slots, parcels, score, log ---
    sidx = jnp.where(retire, s_eff, jnp.where(can, slot, V))
    spos = spos.at[jnp.where(move, s_eff, jnp.where(can, slot, V))].set(
        jnp.where(move, tgt, cell), mode="drop"
    )
    act = act.at[sidx].set(can, mode="drop")
    lc = st.log_count
    birth = birth.at[jnp.where(can, slot, V)].set(lc, mode="drop")
    npar = st.parcel_last_moved.shape[0]
    pidx = jnp.where(move, mt, npar)
    last_moved = st.parcel_last_moved.at[pidx].set(st.period, mode="drop")
    step_len = jnp.asarray(dist_np * geo.cell_size, st.parcel_distance.dtype)[j]
    distance = st.parcel_distance.at[pidx].add(step_len, mode="drop")
    # d/dn log p_j = -ln d_j + E_p[ln d], d/dm log p_j = -ln d50_j + E_p[ln d50]
    p = w / jnp.where(has, total, 1.0)
    sc = jnp.stack([jnp.sum(p * logd) - logd[j], jnp.sum(p * lnd50) - lnd50[j]]).astype(
        st.score.dtype
    )
    score = st.score + jnp.where(move, sc, 0.0)
    lidx = jnp.where(can, lc, geo.log_capacity)
    didx = jnp.where(can, dd, D)
    tc = jnp.where(can, t_cell, 0.0)
    mat = st.parcel_material[mk0]
    st = eqx.tree_at(
        lambda s: (
            s.grid, s.slot_pos, s.slot_birth, s.slot_active, s.parcel_last_moved,
            s.parcel_distance, s.emit_count, s.log_marker, s.log_drawpoint,
            s.log_period, s.log_count, s.score,
        ),
        st,
        (
            grid, spos, birth, act, last_moved, distance,
            st.emit_count.at[didx].add(1, mode="drop"),
            st.log_marker.at[lidx].set(mk, mode="drop"),
            st.log_drawpoint.at[lidx].set(dd, mode="drop"),
            st.log_period.at[lidx].set(st.period, mode="drop"),
            lc + can.astype(jnp.int32),
            score,
        ),
    )  # fmt: skip
    acc = dict(
        owed=acc["owed"].at[didx].add(-tc, mode="drop"),
        tonnes=acc["tonnes"].at[didx].add(tc, mode="drop"),
        by_mat=acc["by_mat"].at[didx, mat].add(tc, mode="drop"),
        cells=acc["cells"].at[didx].add(1, mode="drop"),
        d50=acc["d50"].at[didx].add(tc * st.parcel_d50[mk0].astype(dt), mode="drop"),
        attrs=acc["attrs"]
        .at[didx]
        .add(tc * st.parcel_attributes[:, mk0].astype(dt), mode="drop"),
        ref=acc["ref"].at[jnp.where(try_draw & dp_has, dd, D)].set(t_cell, mode="drop"),
    )

    # --- the machine: what comes next ---
    changed = move | retire
    next_dp = (try_draw & ~can) | (carrying & drawing & ~move)
    pass_end = live & ~carrying & ~drawing & ~has_nxt
    new_pass = pass_end & mc.pass_changed
    round_end = pass_end & ~mc.pass_changed
    new_round = round_end & mc.progress
    reset = new_pass | new_round
    mc = _Machine(
        cur=jnp.where(move, s_eff, jnp.where(can, slot, jnp.int32(-1))),
        # the round's next drawpoint once this one's draw attempt, with the carry
        # of the void it drew, is over
        d=jnp.where(new_round, 0, mc.d + next_dp.astype(jnp.int32)),
        rcur=jnp.where(reset, _INT_MIN, jnp.where(pick, key_b[nxt], mc.rcur)),
        pass_changed=jnp.where(reset, False, mc.pass_changed | (~drawing & changed)),
        progress=jnp.where(new_round, False, mc.progress | changed | can),
        done=mc.done | (round_end & ~mc.progress),
        rounds=mc.rounds + round_end.astype(jnp.int32),
        moves=mc.moves + move.astype(jnp.int32),
        t=mc.t + 1,
    )
    return st, acc, mc


def run_period_sequential(
    geo: Geometry, params: FlowParams, state: FlowState, acc0, kp
):
    """One period in the sequential order (module docstring); returns ``(state,
    accumulators, rounds, moves)`` for :func:`jaxcave.flow._kernel._finish`."""

    def chunk(carry):
        def body(_, c):
            return _step(geo, params, kp, *c)

        return lax.fori_loop(0, _CHUNK, body, carry)

    z = jnp.int32(0)
    f = jnp.asarray(False)
    mc0 = _Machine(
        cur=jnp.int32(-1), d=z, rcur=jnp.int32(_INT_MIN), pass_changed=f,
        progress=f, done=f, rounds=z, moves=z, t=z,
    )  # fmt: skip
    st, acc, mc = lax.while_loop(lambda c: ~c[2].done, chunk, (state, acc0, mc0))
    return st, acc, mc.rounds, mc.moves
