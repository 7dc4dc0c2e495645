"""Draw control: a pure rule that turns one period's target tonnage into tonnes
per drawpoint, honouring height-of-draw (HOD) limits, a maximum draw rate per
period and a strategy, with the excess carried, never lost.

The rule (:func:`draw_rule`) is a function of ``(target, state) -> (tonnes,
state, info)`` with everything in arrays, so it runs under ``jit``, ``vmap`` and
inside ``lax.scan``: :func:`plan_schedule` scans it alone (an open-loop plan, a
``(P, D)`` schedule that any simulator takes), :func:`controlled_scan` scans it
together with :func:`jaxcave.flow.run_period` (closed loop: a drawpoint the
simulator reports exhausted is closed and what it still owed goes back to the
carried tonnes).

How a period is split. The period's total ``T`` (target plus what earlier
periods carried) is shared among the eligible drawpoints in proportion to the
strategy's weights, each capped by its room (weighted water-filling, solved
exactly by sorting the levels at which drawpoints saturate)::

    tonnes_d = min(cap_d, lambda w_d),   sum_d tonnes_d = min(T, sum_d cap_d)
    cap_d    = min(max_rate_d, hod_limit_d * tonnes_per_m_d - drawn_d, band_d)

(``band_d``: strategy ``UniformityBand`` only, which places the total in
passes, below)
and ``T - sum_d tonnes_d`` is carried to the next period. ``drawn_d`` counts the
tonnes given so far (what the simulator draws plus what it still owes: the flow
kernel draws whole cells and carries the rest, so the HOD it reports is within
half a cell of this one).

Strategies: :class:`Uniform` (equal shares over every drawpoint),
:class:`Sequenced` (equal shares over the drawpoints opened so far, in the order
of ``DrawControl.open_period``), :class:`UniformityBand` (sequenced, and live
neighbours kept within ``band_m`` of each other's HOD) and :class:`Scheduled`
(shares in proportion to a requested split, e.g. a schedule's row).

The band limits the HOD *difference* between live neighbours, not the advance:
within a period the drawpoints advance together as far as their other caps
(maximum rate, HOD limit) and the band allow. Algorithm (:meth:`UniformityBand.
share`): the period's total is placed in passes; each pass shares what is left
by the strategy's weights (water-filling) under each drawpoint's remaining room
under its rate and HOD limit and its band room from the HODs reached so far,
``(min_{live neighbours i} HOD_i + band_m - HOD_d) * tonnes_per_m_d``; passes
repeat until everything is placed or a pass places nothing (every drawpoint at
its rate or HOD limit, or waiting for a neighbour), and the rest is carried.
Since every pass keeps a drawpoint within the band of its neighbours' HODs at
the start of the pass, and HODs only grow, at the end of the period ``HOD_p -
HOD_i <= band_m`` for every live neighbour ``i`` of a drawpoint ``p`` that
advanced; a drawpoint that started more than the band above a neighbour (one
just opened) waits until the neighbour has caught up. The passes are bounded
(:attr:`UniformityBand.max_passes`); a drawpoint advances up to ``band_m`` per
pass while its neighbours keep up, so the bound is reached only when a period
asks for more than ``max_passes * band_m`` of HOD: what is left is carried.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from ..flow import FlowParams, FlowState, PeriodRecord, run_period

__all__ = [
    "AbstractStrategy",
    "Uniform",
    "Sequenced",
    "UniformityBand",
    "Scheduled",
    "DrawControl",
    "DrawControlState",
    "DrawInfo",
    "LIMIT_NAMES",
    "init_draw_control",
    "draw_rule",
    "plan_schedule",
    "controlled_scan",
    "waterfill",
    "open_periods_from_schedule",
]

#: ``DrawInfo.limit`` codes: what stopped a drawpoint from taking more.
LIMIT_NAMES = ("none", "rate", "hod", "band", "closed", "not_open")


class AbstractStrategy(eqx.Module):
    """How a period's tonnes are shared: which drawpoints may draw, with what
    weights, and any cap of the strategy's own."""

    def eligible(self, control: DrawControl, state: DrawControlState) -> Array:
        """Drawpoints that may draw this period (opened; not closed)."""
        return control.open_period <= state.period

    def weights(self, control, state, request) -> Array:
        """Share weights (D,) (>= 0)."""
        return jnp.ones_like(state.drawn_t)

    def share(self, total, weights, cap, control, state, eligible):
        """The period's ``total`` shared under ``cap`` (D,), each drawpoint's room
        under its rate and HOD limit: weighted water-filling (:func:`waterfill`).
        Returns ``(tonnes (D,), strategy_cap (D,))``: the cap the strategy's own
        rule put on each drawpoint (inf: none), for the report's ``limit``."""
        return waterfill(total, weights, cap), jnp.full_like(cap, jnp.inf)


class Uniform(AbstractStrategy):
    """Equal shares over every drawpoint from the first period (``open_period``
    ignored): uniform draw."""

    def eligible(self, control, state):
        return jnp.ones(state.drawn_t.shape, bool)


class Sequenced(AbstractStrategy):
    """Equal shares over the drawpoints opened so far: drawpoint d may draw from
    period ``DrawControl.open_period[d]`` (sequenced opening)."""


class UniformityBand(AbstractStrategy):
    """Sequenced opening, equal shares, and a uniformity band: at the end of the
    period no live drawpoint that advanced has a HOD more than ``band_m`` above
    a live neighbour's (passes of the allocation; module docstring). The band
    does not cap the advance: neighbours advance together until a maximum rate
    or HOD limit holds one of them back. A neighbour counts while it is open and
    not closed.

    Attributes:
        band_m: the band, m (> 0).
        neighbours: ``(D, D)`` boolean adjacency, made symmetric
            (:func:`jaxcave.planning.neighbours_within`).
        max_passes: most allocation passes per period (static).
    """

    band_m: Array
    neighbours: Array
    max_passes: int = eqx.field(static=True, default=4096)

    def __init__(self, band_m: ArrayLike, neighbours: ArrayLike, max_passes=4096):
        band = np.asarray(band_m) if not isinstance(band_m, jax.core.Tracer) else None
        if band is not None and not np.all(band > 0):
            raise ValueError(f"band_m: expected a band > 0 m, got {band_m!r}")
        self.band_m = jnp.asarray(band_m)
        nb = np.asarray(neighbours, bool)
        if nb.ndim != 2 or nb.shape[0] != nb.shape[1]:
            raise ValueError(f"neighbours: expected (D, D) booleans, got {nb.shape}")
        nb = nb & ~np.eye(nb.shape[0], dtype=bool)
        self.neighbours = jnp.asarray(nb | nb.T)  # the band is symmetric
        if int(max_passes) < 1:
            raise ValueError(f"max_passes: expected >= 1, got {max_passes!r}")
        self.max_passes = int(max_passes)

    def _room(self, control, drawn, live):
        """Band room (D,) t from the HODs of ``drawn`` (inf: no live neighbour)."""
        tpm = control.tonnes_per_m
        hod = drawn / tpm
        big = jnp.asarray(jnp.inf, hod.dtype)
        edge = self.neighbours & live[None, :]
        low = jnp.min(jnp.where(edge, hod[None, :], big), axis=1)
        return jnp.maximum((low + self.band_m - hod) * tpm, 0.0)

    def share(self, total, weights, cap, control, state, eligible):
        live = eligible & ~_closed(control, state)
        w = jnp.where(live, weights, 0.0)
        total = jnp.maximum(total, 0.0)
        tol = 1e-13 * (total + 1.0)

        def cond(c):
            given, left, n, placed = c
            return (left > tol) & (placed > tol) & (n < self.max_passes)

        def body(c):
            given, left, n, _ = c
            room = self._room(control, state.drawn_t + given, live)
            x = waterfill(left, w, jnp.minimum(cap - given, room))
            placed = jnp.sum(x)
            return given + x, left - placed, n + 1, placed

        zero = jnp.zeros_like(state.drawn_t)
        inf = jnp.asarray(jnp.inf, total.dtype)
        given, left, _, _ = jax.lax.while_loop(
            cond, body, (zero, total, jnp.int32(0), inf)
        )
        # the band binds where a drawpoint below its other caps has no band room
        room = self._room(control, state.drawn_t + given, live)
        bound = live & (given < cap * (1 - 1e-12)) & (room <= tol) & (left > tol)
        return given, jnp.where(bound, given, jnp.inf)


class Scheduled(AbstractStrategy):
    """Shares in proportion to the requested split of the period (the target
    passed as a ``(D,)`` vector, e.g. a schedule row): tonnes refused at one
    drawpoint go first to the others asked for tonnes in the same period, then
    are carried, and carried tonnes are shared by the next period's requests (a
    period that requests nothing places nothing). A drawpoint may draw from its
    ``open_period`` (:func:`open_periods_from_schedule`)."""

    def weights(self, control, state, request):
        return jnp.maximum(request, 0.0)


def _closed(control, state):
    full = state.drawn_t >= control.hod_limit_m * control.tonnes_per_m
    return full | state.closed


class DrawControl(eqx.Module):
    """Limits and strategy of the draw-control rule (a pytree: vmap/grad pass).

    Attributes:
        hod_limit_m: height-of-draw limit per drawpoint, m (> 0; ``inf``: none).
        tonnes_per_m: tonnes per metre of HOD per drawpoint (tributary area x
            in-situ density), t/m (> 0).
        max_rate_t: most tonnes a drawpoint may get in one period (> 0; ``inf``:
            none).
        open_period: first period each drawpoint may draw (int; sequenced
            opening; :class:`Uniform` ignores it).
        strategy: an :class:`AbstractStrategy`.
    """

    hod_limit_m: Array
    tonnes_per_m: Array
    max_rate_t: Array
    open_period: Array
    strategy: AbstractStrategy

    def __init__(
        self,
        hod_limit_m: ArrayLike,
        tonnes_per_m: ArrayLike,
        max_rate_t: ArrayLike = np.inf,
        open_period: ArrayLike | None = None,
        strategy: AbstractStrategy | None = None,
    ):
        tpm = np.asarray(tonnes_per_m, float)
        D = tpm.shape[0] if tpm.ndim else None
        if D is None:
            raise ValueError("tonnes_per_m: expected one value per drawpoint (D,)")
        for name, v, ok, what in (
            ("tonnes_per_m", tpm, lambda a: a > 0, "> 0 t/m"),
            ("hod_limit_m", np.asarray(hod_limit_m, float), lambda a: a > 0, "> 0 m"),
            ("max_rate_t", np.asarray(max_rate_t, float), lambda a: a > 0, "> 0 t"),
        ):
            a = np.broadcast_to(v, (D,)) if v.ndim == 0 else v
            if a.shape != (D,):
                raise ValueError(f"{name}: expected ({D},) values, got {a.shape}")
            bad = ~ok(a)
            if np.any(bad):
                raise ValueError(f"{name}: expected {what}, got {a[bad][:3]}")
        op = np.zeros(D, np.int64) if open_period is None else np.asarray(open_period)
        if op.shape != (D,) or not np.issubdtype(op.dtype, np.integer):
            raise ValueError(
                f"open_period: expected ({D},) integer periods, got {op.shape} "
                f"{op.dtype}"
            )
        strategy = Uniform() if strategy is None else strategy
        if not isinstance(strategy, AbstractStrategy):
            raise ValueError(
                f"strategy: expected Uniform(), Sequenced(), UniformityBand(...) or "
                f"Scheduled(), got {strategy!r}"
            )
        if isinstance(strategy, UniformityBand) and strategy.neighbours.shape != (
            D,
            D,
        ):
            raise ValueError(
                f"strategy.neighbours: expected ({D}, {D}), got "
                f"{strategy.neighbours.shape}"
            )
        dt = jnp.asarray(1.0).dtype
        self.tonnes_per_m = jnp.asarray(tpm, dt)
        self.hod_limit_m = jnp.broadcast_to(jnp.asarray(hod_limit_m, dt), (D,))
        self.max_rate_t = jnp.broadcast_to(jnp.asarray(max_rate_t, dt), (D,))
        self.open_period = jnp.asarray(op, jnp.int32)
        self.strategy = strategy

    @property
    def n_drawpoints(self) -> int:
        return int(self.tonnes_per_m.shape[0])


class DrawControlState(eqx.Module):
    """State of the rule between periods.

    Attributes:
        drawn_t: tonnes given so far per drawpoint (D,).
        carried_t: tonnes refused by the limits and not yet given ().
        closed: drawpoints closed by the simulator's feedback (exhausted) (D,).
        period: index of the next period ().
    """

    drawn_t: Array
    carried_t: Array
    closed: Array
    period: Array


class DrawInfo(eqx.Module):
    """What the rule did in one period.

    Attributes:
        tonnes: tonnes given per drawpoint (D,).
        target_t: the period's target (its sum for a vector target) ().
        carried_in_t: tonnes carried into the period ().
        carried_t: tonnes carried out of the period (refused) ().
        cap_t: each drawpoint's room this period (D,).
        limit: what bound each drawpoint (:data:`LIMIT_NAMES` index) (D,).
        hod_m: HOD after the period, by tonnes given (D,).
    """

    tonnes: Array
    target_t: Array
    carried_in_t: Array
    carried_t: Array
    cap_t: Array
    limit: Array
    hod_m: Array


def init_draw_control(control: DrawControl, drawn_t: ArrayLike | None = None):
    """The rule's state before the first period (optionally with tonnes already
    drawn per drawpoint)."""
    D = control.n_drawpoints
    dt = control.tonnes_per_m.dtype
    d = jnp.zeros((D,), dt) if drawn_t is None else jnp.asarray(drawn_t, dt)
    return DrawControlState(
        drawn_t=d,
        carried_t=jnp.zeros((), dt),
        closed=jnp.zeros((D,), bool),
        period=jnp.zeros((), jnp.int32),
    )


def waterfill(total: ArrayLike, weights: ArrayLike, cap: ArrayLike) -> Array:
    """``x_d = min(cap_d, lambda w_d)`` with ``sum x = min(total, sum_{w>0} cap)``:
    weighted shares of ``total`` under caps, exact (sort of the saturation
    levels ``cap_d / w_d``). Drawpoints of weight 0 get nothing. Pure, jit-able."""
    w = jnp.asarray(weights)
    c = jnp.maximum(jnp.asarray(cap, w.dtype), 0.0)
    T = jnp.maximum(jnp.asarray(total, w.dtype), 0.0)
    pos = w > 0
    ws = jnp.where(pos, w, 0.0)
    cs = jnp.where(pos, c, 0.0)
    r = jnp.where(pos, cs / jnp.where(pos, ws, 1.0), jnp.inf)
    order = jnp.argsort(r)
    rs, wo, co = r[order], ws[order], cs[order]
    zero = jnp.zeros((1,), w.dtype)
    c_below = jnp.concatenate([zero, jnp.cumsum(co)[:-1]])  # caps saturated before k
    w_tail = jnp.sum(wo) - jnp.concatenate([zero, jnp.cumsum(wo)[:-1]])
    ok_tail = w_tail > 0
    lam = jnp.where(ok_tail, (T - c_below) / jnp.where(ok_tail, w_tail, 1.0), jnp.inf)
    lam = jnp.where(jnp.isnan(lam), jnp.inf, lam)
    fits = ok_tail & (lam <= rs)
    lam_star = jnp.where(jnp.any(fits), lam[jnp.argmax(fits)], jnp.inf)
    return jnp.where(pos, jnp.minimum(cs, lam_star * ws), 0.0)


def draw_rule(
    target: ArrayLike, state: DrawControlState, control: DrawControl
) -> tuple[Array, DrawControlState, DrawInfo]:
    """One period of draw control (pure; jit, vmap, scan).

    Args:
        target: the period's target tonnes: a scalar total, or a ``(D,)``
            requested split (its sum is the total; :class:`Scheduled` shares by
            it, the other strategies only use the sum).
        state: the rule's state (:func:`init_draw_control`).
        control: limits and strategy.

    Returns:
        ``(tonnes (D,), next_state, info)``. Every drawpoint's tonnes are within
        its max rate, its HOD limit and its band; ``info.target_t +
        info.carried_in_t == sum(tonnes) + info.carried_t``.
    """
    dt = control.tonnes_per_m.dtype
    tgt = jnp.asarray(target, dt)
    D = control.n_drawpoints
    if tgt.ndim == 0:
        request = jnp.full((D,), tgt / D)
    elif tgt.shape == (D,):
        request = tgt
    else:
        raise ValueError(f"target: expected a scalar or ({D},) tonnes, got {tgt.shape}")
    total_target = jnp.sum(request) if tgt.ndim else tgt
    st = control.strategy
    opened = st.eligible(control, state)
    closed = _closed(control, state)
    elig = opened & ~closed
    hod_room = jnp.maximum(
        control.hod_limit_m * control.tonnes_per_m - state.drawn_t, 0.0
    )
    other = jnp.where(elig, jnp.minimum(control.max_rate_t, hod_room), 0.0)
    w = jnp.where(elig, st.weights(control, state, request), 0.0)
    total = total_target + state.carried_t
    given, band = st.share(total, w, other, control, state, elig)
    cap = jnp.minimum(other, band)
    carried = total - jnp.sum(given)
    # what bound each drawpoint: the smallest of its caps, where it is saturated
    sat = given >= cap * (1.0 - 1e-12)
    which = jnp.argmin(jnp.stack([control.max_rate_t, hod_room, band]), axis=0)
    limit = jnp.where(sat & (cap < jnp.inf), which + 1, 0)
    limit = jnp.where(closed, 4, jnp.where(~opened, 5, limit)).astype(jnp.int32)
    drawn = state.drawn_t + given
    nxt = DrawControlState(drawn, carried, state.closed, state.period + 1)
    info = DrawInfo(
        tonnes=given,
        target_t=total_target,
        carried_in_t=state.carried_t,
        carried_t=carried,
        cap_t=cap,
        limit=limit,
        hod_m=drawn / control.tonnes_per_m,
    )
    return given, nxt, info


def plan_schedule(
    targets: ArrayLike, control: DrawControl, state: DrawControlState | None = None
) -> tuple[Array, DrawInfo, DrawControlState]:
    """The rule over periods (``lax.scan``): the open-loop draw plan.

    Args:
        targets: ``(P,)`` totals or ``(P, D)`` requested splits.
        control: limits and strategy.
        state: start state (default :func:`init_draw_control`).

    Returns:
        ``(schedule (P, D), info stacked over P, final state)``; what is still
        carried at the end is ``final_state.carried_t``.
    """
    st0 = init_draw_control(control) if state is None else state
    tg = jnp.asarray(targets, control.tonnes_per_m.dtype)

    def body(s, t):
        given, s, info = draw_rule(t, s, control)
        return s, info

    final, info = jax.lax.scan(body, st0, tg)
    return info.tonnes, info, final


def controlled_scan(
    flow_state: FlowState,
    targets: ArrayLike,
    params: FlowParams,
    control: DrawControl,
    *,
    key: jax.Array,
    state: DrawControlState | None = None,
    backend: str = "jax",
) -> tuple[tuple[FlowState, DrawControlState], tuple[PeriodRecord, DrawInfo]]:
    """The rule and the flow simulator in one ``lax.scan`` (closed loop; pure).

    Each period the rule gives tonnes from its state, :func:`jaxcave.flow.run_period`
    draws them, and a drawpoint the simulator reports exhausted (its column
    cannot deliver) is closed: the tonnes it still owes are taken back from the
    flow state into the rule's carried tonnes, so ``sum(targets) ==
    drawn + flow owed + carried`` at every period.

    Args:
        flow_state: from :func:`jaxcave.flow.init_state`.
        targets: ``(P,)`` or ``(P, D)`` as :func:`plan_schedule`.
        params: flow parameters.
        control: limits and strategy.
        key: the run's key (as :func:`jaxcave.flow.simulate_scan`).
        state: the rule's start state.
        backend: see :func:`jaxcave.flow.run_period`.

    Returns:
        ``((flow_state, rule_state), (records, infos))`` stacked over periods.
    """
    st0 = init_draw_control(control) if state is None else state
    tg = jnp.asarray(targets, control.tonnes_per_m.dtype)

    def body(carry, t):
        fs, cs = carry
        given, cs, info = draw_rule(t, cs, control)
        fs, rec = run_period(fs, given.astype(fs.owed.dtype), params, key=key,
                             backend=backend)  # fmt: skip
        back = jnp.where(rec.exhausted, jnp.maximum(fs.owed, 0.0), 0.0)
        fs = eqx.tree_at(lambda x: x.owed, fs, fs.owed - back)
        back = back.astype(cs.drawn_t.dtype)
        cs = DrawControlState(
            drawn_t=cs.drawn_t - back,
            carried_t=cs.carried_t + jnp.sum(back),
            closed=cs.closed | rec.exhausted,
            period=cs.period,
        )
        info = eqx.tree_at(
            lambda i: (i.carried_t, i.hod_m),
            info,
            (cs.carried_t, cs.drawn_t / control.tonnes_per_m),
        )
        return (fs, cs), (rec, info)

    return jax.lax.scan(body, (flow_state, st0), tg)


def open_periods_from_schedule(schedule: ArrayLike) -> np.ndarray:
    """First period in which each drawpoint of a ``(P, D)`` schedule draws
    (``P`` for one that never does): the opening sequence of the schedule."""
    s = np.asarray(schedule, float)
    has = s > 0
    first = np.argmax(has, axis=0)
    return np.where(has.any(axis=0), first, s.shape[0]).astype(np.int64)
