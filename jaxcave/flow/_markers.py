"""Simulated marker recovery and its agreement with a marker trial.

A marker installed in a block is that block's parcel (marker = cell id), so the
simulated recovery of a marker is read off the extraction log: the drawpoint that
drew the parcel and the tonnes drawn from that drawpoint up to and including it.
:func:`marker_recovery` is pure JAX (vmap it over the replicate states of an
ensemble); :func:`recovery_metrics` compares an ensemble with the observed
recoveries (``jaxcave.io.read_recoveries_csv``).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._state import FlowState

__all__ = ["marker_recovery", "recovery_metrics", "synthetic_recoveries"]


def marker_recovery(state: FlowState, cell_ids: jax.Array) -> dict[str, jax.Array]:
    """Where and when each marker was drawn in one run (pure; jit/vmap).

    Args:
        state: the final state of a run.
        cell_ids: ``(K,)`` flow cell ids of the marked blocks.

    Returns:
        dict of ``(K,)`` arrays: ``recovered`` (bool), ``drawpoint`` (index, -1 not
        drawn), ``tonnes`` (tonnes drawn from that drawpoint up to and including
        the marker's parcel; NaN not drawn), ``order`` (position in the log, -1).
    """
    g = state.geometry
    L, D = g.log_capacity, g.n_drawpoints
    N = g.nx * g.ny * g.nz
    pos = jnp.arange(L, dtype=jnp.int32)
    valid = (pos < state.log_count) & (state.log_marker >= 0)
    mk = jnp.maximum(state.log_marker, 0)
    t = jnp.where(valid, state.parcel_density[mk] * (g.cell_size**3 / 1000.0), 0.0)
    d = jnp.where(valid, state.log_drawpoint, D)
    # tonnes drawn per drawpoint up to each log entry: cumsum within drawpoints
    order = jnp.argsort(d, stable=True)  # log order kept within each drawpoint
    c = jnp.cumsum(t[order])
    ds = d[order]
    first = jnp.searchsorted(ds, ds, side="left")
    before = jnp.where(first > 0, c[jnp.maximum(first - 1, 0)], 0.0)
    cum = jnp.zeros_like(c).at[order].set(c - before)
    where = jnp.full((N + 1,), -1, jnp.int32).at[jnp.where(valid, mk, N)].set(pos)
    q = where[jnp.asarray(cell_ids)]
    rec = q >= 0
    qc = jnp.maximum(q, 0)
    return dict(
        recovered=rec,
        drawpoint=jnp.where(rec, state.log_drawpoint[qc], -1),
        tonnes=jnp.where(rec, cum[qc], jnp.nan),
        order=q,
    )


def recovery_metrics(simulated: dict, observed) -> dict:
    """Agreement of simulated recoveries (an ensemble) with a marker trial.

    Args:
        simulated: :func:`marker_recovery` output with a leading replicate axis
            ``(R, K)`` (or ``(K,)`` for one run).
        observed: a :class:`jaxcave.io.RecoveryTable` (or any object with
            ``recovered``, ``drawpoint``, ``tonnes`` arrays ``(K,)``).

    Returns:
        dict: ``recovered_fraction_observed``; ``recovered_fraction_simulated``
        (replicate mean) and its standard error ``..._se``;
        ``drawpoint_match_rate``: of the observed recoveries, the fraction that a
        replicate recovers at the same drawpoint (mean over replicates, ``_se``);
        ``tonnage_error_mae_t`` / ``tonnage_error_rmse_t`` /
        ``tonnage_error_bias_t`` (simulated minus observed) over the
        (replicate, marker) pairs recovered at the observed drawpoint, and their
        count ``tonnage_pairs``; per marker ``p_match`` (fraction of replicates
        recovering it at the observed drawpoint) and ``p_recovered``.
    """
    rec = np.atleast_2d(np.asarray(simulated["recovered"], bool))
    dp = np.atleast_2d(np.asarray(simulated["drawpoint"]))
    ton = np.atleast_2d(np.asarray(simulated["tonnes"], float))
    R, K = rec.shape
    o_rec = np.asarray(observed.recovered, bool)
    o_dp = np.asarray(observed.drawpoint)
    o_t = np.asarray(observed.tonnes, float)
    if o_rec.shape != (K,):
        raise ValueError(
            f"observed: {o_rec.shape[0]} markers, simulated: {K}; expected the same"
        )
    se = lambda x: float(np.std(x, ddof=1) / np.sqrt(len(x))) if len(x) > 1 else np.nan  # noqa: E731
    frac = rec.mean(axis=1)
    match = rec & (dp == o_dp[None]) & o_rec[None]
    n_obs = int(o_rec.sum())
    per_rep = match.sum(axis=1) / max(n_obs, 1)
    err = np.where(match, ton - o_t[None], np.nan)
    e = err[np.isfinite(err)]
    return {
        "markers": K,
        "replicates": R,
        "recovered_fraction_observed": float(o_rec.mean()) if K else np.nan,
        "recovered_fraction_simulated": float(frac.mean()),
        "recovered_fraction_simulated_se": se(frac),
        "drawpoint_match_rate": float(per_rep.mean()) if n_obs else np.nan,
        "drawpoint_match_rate_se": se(per_rep) if n_obs else np.nan,
        "tonnage_pairs": int(e.size),
        "tonnage_error_mae_t": float(np.abs(e).mean()) if e.size else np.nan,
        "tonnage_error_rmse_t": float(np.sqrt((e**2).mean())) if e.size else np.nan,
        "tonnage_error_bias_t": float(e.mean()) if e.size else np.nan,
        "p_match": match.mean(axis=0),
        "p_recovered": rec.mean(axis=0),
    }


class _Observed:
    def __init__(self, recovered, drawpoint, tonnes):
        self.recovered, self.drawpoint, self.tonnes = recovered, drawpoint, tonnes


def synthetic_recoveries(state: FlowState, cell_ids) -> _Observed:
    """The marker trial a mine would record from one simulated run: observed
    ``recovered``, ``drawpoint``, ``tonnes`` (numpy, ``(K,)``), for synthetic
    tests where the truth (the run's parameters) is known."""
    r = jax.tree.map(np.asarray, marker_recovery(state, jnp.asarray(cell_ids)))
    return _Observed(r["recovered"], r["drawpoint"], r["tonnes"])
