"""``jaxcave calibrate flow``: the flow rule's n fitted to a mine's marker trial.

The mine (block model, drawpoints, schedule, m, order) is a scenario file's
(:func:`jaxcave.runner.build_inputs`); the trial is the installed markers and their
recoveries (``jaxcave.io.read_markers_csv`` / ``read_recoveries_csv``). The fit is
:func:`jaxcave.flow._marker_fit.fit_recoveries`: Newton steps on the lateral reach
of the recoveries with its gradient in n from ``jaxcave.flow.expected_grad``
(common random numbers), the standard error from the trial's and the ensemble's
spread, the void threshold searched. m is held at the scenario's value (the marker
statistic carries no information on the fines-migration exponent).

A share of the markers (``holdout``, drawn with the seed) is left out of the fit and
predicted: at the fitted parameters a fresh ensemble (other keys) gives the held-out
markers' recovered fraction and lateral reach per replicate, reported as mean,
standard deviation and p10-p90 beside the observed values (rows ``predict``; the
markers fitted, rows ``fit``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from .. import flow, io
from ..flow import _marker_fit
from ._inputs import build_inputs
from ._scenario import load_scenario

__all__ = ["FlowCalibration", "calibrate_flow_markers", "calibration_rows"]


@dataclasses.dataclass(frozen=True)
class _Observed:
    recovered: np.ndarray
    drawpoint: np.ndarray
    tonnes: np.ndarray


@dataclasses.dataclass(frozen=True)
class FlowCalibration:
    """Result of :func:`calibrate_flow_markers`.

    Attributes:
        n, n_se: the fitted distance exponent and its standard error (NaN: not
            identified, the statistic did not fall with n).
        m: the d50 exponent (held at the scenario's value).
        threshold: the void threshold chosen.
        converged: the ensemble's mean statistic is within two standard errors
            of the observed one at the fit (``MarkerFit.converged``).
        identified: ``converged`` and a finite standard error.
        steps: ``(threshold, n, E[S], dE[S]/dn, its SE)`` per Newton step.
        by_threshold: ``{threshold: (n, n_se, loss)}``.
        n_markers, fitted, held_out: markers installed, used in the fit, held out.
        parts: ``{"fit": {...}, "predict": {...}}``: for each, the observed and
            predicted (mean, sd, p10, p90 over replicates) recovered fraction and
            lateral reach (cells) of those markers at the fitted parameters.
        replicates: ensemble size of the fit and of the prediction.
    """

    n: float
    n_se: float
    m: float
    threshold: int
    converged: bool
    identified: bool
    steps: tuple
    by_threshold: dict
    n_markers: int
    fitted: int
    held_out: int
    parts: dict
    replicates: int

    def summary(self) -> dict:
        """JSON-ready."""
        d = dataclasses.asdict(self)
        d["steps"] = [
            dict(
                zip(("threshold", "n", "E_S", "dE_S_dn", "dE_S_dn_se"), s, strict=True)
            )
            for s in self.steps
        ]
        d["by_threshold"] = {
            str(k): {"n": v[0], "n_se": v[1], "loss": v[2]}
            for k, v in self.by_threshold.items()
        }
        d["units"] = "lateral reach in cells (plan distance marker to drawpoint)"
        return d

    def report(self) -> str:
        """The convergence report, as text."""
        lines = [
            f"{'step':>4} {'threshold':>9} {'n':>8} {'E[S]':>9} {'dE/dn':>9} {'SE':>8}"
        ]
        for q, (thr, n, S, g, se) in enumerate(self.steps):
            lines.append(f"{q:>4} {thr:>9} {n:>8.4f} {S:>9.4f} {g:>9.4f} {se:>8.4f}")
        if self.identified:
            lines.append(
                f"n = {self.n:.3f} +- {self.n_se:.3f} (1 SE), threshold "
                f"{self.threshold}, m = {self.m:g} (held); converged"
            )
        else:
            lines.append(
                f"n: not identified (stopped at n = {self.n:.3f}; converged "
                f"{self.converged}, SE {self.n_se:.3g}); threshold {self.threshold}"
            )
        head = (
            f"{'part':<8} {'markers':>7} {'quantity':<24} {'observed':>9} "
            f"{'pred mean':>9} {'pred sd':>8} {'pred p10':>8} {'pred p90':>8}"
        )
        lines.append(head)
        for part, row in calibration_rows(self):
            lines.append(
                f"{part:<8} {row['markers']:>7} {row['quantity']:<24} "
                f"{row['observed']:>9.4f} {row['mean']:>9.4f} {row['sd']:>8.4f} "
                f"{row['p10']:>8.4f} {row['p90']:>8.4f}"
            )
        return "\n".join(lines)


def calibration_rows(cal: FlowCalibration) -> list[tuple[str, dict]]:
    """``(part, row)`` per part and quantity (``flow_calibration.csv``)."""
    out = []
    for part in ("fit", "predict"):
        p = cal.parts.get(part)
        if p is None:
            continue
        for q, unit in (("recovered_fraction", "1"), ("lateral_reach_cells", "cells")):
            v = p[q]
            out.append(
                (
                    part,
                    {
                        "markers": p["markers"],
                        "quantity": q,
                        "unit": unit,
                        "observed": v["observed"],
                        "mean": v["mean"],
                        "sd": v["sd"],
                        "p10": v["p10"],
                        "p90": v["p90"],
                    },
                )
            )
    return out


def _observed_reach(cid, rec, dp, drawpoints, shape) -> float:
    nx, ny, nz = shape
    i, rem = np.divmod(cid, ny * nz)
    j = rem // nz
    centre = np.array(
        [np.mean([(a, b) for a, b, _ in fp], axis=0) for fp in drawpoints.cells]
    )
    d = np.hypot(i - centre[np.maximum(dp, 0), 0], j - centre[np.maximum(dp, 0), 1])
    return float(np.mean(np.where(rec, d, 0.0)))


def _predict(inputs, params, keys, cid, rec, dp, backend) -> dict:
    """Observed and predicted recovered fraction and lateral reach of markers."""
    bm, dps = inputs.block_model, inputs.drawpoints
    sts, hist = flow.simulate_ensemble(
        bm, dps, inputs.schedule, params, keys=keys, backend=backend, progress=False
    )
    stat = _marker_fit.lateral_reach(cid, dps, bm.shape)
    axes = flow.replicate_axes(sts)
    reach = np.asarray(jax.vmap(stat, in_axes=(axes, 0))(sts, hist), float)
    one = lambda s: flow.marker_recovery(s, jax.numpy.asarray(cid))  # noqa: E731
    frac = np.asarray(jax.vmap(one, in_axes=(axes,))(sts)["recovered"], float).mean(1)

    def band(v, obs):
        return {
            "observed": float(obs),
            "mean": float(v.mean()),
            "sd": float(v.std(ddof=1)) if v.size > 1 else float("nan"),
            "p10": float(np.percentile(v, 10)),
            "p90": float(np.percentile(v, 90)),
        }

    return {
        "markers": int(cid.size),
        "recovered_fraction": band(frac, rec.mean()),
        "lateral_reach_cells": band(
            reach, _observed_reach(cid, rec, dp, dps, bm.shape)
        ),
    }


def calibrate_flow_markers(
    scenario: str | Path,
    markers: str | Path,
    recoveries: str | Path,
    *,
    holdout: float = 0.25,
    replicates: int = 32,
    n0: float | None = None,
    thresholds: Sequence[int] | None = None,
    steps: int = 8,
    seed: int = 0,
    backend: str | None = None,
    progress=None,
) -> FlowCalibration:
    """Fit n (and search the threshold) to a marker trial on a scenario's mine.

    Args:
        scenario: the scenario TOML (its block model, drawpoints, schedule, m and
            order; its n is the default start ``n0``).
        markers, recoveries: the marker CSVs (``docs/formats.md``).
        holdout: share of the markers left out of the fit and predicted, in
            [0, 1) (0: none).
        replicates: ensemble size R >= 2 of every estimate.
        n0: starting n (default the scenario's).
        thresholds: void thresholds searched (default the scenario's).
        steps: Newton steps per threshold.
        seed: seed of the keys and of the held-out draw.
        backend: the flow kernel (default the scenario's).
        progress: ``callable(message)`` called before each stage (None: silent).

    Returns:
        A :class:`FlowCalibration`.
    """
    if not 0.0 <= holdout < 1.0:
        raise ValueError(f"holdout={holdout!r}: expected a share in [0, 1)")
    if replicates < 2:
        raise ValueError(f"replicates={replicates!r}: expected >= 2")
    say = progress or (lambda message: None)
    sc = load_scenario(scenario)
    inputs = build_inputs(sc)
    mk = io.read_markers_csv(markers, inputs.table, decimal=sc.decimal)
    obs = io.read_recoveries_csv(
        recoveries, mk, list(inputs.drawpoints.names), decimal=sc.decimal
    )
    cid = np.asarray(mk.cell_ids)
    rec, dp = np.asarray(obs.recovered, bool), np.asarray(obs.drawpoint)
    t = np.asarray(obs.tonnes, float)
    K = cid.size
    n_out = int(round(holdout * K))
    if holdout > 0 and not 1 <= n_out <= K - 2:
        raise ValueError(
            f"holdout={holdout:g} of {K} markers leaves {n_out} to predict and "
            f"{K - n_out} to fit; expected at least 1 and 2"
        )
    perm = np.random.default_rng(seed).permutation(K)
    out_idx, fit_idx = np.sort(perm[:n_out]), np.sort(perm[n_out:])
    backend = sc.backend if backend is None else backend
    thresholds = (sc.threshold,) if thresholds is None else tuple(thresholds)
    key_fit, key_pred = jax.random.split(jax.random.key(seed))
    keys = jax.random.split(key_fit, replicates)
    sub = _Observed(rec[fit_idx], dp[fit_idx], t[fit_idx])
    fits = {}
    for thr in thresholds:
        say(f"fitting n at threshold {thr} ({fit_idx.size} markers, R = {replicates})")
        fits[thr] = _marker_fit.fit_recoveries(
            inputs.block_model,
            inputs.drawpoints,
            inputs.schedule,
            cid[fit_idx],
            sub,
            keys=keys,
            n0=sc.n if n0 is None else n0,
            m=sc.m,
            thresholds=(thr,),
            steps=steps,
            backend=backend,
            order=sc.order,
        )
    best = min(fits, key=lambda k: fits[k].loss)
    fit = fits[best]
    params = flow.FlowParams(fit.n, sc.m, best, order=sc.order, score=False)
    pkeys = jax.random.split(key_pred, replicates)
    parts = {}
    say("predicting the fitted markers at the fit")
    parts["fit"] = _predict(
        inputs, params, pkeys, cid[fit_idx], rec[fit_idx], dp[fit_idx], backend
    )
    if n_out:
        say(f"predicting the {n_out} held-out markers")
        parts["predict"] = _predict(
            inputs, params, pkeys, cid[out_idx], rec[out_idx], dp[out_idx], backend
        )
    steps_all = tuple(s for k in thresholds for s in fits[k].history)
    return FlowCalibration(
        n=float(fit.n),
        n_se=float(fit.n_se),
        m=float(sc.m),
        threshold=int(best),
        converged=bool(fit.converged),
        identified=bool(fit.converged and np.isfinite(fit.n_se)),
        steps=steps_all,
        by_threshold={k: f.by_threshold[k] for k, f in fits.items()},
        n_markers=int(K),
        fitted=int(fit_idx.size),
        held_out=int(n_out),
        parts=parts,
        replicates=int(replicates),
    )
