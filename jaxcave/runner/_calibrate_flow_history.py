"""``jaxcave calibrate flow --history``: n and m fitted to a drawpoint history.

The mine (block model, drawpoints, schedule, diluent, grades, order) is a scenario
file's (:func:`jaxcave.runner.build_inputs`); the history is a drawpoint dilution /
grade history (:func:`jaxcave.io.read_history_csv`, ``docs/formats.md``). The fit is
:func:`jaxcave.flow._history_fit.fit_history`: Gauss-Newton steps on the per-drawpoint,
per-period dilution % and grades with the Jacobian from the score-function estimator
of ``jaxcave.flow.expected_grad`` (common random numbers), sandwich standard errors,
a parameter the history does not see reported as not identified, the void threshold
searched. The last ``holdout_periods`` periods are left out of the fit and predicted
at the fitted parameters by a fresh ensemble (other keys): rows ``predict``; the
fitted periods, rows ``fit``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from pathlib import Path

import jax
import numpy as np

from .. import flow, io
from ..flow import _history_fit
from ._inputs import build_inputs
from ._scenario import load_scenario
from ._sparse import known_name

__all__ = ["HistoryCalibration", "calibrate_flow_history", "history_rows"]

UNITS = {"dilution_pct": "%"}


@dataclasses.dataclass(frozen=True)
class HistoryCalibration:
    """Result of :func:`calibrate_flow_history`.

    Attributes:
        fit: the :class:`jaxcave.flow._history_fit.HistoryFit`.
        fitted: the parameters asked for (``("n", "m")``...).
        fit_periods, held_out: periods fitted (the first) and held out (the last).
        rows: one dict per measured (period, drawpoint, statistic): ``part``
            (``fit`` / ``predict``), observed and the prediction's mean, sd, p10,
            p90 over the replicates, and the unit.
        replicates: ensemble size of the fit and of the prediction.
    """

    fit: object
    fitted: tuple
    fit_periods: int
    held_out: int
    rows: tuple
    replicates: int

    def summary(self) -> dict:
        """JSON-ready."""
        f = self.fit
        d = {
            k: getattr(f, k)
            for k in ("n", "m", "n_se", "m_se", "threshold", "misfit", "converged")
        }
        d |= {
            "identified": f.identified,
            "evidence": {k: list(v) for k, v in f.evidence.items()},
            "entries": f.entries,
            "start": f.start,
            "fitted_parameters": list(self.fitted),
            "fit_periods": self.fit_periods,
            "held_out_periods": self.held_out,
            "replicates": self.replicates,
            "steps": [
                dict(
                    zip(
                        ("threshold", "n", "m", "misfit", "step_n", "step_m"),
                        s,
                        strict=True,
                    )
                )
                for s in f.steps
            ],
            "by_threshold": {
                str(k): dict(zip(("n", "m", "misfit", "converged"), v, strict=True))
                for k, v in f.by_threshold.items()
            },
            "rows": list(self.rows),
        }
        return d

    def parameter_lines(self) -> list[str]:
        """One line per parameter: estimate +- SE, or not identified / held."""
        f, out = self.fit, []
        for p in ("n", "m"):
            v, se = getattr(f, p), getattr(f, f"{p}_se")
            stat, crit, test = f.evidence[p]
            if p not in self.fitted:
                out.append(f"{p} = {v:g} (held, not fitted)")
            elif f.identified[p]:
                out.append(f"{p} = {v:.3f} +- {se:.3f} (1 SE)")
            else:
                out.append(
                    f"{p}: not identified (held at {v:.3f}, started at "
                    f"{f.start[p]:g}; {test} {stat:.3g} <= {crit:.3g})"
                )
        return out

    def report(self) -> str:
        """The convergence report and the fit / predict table, as text."""
        f = self.fit
        lines = [f"{'step':>4} {'thr':>3} {'n':>8} {'m':>8} {'misfit':>8} "
                 f"{'step n':>8} {'step m':>8}"]  # fmt: skip
        for q, (thr, n, m, mis, dn, dm) in enumerate(f.steps):
            lines.append(
                f"{q:>4} {thr:>3} {n:>8.4f} {m:>8.4f} {mis:>8.3f} {dn:>8.4f} {dm:>8.4f}"
            )
        lines += self.parameter_lines()
        lines.append(
            f"threshold {f.threshold}; {f.entries} entries fitted "
            f"(periods 1-{self.fit_periods}), misfit {f.misfit:.3f}; "
            + ("converged" if f.converged else "NOT converged")
        )
        lines.append(
            f"{'part':<8} {'period':>6} {'drawpoint':<10} {'statistic':<14} "
            f"{'observed':>9} {'mean':>9} {'sd':>8} {'p10':>8} {'p90':>8}"
        )
        for r in self.rows:
            lines.append(
                f"{r['part']:<8} {r['period']:>6} {r['drawpoint']:<10} "
                f"{r['statistic'] + ' (' + r['unit'] + ')':<14} {r['observed']:>9.3f} "
                f"{r['mean']:>9.3f} {r['sd']:>8.3f} {r['p10']:>8.3f} {r['p90']:>8.3f}"
            )
        return "\n".join(lines)


def history_rows(cal: HistoryCalibration) -> dict[str, list]:
    """``flow_calibration.csv`` columns (units in the headers)."""
    rows = cal.rows
    return {
        "part": [r["part"] for r in rows],
        "period": [r["period"] for r in rows],
        "drawpoint": [r["drawpoint"] for r in rows],
        "statistic": [r["statistic"] for r in rows],
        "unit": [r["unit"] for r in rows],
        "observed": [r["observed"] for r in rows],
        "predicted_mean": [r["mean"] for r in rows],
        "predicted_sd": [r["sd"] for r in rows],
        "predicted_p10": [r["p10"] for r in rows],
        "predicted_p90": [r["p90"] for r in rows],
    }


def calibrate_flow_history(
    scenario: str | Path,
    history: str | Path,
    *,
    holdout_periods: int | None = None,
    fit: Sequence[str] = ("n", "m"),
    replicates: int = 32,
    n0: float | None = None,
    m0: float | None = None,
    thresholds: Sequence[int] | None = None,
    steps: int = 8,
    seed: int = 0,
    backend: str | None = None,
    progress=None,
) -> HistoryCalibration:
    """Fit n and/or m (and search the threshold) to a drawpoint history.

    Args:
        scenario: the scenario TOML (mine, diluent, grades, order; its n and m are
            the default start).
        history: the history CSV (``drawpoint, period, tonnes`` and
            ``dilution_pct`` and/or grade columns).
        holdout_periods: the last periods left out and predicted (default a
            third of the schedule's, rounded down; 0: none).
        fit: the parameters fitted, a subset of ``("n", "m")``.
        replicates: ensemble size R >= 2 of every estimate.
        n0, m0: the start (default the scenario's).
        thresholds: void thresholds searched (default the scenario's).
        steps: Gauss-Newton steps per threshold.
        seed: seed of the keys.
        backend: the flow kernel (default the scenario's).
        progress: ``callable(message)`` before each stage (None: silent).
    """
    fit = tuple(fit)
    if not fit or any(p not in ("n", "m") for p in fit):
        raise ValueError(f"fit={','.join(fit)!r}: expected n, m or n,m")
    if replicates < 2:
        raise ValueError(f"replicates={replicates!r}: expected >= 2")
    say = progress or (lambda message: None)
    sc = load_scenario(scenario)
    inputs = build_inputs(sc)
    names = list(inputs.drawpoints.names)
    hist = io.read_history_csv(
        history, names, inputs.periods, grade_names=inputs.grade_names,
        decimal=sc.decimal,
    )  # fmt: skip
    P = len(inputs.periods)
    k = P // 3 if holdout_periods is None else int(holdout_periods)
    if not 0 <= k <= P - 1:
        raise ValueError(
            f"holdout_periods={k}: the schedule has {P} periods; expected 0..{P - 1}"
        )
    observed = hist.statistics()
    if hist.dilution_pct is not None and not inputs.diluent_ids:
        raise ValueError(
            f"{hist.path}: the history has dilution_pct but the scenario names no "
            "diluent material ([dilution] diluent)"
        )
    attr = tuple(inputs.block_model.attributes)
    grades = {
        g: (attr.index(g),
            attr.index(known_name(g)) if g in inputs.grade_gaps else None)
        for g in hist.grades
    }  # fmt: skip
    diluent = list(inputs.diluent_ids) if hist.dilution_pct is not None else None
    backend = sc.backend if backend is None else backend
    thresholds = (sc.threshold,) if thresholds is None else tuple(thresholds)
    key_fit, key_pred = jax.random.split(jax.random.key(seed))
    keys = jax.random.split(key_fit, replicates)
    say(
        f"fitting {','.join(fit)} to periods 1-{P - k} of {Path(hist.path).name} "
        f"(R = {replicates}, thresholds {','.join(map(str, thresholds))})"
    )
    res = _history_fit.fit_history(
        inputs.block_model, inputs.drawpoints, inputs.schedule[: P - k], observed,
        keys=keys, diluent=diluent, grades=grades,
        n0=sc.n if n0 is None else n0, m0=sc.m if m0 is None else m0, fit=fit,
        thresholds=thresholds, steps=steps, backend=backend, order=sc.order,
    )  # fmt: skip
    say(f"predicting all {P} periods at the fit (fresh keys)")
    params = flow.FlowParams(res.n, res.m, res.threshold, order=sc.order)
    snames, S = _history_fit.predict_history(
        inputs.block_model, inputs.drawpoints, inputs.schedule, params,
        keys=jax.random.split(key_pred, replicates), diluent=diluent, grades=grades,
        backend=backend,
    )  # fmt: skip
    rows = []
    for q, name in enumerate(snames):
        Y = observed[name]
        for p in range(P):
            for d in range(len(names)):
                if not np.isfinite(Y[p, d]):
                    continue
                v = S[:, p, d, q]
                v = v[np.isfinite(v)]
                band = (
                    (float(v.mean()), float(v.std(ddof=1)) if v.size > 1 else np.nan,
                     float(np.percentile(v, 10)), float(np.percentile(v, 90)))
                    if v.size else (np.nan,) * 4
                )  # fmt: skip
                rows.append(
                    dict(
                        part="fit" if p < P - k else "predict",
                        period=inputs.periods[p],
                        drawpoint=names[d],
                        statistic=name,
                        unit=UNITS.get(name, "block model"),
                        observed=float(Y[p, d]),
                        **dict(zip(("mean", "sd", "p10", "p90"), band, strict=True)),
                    )
                )
    return HistoryCalibration(
        fit=res,
        fitted=fit,
        fit_periods=P - k,
        held_out=k,
        rows=tuple(rows),
        replicates=int(replicates),
    )
