"""The stochastic draw count (``FlowParams(draw_count="bernoulli")``).

With the default count a drawpoint draws while it owes at least half a cell, so the
cells drawn are a step function of the scheduled tonnes and every output of the flow
is piecewise constant in them. The Bernoulli count makes the number of cells random
with the tonnes as its mean: at the start of a period drawpoint d owes ``T = owed +
tonnes`` (the tonnes it could not draw before, plus this period's), the tonnes of its
next cell are ``c`` (its first granular footprint cell in turn, the cell the kernel
draws first; the last cell seen if it has none), ``x = T / c`` and

    N = floor(x) + B,   B ~ Bernoulli(x - floor(x)),

so E[N c] = T. The kernel is then run owing ``N c`` tonnes and no new tonnes: it
draws whole cells while it owes at least half a cell, i.e. exactly N cells when its
column's cells all weigh c (and it is not blocked), so mass is conserved as in any
run. The remainder ``T - N c`` (mean 0) is not carried; what the drawpoint could not
draw is, as always.

The count's log-probability has the derivative in this period's tonnes

    d/dt log P(N) = (1/c) / frac        if B = 1,
                    -(1/c) / (1 - frac) if B = 0,    frac = x - floor(x),

(the kernel's other random choices do not depend on t, and c and the carried owed
are functions of the run so far, not of this period's tonnes), which the period
records as ``PeriodRecord.schedule_score`` for :func:`jaxcave.flow.schedule_grad`.
At ``frac = 0`` (tonnes owed a whole number of cells) the count is certain and the
term is 0: the expected outcome has a kink there (docs/flow.md).

Randomness: ``uniform(fold_in(fold_in(key, period), COUNT_STREAM), (D,))``, a stream
of its own (the kernels' rounds and sweeps fold in small counters; the native seed is
the period key's bits), so the key still decides the whole run.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ._state import ROCK, FlowState

__all__ = [
    "COUNT_STREAM",
    "bernoulli_count",
    "draw_bernoulli_count",
    "next_cell_tonnes",
]

#: The counter folded into the period's key for the count's uniforms: far above any
#: round or sweep index a period reaches.
COUNT_STREAM = 2**31 - 1


def next_cell_tonnes(state: FlowState) -> jax.Array:
    """Tonnes of the cell each drawpoint draws next (D,): its first granular
    footprint cell in turn from ``emit_count`` (as both kernels choose it), or
    ``ref_tonnes`` (the last cell seen) when it has none."""
    geo = state.geometry
    fc = state.dp_cells  # (D, F), -1 padding
    gm = jnp.where(fc >= 0, state.grid[jnp.maximum(fc, 0)], ROCK)
    F = geo.footprint
    frot = (state.emit_count[:, None] + jnp.arange(F, dtype=jnp.int32)[None, :]) % F
    isg = jnp.take_along_axis(gm, frot, axis=1) >= 0
    fsel = jnp.take_along_axis(frot, jnp.argmax(isg, axis=1)[:, None], axis=1)[:, 0]
    mk = jnp.take_along_axis(gm, fsel[:, None], axis=1)[:, 0]
    dt = state.parcel_density.dtype
    t = state.parcel_density[jnp.maximum(mk, 0)].astype(dt) * (
        geo.cell_size**3 / 1000.0
    )
    return jnp.where(jnp.any(isg, axis=1), t, state.ref_tonnes.astype(dt))


def bernoulli_count(owed: jax.Array, cell_tonnes: jax.Array, u: jax.Array):
    """The count ``N = floor(x) + [u < x - floor(x)]``, ``x = max(owed, 0) /
    cell_tonnes``, and its score ``d/d owed log P(N)`` (module docstring).

    Args:
        owed: tonnes owed per drawpoint (D,).
        cell_tonnes: tonnes of each drawpoint's next cell, > 0 (D,).
        u: uniforms in [0, 1) (D,).

    Returns:
        ``(N, score)``: the cells to draw (float, whole numbers) and the score
        in 1/tonnes (0 where the count is certain).
    """
    x = jnp.maximum(owed, 0.0) / cell_tonnes
    k = jnp.floor(x)
    frac = x - k
    up = u < frac
    certain = frac <= 0.0
    safe_f = jnp.where(certain, 0.5, frac)
    score = jnp.where(up, 1.0 / safe_f, -1.0 / (1.0 - safe_f)) / cell_tonnes
    return k + up.astype(x.dtype), jnp.where(certain, 0.0, score)


def draw_bernoulli_count(state: FlowState, tonnes: jax.Array, key: jax.Array):
    """The state owing ``N c`` tonnes per drawpoint instead of ``owed + tonnes``
    (module docstring), and the period's schedule score (D,). The kernel is then
    run with zero new tonnes."""
    dt = state.parcel_density.dtype
    c = next_cell_tonnes(state)
    kc = jax.random.fold_in(jax.random.fold_in(key, state.period), COUNT_STREAM)
    u = jax.random.uniform(kc, c.shape, dt)
    n, score = bernoulli_count(state.owed.astype(dt) + tonnes.astype(dt), c, u)
    st = eqx.tree_at(lambda s: s.owed, state, (n * c).astype(state.owed.dtype))
    return st, score
