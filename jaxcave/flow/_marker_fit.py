"""Fit the flow rule's n (and search the void threshold) to a marker trial.

Kept apart from :mod:`jaxcave.flow._markers` because it rests on the flow's
score-function gradient estimator ``jaxcave.flow.expected_grad(loss, params, keys,
block_model, drawpoints, schedule, ...) -> (mean loss, gradient, standard error)``,
which switches ``FlowParams.score`` on for its runs (the fit's last ensemble, which
estimates no gradient, runs without it).

Method of moments: the statistic of a run is the **lateral reach** of the
recoveries, the mean over the installed markers of the plan distance (in cells)
from each recovered marker to the drawpoint that drew it (0 for markers not
recovered). A wider flow (smaller n) recovers markers from further away, so its
expectation falls with n. The fit solves ``E_n[S] = S_observed`` by Newton steps
with ``E_n[S]`` and ``dE_n[S]/dn`` from ``expected_grad`` (common random numbers: the
same keys at every n). The standard error of the fitted n combines the trial's own
variability (one realisation of S, whose variance is estimated by the replicates'
spread at the fit) and the ensemble's: ``sd(S) sqrt(1 + 1/R) / |dE[S]/dn|``, the
slope the inverse-variance weighted mean of the gradient estimates near the fit. The
threshold (an integer, no gradient) is searched: the one whose fitted n also
matches the observed recovered fraction best is kept.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ._markers import marker_recovery
from ._model import FlowParams
from ._state import replicate_axes

__all__ = ["MarkerFit", "lateral_reach", "fit_recoveries"]


@dataclasses.dataclass(frozen=True)
class MarkerFit:
    """Result of :func:`fit_recoveries`.

    Attributes:
        n, n_se: the fitted distance exponent and its standard error.
        threshold: the void threshold with the smallest fitted loss.
        loss: the threshold criterion at the fit: the squared mismatch of the
            recovered fraction over its replicate variance.
        converged: the ensemble's mean statistic is within two standard errors of
            the observed one at the fit.
        history: ``(threshold, n, E[S], dE[S]/dn, its standard error)`` per
            Newton step.
        by_threshold: ``{threshold: (n, n_se, loss)}``.
    """

    n: float
    n_se: float
    threshold: int
    loss: float
    converged: bool
    history: tuple
    by_threshold: dict


def lateral_reach(cell_ids, drawpoints, geometry_shape):
    """The statistic ``S(state, history)`` of the fit (module docstring)."""
    nx, ny, nz = geometry_shape
    cid = np.asarray(cell_ids)
    i, rem = np.divmod(cid, ny * nz)
    j = rem // nz
    centre = np.array(
        [np.mean([(a, b) for a, b, _ in fp], axis=0) for fp in drawpoints.cells]
    )  # (D, 2) plan centre of each footprint
    dist = np.hypot(i[:, None] - centre[None, :, 0], j[:, None] - centre[None, :, 1])
    dist = jnp.asarray(dist)  # (K, D)
    cidj = jnp.asarray(cid)

    def stat(state, history):
        r = marker_recovery(state, cidj)
        d = jnp.take_along_axis(dist, jnp.maximum(r["drawpoint"], 0)[:, None], 1)[:, 0]
        return jnp.mean(jnp.where(r["recovered"], d, 0.0).astype(dist.dtype))

    return stat


def fit_recoveries(
    block_model,
    drawpoints,
    schedule,
    cell_ids,
    observed,
    *,
    keys: jax.Array,
    n0: float = 4.0,
    m: float = 0.0,
    thresholds=(1,),
    n_bounds=(0.5, 20.0),
    steps: int = 8,
    backend: str = "jax",
    order: str = "sequential",
) -> MarkerFit:
    """Fit n to a marker trial for each void threshold (module docstring).

    Args:
        block_model, drawpoints, schedule: the mine, as :func:`jaxcave.flow.simulate`.
        cell_ids: ``(K,)`` flow cell ids of the installed markers
            (``jaxcave.io.MarkerTable.cell_ids``).
        observed: the recoveries (``jaxcave.io.RecoveryTable`` or the output of
            :func:`jaxcave.flow.synthetic_recoveries`).
        keys: ``(R,)`` keys (R >= 2), used at every n (common random numbers).
        n0: starting n; m: the fixed d50 exponent.
        thresholds: void thresholds searched (an integer has no gradient).
        n_bounds: n is kept inside these.
        steps: Newton steps per threshold.
        backend: the flow kernel.
        order: the processing order of the voids (``FlowParams.order``; the
            default, ``"sequential"``, is ``FlowParams``' own).

    Returns:
        :class:`MarkerFit` (``loss``: the squared standardised mismatch of the
        recovered fraction at the fit, the threshold criterion).
    """
    from ._grad import expected_grad
    from ._simulate import simulate_ensemble

    cid = np.asarray(cell_ids)
    rec = np.asarray(observed.recovered, bool)
    dp = np.asarray(observed.drawpoint)
    nx, ny, nz = block_model.shape
    stat = lateral_reach(cid, drawpoints, (nx, ny, nz))
    # the observed statistic, by the same formula
    i, rem = np.divmod(cid, ny * nz)
    j = rem // nz
    centre = np.array(
        [np.mean([(a, b) for a, b, _ in fp], axis=0) for fp in drawpoints.cells]
    )
    d_obs = np.hypot(i - centre[np.maximum(dp, 0), 0], j - centre[np.maximum(dp, 0), 1])
    s_obs = float(np.mean(np.where(rec, d_obs, 0.0)))
    R = keys.shape[0]
    lo, hi = (float(v) for v in n_bounds)
    hist, by = [], {}

    def vm(sts):  # the shared parcel tables have no replicate axis
        one = lambda s: marker_recovery(s, jnp.asarray(cid))  # noqa: E731
        return jax.vmap(one, in_axes=(replicate_axes(sts),))(sts)

    for thr in thresholds:
        n = float(n0)
        for _ in range(steps + 1):
            S, g, se = expected_grad(
                stat,
                FlowParams(n, m, thr, order=order),
                keys,
                block_model,
                drawpoints,
                schedule,
                backend=backend,
            )
            S, gn, sen = float(S), float(g.n), float(se.n)
            hist.append((thr, n, S, gn, sen))
            if not gn < 0:  # the statistic must fall with n
                break
            n_new = float(np.clip(n + np.clip((s_obs - S) / gn, -3.0, 3.0), lo, hi))
            if abs(n_new - n) < 1e-2:
                n = n_new
                break
            n = n_new
        # spread of S and the recovered fraction at the fit
        sts, h = simulate_ensemble(
            block_model,
            drawpoints,
            schedule,
            FlowParams(n, m, thr, order=order),
            keys=keys,
            backend=backend,
            progress=False,
        )
        s_rep = np.asarray(jax.vmap(stat, in_axes=(replicate_axes(sts), 0))(sts, h))
        frac = np.asarray(vm(sts)["recovered"]).mean(axis=1)
        # dE[S]/dn at the fit: the inverse-variance weighted mean of the gradient
        # estimates within 1.5 of it (one estimate alone is too noisy to divide by)
        near = [h for h in hist if h[0] == thr and abs(h[1] - n) <= 1.5]
        w = np.array([1.0 / max(h[4], 1e-12) ** 2 for h in near])
        slope = float(np.sum(w * np.array([h[3] for h in near])) / np.sum(w))
        n_se = (
            float(np.std(s_rep, ddof=1) * np.sqrt(1 + 1 / R) / abs(slope))
            if slope < 0
            else float("nan")
        )
        crit = float((frac.mean() - rec.mean()) ** 2 / max(np.var(frac, ddof=1), 1e-12))
        conv = abs(s_rep.mean() - s_obs) < 2 * np.std(s_rep, ddof=1) / np.sqrt(R)
        by[thr] = (n, n_se, crit, bool(conv))
    thr = min(by, key=lambda k: by[k][2])
    n, n_se, L, conv = by[thr]
    return MarkerFit(
        n=n,
        n_se=n_se,
        threshold=thr,
        loss=L,
        converged=conv,
        history=tuple(hist),
        by_threshold={k: v[:3] for k, v in by.items()},
    )
