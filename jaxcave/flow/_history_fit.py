"""Fit the flow rule's n and m (and search the void threshold) to a drawpoint history.

The statistics are the history's own numbers: the dilution (% of the tonnes drawn
that is diluent) and/or the tonnage-weighted grade of each drawpoint in each period
of the fitted periods, every (period, drawpoint, quantity) measured being one entry
``y_k``. The fit solves ``min_theta sum_k w_k (y_k - E_theta[S_k])^2`` by
Gauss-Newton steps in ``theta = (n, m)``:

* ``E_theta[S_k]`` and the Jacobian ``dE[S_k]/d(n, m)`` come from one ensemble per
  step: every replicate's statistics and its score (``FlowState.score``) combined by
  :func:`jaxcave.flow.score_function_estimate`, the estimator of
  :func:`jaxcave.flow.expected_grad`, column by column (the same numbers as one
  ``expected_grad`` call per entry with the same keys, for one ensemble instead of
  K). The same keys at every step (common random numbers).
* ``w_k = 1 / (Var S_k + floor)``: the ensemble's variance of the entry (the history
  is one realisation of it); the floor, a hundredth of the mean variance, keeps an
  entry the ensemble never varies at (no diluent yet) from an infinite weight.
* Standard errors by the sandwich ``A Sigma A^T (1 + 1/R)``, ``A = (J^T W J)^-1 J^T
  W`` and ``Sigma`` the ensemble covariance of the statistics at the fit: the
  history's own spread (one draw of S) and the ensemble mean's (1/R). The noise of
  the estimated Jacobian is not propagated.

**Identification.** A parameter the statistics do not depend on cannot be estimated:
m when every cell has the same d50 (Eq. 4's d50 term is then a constant factor and
``d/dm log p = 0``), or n or m where the draw never reaches the diluent. At the start
of each threshold's fit the Jacobian column of each parameter is tested against its
estimator noise, ``chi2 = sum_k (J_k / se_k)^2`` over the entries with ``se_k > 0``
against the 0.999 quantile of chi-square with that many degrees of freedom (entries
share replicates, so the test is approximate); a parameter that fails is held at its
start and reported ``not identified`` with that evidence, and so is one whose
standard error at the fit is not finite. The threshold (an integer, no gradient) is
searched: the one with the smallest weighted misfit is kept.

**Convergence**: a step smaller than a fifth of each free parameter's standard error
(the step is noise); otherwise the iterate of smallest misfit is reported with
``converged = False``.
"""

from __future__ import annotations

import dataclasses
import warnings

import jax
import jax.numpy as jnp
import numpy as np
from scipy import stats as sps

from ._grad import score_function_estimate, with_score
from ._model import MAX_M, FlowParams

__all__ = ["HistoryFit", "history_statistics", "fit_history", "predict_history"]

PARAMS = ("n", "m")


@dataclasses.dataclass(frozen=True)
class HistoryFit:
    """Result of :func:`fit_history`.

    Attributes:
        n, m: the fitted (or, where not identified, held) values.
        n_se, m_se: standard errors (NaN where not identified).
        identified: ``{"n": bool, "m": bool}``; a parameter not asked for is False.
        evidence: ``{"n": (statistic, critical value, test), ...}`` of the
            identification test at the fit (module docstring).
        threshold: the void threshold chosen.
        misfit: ``sum_k w_k (y_k - E[S_k])^2 / K`` at the fit (about 1 + 1/R for a
            model that fits the history as well as its own replicates do).
        converged: the last step was below a fifth of the standard errors.
        entries: K, the measured entries fitted.
        steps: ``(threshold, n, m, misfit, step_n, step_m)`` per Gauss-Newton step.
        by_threshold: ``{threshold: (n, m, misfit, converged)}``.
        start: ``{"n": n0, "m": m0}``.
    """

    n: float
    m: float
    n_se: float
    m_se: float
    identified: dict
    evidence: dict
    threshold: int
    misfit: float
    converged: bool
    entries: int
    steps: tuple
    by_threshold: dict
    start: dict


def history_statistics(history, *, diluent, grades=None):
    """Per-period, per-drawpoint statistics of a run's history ``(..., P, D, Q)``.

    Args:
        history: a :class:`PeriodRecord` history (periods on axis -2 of tonnes).
        diluent: the diluent material id(s) (``dilution_pct``), or None for none.
        grades: ``{name: (attribute index, known-indicator index or None)}``:
            the tonnage-weighted grade (the ratio to the indicator where the grade
            has gaps: the grade of the drawn tonnes whose grade is known).

    Returns:
        ``(names, values)``: the statistic names (``"dilution_pct"`` first when
        asked) and an array with them on the last axis (NaN where nothing drawn).
    """
    t = history.tonnes
    drew = t > 0
    names, cols = [], []
    if diluent is not None:
        ids = jnp.atleast_1d(jnp.asarray(diluent))
        dt = jnp.sum(history.tonnes_by_material[..., ids], axis=-1)
        cols.append(jnp.where(drew, 100.0 * dt / jnp.where(drew, t, 1.0), jnp.nan))
        names.append("dilution_pct")
    for g, (a, known) in (grades or {}).items():
        v = history.attributes[..., a]
        if known is not None:
            k = history.attributes[..., known]
            v = jnp.where(k > 0, v / jnp.where(k > 0, k, 1.0), jnp.nan)
        cols.append(jnp.where(drew, v, jnp.nan))
        names.append(g)
    return tuple(names), jnp.stack(cols, axis=-1)


def _ensemble(bm, dps, schedule, params, keys, backend, stat):
    from ._simulate import simulate_ensemble

    st, h = simulate_ensemble(
        bm, dps, schedule, params, keys=keys, backend=backend, progress=False
    )
    return np.asarray(stat(h), float), np.asarray(st.score, float)


def _fill_nan(S):
    # a replicate that drew nothing there (an exhausted column) has no dilution:
    # it takes the mean of those that drew, so the entry keeps its replicates
    with warnings.catch_warnings():  # an entry no replicate drew: dropped later
        warnings.simplefilter("ignore", RuntimeWarning)
        mean = np.nanmean(S, axis=0)
    return np.where(np.isnan(S), mean[None], S)


def _moments(S, scores, y):
    """Mean, Jacobian (K, 2) and its SE, weights, misfit and deviations."""
    R = S.shape[0]
    est = jax.vmap(score_function_estimate, in_axes=(1, None))
    mu, J, Jse = (np.asarray(v, float) for v in est(jnp.asarray(S), scores))
    var = S.var(axis=0, ddof=1)
    floor = 1e-2 * max(float(var.mean()), 1e-300)
    w = 1.0 / (var + floor)
    r = y - mu
    misfit = float(np.sum(w * r**2) / y.size)
    return mu, J, Jse, w, r, misfit, S - S.mean(0)[None], R


def _jacobian_test(S, scores, J, Jse):
    """Per parameter ``(statistic, critical value, test)``: the larger evidence of
    two tests that the expected statistics move with it (module docstring)."""
    sd = S.std(axis=0, ddof=1)
    c = np.where(sd > 0, 1.0 / np.where(sd > 0, sd, 1.0), 0.0)
    # the standardised sum: one scalar, its SE from the same replicates (so the
    # entries' correlation is accounted for exactly); power where the entries
    # move together (dilution rises with n and with m in every period)
    _, g, gse = (np.asarray(v, float) for v in score_function_estimate(S @ c, scores))
    out = {}
    ssd = np.asarray(scores, float).std(axis=0)
    for p, name in enumerate(PARAMS):
        if ssd[p] <= 1e-9 * max(1.0, float(ssd.max())):
            # the score is 0 up to rounding in every replicate (m with one d50
            # everywhere): the expected statistics cannot depend on the parameter
            out[name] = (0.0, 3.29, "score identically 0")
            continue
        z = abs(g[p]) / gse[p] if gse[p] > 0 else 0.0
        ok = Jse[:, p] > 0
        dof = int(ok.sum())
        chi2 = float(np.sum((J[ok, p] / Jse[ok, p]) ** 2)) if dof else 0.0
        crit = float(sps.chi2.ppf(0.999, dof)) if dof else float("inf")
        # |z| > 3.29 and chi2 > its 0.999 quantile: each a 0.1 % test
        if z > 3.29 or chi2 <= crit:
            out[name] = (float(z), 3.29, "z of the standardised sum")
        else:
            out[name] = (chi2, crit, f"chi2 of the Jacobian column, {dof} dof")
    return out


def _sandwich(J, w, dev, R, free):
    Jf = J[:, free]
    H = Jf.T @ (w[:, None] * Jf)
    try:
        A = np.linalg.solve(H, (w[:, None] * Jf).T)  # (p, K)
    except np.linalg.LinAlgError:
        return None, np.full(len(free), np.nan)
    AD = A @ dev.T  # (p, R)
    cov = AD @ AD.T / (R - 1) * (1 + 1 / R)
    return A, np.sqrt(np.maximum(np.diag(cov), 0.0))


def fit_history(
    block_model,
    drawpoints,
    schedule,
    observed,
    *,
    keys: jax.Array,
    diluent=None,
    grades=None,
    n0: float = 4.0,
    m0: float = 0.0,
    fit=("n", "m"),
    thresholds=(1,),
    n_bounds=(0.5, 20.0),
    m_bounds=(0.0, 10.0),
    steps: int = 8,
    backend: str = "jax",
    order: str = "sequential",
) -> HistoryFit:
    """Fit (n, m) to the measured entries of a history (module docstring).

    Args:
        block_model, drawpoints: the mine.
        schedule: ``(P, D)`` tonnes of the periods fitted (a held-out tail is
            left off by the caller).
        observed: ``{statistic: (P, D)}`` measured values, NaN not sampled; the
            names those of :func:`history_statistics` (``"dilution_pct"`` in %,
            a grade by its name).
        keys: ``(R,)`` keys, R >= 2, the same at every step.
        diluent, grades: as :func:`history_statistics`.
        n0, m0: the start; a parameter not in ``fit`` is held there.
        fit: the parameters fitted, a subset of ``("n", "m")``.
        thresholds: void thresholds searched.
        n_bounds, m_bounds: the parameters are kept inside these.
        steps: Gauss-Newton steps per threshold.
        backend, order: the flow kernel and processing order.
    """
    fit = tuple(fit)
    if not fit or any(p not in PARAMS for p in fit):
        raise ValueError(f"fit={fit!r}: expected a non-empty subset of ('n', 'm')")
    sched = np.asarray(schedule, float)
    names = ("dilution_pct",) * (diluent is not None) + tuple(grades or {})
    missing = [q for q in observed if q not in names]
    if missing:
        raise ValueError(f"observed {missing}: no such statistic (have {names})")
    Y = np.full(sched.shape + (len(names),), np.nan)
    for q, name in enumerate(names):
        if name in observed:
            Y[..., q] = np.asarray(observed[name], float)[: sched.shape[0]]
    mask = np.isfinite(Y)
    if not mask.any():
        raise ValueError("fit_history: no measured entry in the fitted periods")
    y = Y[mask]

    def stat(h):
        return history_statistics(h, diluent=diluent, grades=grades)[1]

    R = keys.shape[0]
    bounds = {"n": tuple(map(float, n_bounds)), "m": tuple(map(float, m_bounds))}
    bounds["m"] = (max(bounds["m"][0], 0.0), min(bounds["m"][1], MAX_M))
    clip_step = {"n": 2.0, "m": 0.5}
    hist, by, results = [], {}, {}
    for thr in thresholds:
        theta = {"n": float(n0), "m": float(m0)}
        iters = []
        conv = False
        for _ in range(steps + 1):
            params = with_score(FlowParams(theta["n"], theta["m"], thr, order=order))
            S, sc = _ensemble(
                block_model, drawpoints, sched, params, keys, backend, stat
            )
            S = _fill_nan(S.reshape(R, -1)[:, mask.reshape(-1)])
            keep = np.all(np.isfinite(S), axis=0)
            mu, J, Jse, w, r, misfit, dev, _ = _moments(S[:, keep], sc, y[keep])
            # identification is local: tested again at every iterate, and the
            # parameters free to move are those whose column is significant here
            evidence = _jacobian_test(S[:, keep], sc, J, Jse)
            free = [
                p
                for p, name in enumerate(PARAMS)
                if name in fit and evidence[name][0] > evidence[name][1]
            ]
            if not free:
                iters.append(
                    (dict(theta), misfit, np.zeros(0), np.zeros(0), [], evidence)
                )
                hist.append((thr, theta["n"], theta["m"], misfit, 0.0, 0.0))
                break
            A, se = _sandwich(J, w, dev, R, free)
            delta = A @ r if A is not None else np.full(len(free), np.nan)
            iters.append((dict(theta), misfit, se, delta, free, evidence))
            step = {"n": 0.0, "m": 0.0}
            for q, p in enumerate(free):
                step[PARAMS[p]] = float(delta[q])
            hist.append((thr, theta["n"], theta["m"], misfit, step["n"], step["m"]))
            if not np.all(np.isfinite(delta)):
                break
            if np.all(np.abs(delta) < 0.2 * se):
                conv = True
                break
            for name in ("n", "m"):
                lo, hi = bounds[name]
                c = clip_step[name]
                theta[name] = float(
                    np.clip(theta[name] + np.clip(step[name], -c, c), lo, hi)
                )
        best = iters[-1] if conv else min(iters, key=lambda it: it[1])
        th, misfit, se, _, free, evidence = best
        ses = {"n": float("nan"), "m": float("nan")}
        for q, p in enumerate(free):
            ses[PARAMS[p]] = float(se[q])
        ident = {
            name: bool(p in free and np.isfinite(ses[name]))
            for p, name in enumerate(PARAMS)
        }
        results[thr] = (th, ses, ident, evidence, misfit, conv)
        by[thr] = (th["n"], th["m"], misfit, conv)
    thr = min(results, key=lambda k: results[k][4])
    th, ses, ident, evidence, misfit, conv = results[thr]
    return HistoryFit(
        n=th["n"],
        m=th["m"],
        n_se=ses["n"],
        m_se=ses["m"],
        identified=ident,
        evidence=evidence,
        threshold=int(thr),
        misfit=float(misfit),
        converged=bool(conv),
        entries=int(y.size),
        steps=tuple(hist),
        by_threshold=by,
        start={"n": float(n0), "m": float(m0)},
    )


def predict_history(
    block_model,
    drawpoints,
    schedule,
    params: FlowParams,
    *,
    keys: jax.Array,
    diluent=None,
    grades=None,
    backend: str = "jax",
):
    """The statistics of every period at ``params``: ``(names, (R, P, D, Q))``."""
    from ._simulate import simulate_ensemble

    _, h = simulate_ensemble(
        block_model, drawpoints, schedule, params, keys=keys, backend=backend,
        progress=False,
    )  # fmt: skip
    names, v = history_statistics(h, diluent=diluent, grades=grades)
    return names, np.asarray(v, float)
