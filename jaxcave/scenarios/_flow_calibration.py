"""Calibration of the flow rule (n, threshold) to the Paper 3 isolated draw.

Observations (Paper 3 §3.1, test 0; ``shared/data/stress_draw_physical_model.md``):
the IMZ radius reached 7.8 cm after 0.7 kg and 16 cm after 14.6 kg, and the IMZ
grew after the kinematic relation ``w = 3.42 sqrt(h)`` in d50 units (Figure 7;
Nedderman). The figure's points are not transcribed, so the curve itself is the
observation at the model's own IMZ heights.

The model is the physical model's flow grid at its own scale: 2 cm cells (5 d50,
the stress model's cell, so the calibrated flow drives the stress model directly),
drawpoint ED5-2 of :func:`physical_model_drawpoints` (2 cells, reconstructed). The
IMZ is measured as Paper 3 does: the zone of parcels that changed position
(:func:`jaxcave.flow.movement_zone`, default tolerance one cell), its width ``w``
the widest extent along the model's length, its radius ``w / 2``, its height the
top of the zone above the drawpoint level (:func:`jaxcave.flow.imz_size`).

What is fitted: n by Gauss-Newton on the ensemble means of the residuals, with the
Jacobian from the score-function estimator (:func:`jaxcave.flow.expected_grad`'s
identity), for each threshold of a search; the threshold (an integer) with the
smallest fitted loss wins. Only the early readings are used (:data:`FIT_KG`); the
later ones (:data:`PREDICT_KG`) are predictions.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from .. import flow
from ._calibrated import load_calibration
from ._stress_physical_model import (
    PHYSICAL_MODEL,
    physical_model_block_model,
    physical_model_drawpoints,
    physical_model_state,
)

__all__ = [
    "IMZ_OBSERVED",
    "FIT_KG",
    "PREDICT_KG",
    "CALIBRATED_FLOW",
    "CALIBRATED_STRESS",
    "CALIBRATED_FLOW_RECORD",
    "CALIBRATED_STRESS_RECORD",
    "calibrated_flow_params",
    "kinematic_width",
    "isolated_draw_readings",
    "fit_isolated_draw",
]

#: Paper 3 test 0: IMZ radius (m) at mass drawn (kg).
IMZ_OBSERVED = {0.7: 0.078, 14.6: 0.16}
#: readings used for the fit (kg drawn) and readings predicted without refitting.
FIT_KG = (0.35, 0.7, 1.4)
PREDICT_KG = (2.8, 5.0, 8.0, 11.0, 14.6)
#: the flow parameters fitted by ``experiments/flow_calibration.py
#: --write-calibration`` (shipped in ``calibrated/flow.json`` with their provenance:
#: command, commit, date, seed, replicates). The fit is made in the sequential
#: processing order, so order and threshold are part of the calibration:
#: ``FlowParams(**CALIBRATED_FLOW)`` or :func:`calibrated_flow_params`.
CALIBRATED_FLOW_RECORD = load_calibration("flow")
CALIBRATED_FLOW = {
    k: CALIBRATED_FLOW_RECORD["values"][k] for k in ("n", "m", "threshold", "order")
}
#: R and E_min(h) fitted on test 0 with the calibrated flow by
#: ``experiments/stress_draw_strategies.py --write-calibration`` (walls
#: renormalised; ``calibrated/stress.json``, with the flow it was made on).
CALIBRATED_STRESS_RECORD = load_calibration("stress")
CALIBRATED_STRESS = {
    k: CALIBRATED_STRESS_RECORD["values"][k]
    for k in ("R", "E_min_knots_m", "E_min_values")
}


def calibrated_flow_params(**overrides) -> flow.FlowParams:
    """``FlowParams`` of the shipped flow calibration, its order and threshold
    given explicitly (they are part of the fit); ``overrides`` replace fields."""
    kw = {**CALIBRATED_FLOW, **overrides}
    return flow.FlowParams(
        kw.pop("n"), kw.pop("m"), kw.pop("threshold"), order=kw.pop("order"), **kw
    )


_KIN = 3.42  # w / d50 = 3.42 sqrt(h / d50), Paper 3 Figure 7
_SCALE = 0.01  # residuals in cm


def kinematic_width(h_m, d50_m: float = PHYSICAL_MODEL["d50_m"]):
    """IMZ width (m) of the kinematic relation ``w / d50 = 3.42 sqrt(h / d50)``."""
    return _KIN * np.sqrt(np.asarray(h_m) / d50_m) * d50_m


def _isolated_dp():
    dps = physical_model_drawpoints()
    i = dps.names.index("ED5-2")
    return flow.Drawpoints([dps.names[i]], [dps.cells[i]])


@dataclasses.dataclass
class Readings:
    """Per replicate (R) and reading (K): IMZ width, radius and height (m), mass
    drawn (kg) and the score ``[d/dn, d/dm] log P`` of the run up to the reading
    (0 unless the run's ``FlowParams.score`` is True, as :func:`fit_isolated_draw`
    sets it)."""

    mass_kg: np.ndarray  # (K,) scheduled
    drawn_kg: np.ndarray  # (R, K)
    width: np.ndarray  # (R, K)
    height: np.ndarray  # (R, K)
    score: np.ndarray  # (R, K, 2)

    @property
    def radius(self):
        return self.width / 2


def isolated_draw_readings(
    params: flow.FlowParams, keys, masses_kg, *, backend: str = "auto"
) -> Readings:
    """Run the isolated draw (one replicate per key) and read the IMZ after each of
    the cumulative masses ``masses_kg``. The score is accumulated only when
    ``params.score`` is True (``flow.with_score(params)``)."""
    bm = physical_model_block_model()
    dps = _isolated_dp()
    masses = np.asarray(masses_kg, float)
    sched = np.diff(np.concatenate([[0.0], masses]))[:, None] / 1000.0
    st0 = physical_model_state(dps, sched)
    R = keys.shape[0]
    sts = jax.tree.map(lambda x: jnp.broadcast_to(x, (R, *x.shape)), st0)
    cs = PHYSICAL_MODEL["cell_size_m"]
    cell_kg = PHYSICAL_MODEL["bulk_density_kg_m3"] * cs**3
    size = jax.jit(jax.vmap(lambda s: flow.imz_size(flow.movement_zone(s), cs)))
    w, h, drawn, score = [], [], [], []
    for p in range(len(masses)):
        sts, _ = flow.simulate_ensemble(
            bm, dps, sched[p : p + 1], params, keys=keys, states=sts,
            progress=False, backend=backend,
        )  # fmt: skip
        wx, _, hh = size(sts)
        w.append(np.asarray(wx))
        h.append(np.asarray(hh))
        drawn.append(np.asarray(sts.log_count) * cell_kg)
        score.append(np.asarray(sts.score))
    return Readings(
        masses,
        np.stack(drawn, 1),
        np.stack(w, 1),
        np.stack(h, 1),
        np.stack(score, 1),
    )


def residuals(rd: Readings, fit_kg=FIT_KG):
    """Per-replicate residuals (R, J) in cm, and their names: the radius at each
    observed mass among ``fit_kg``, and ``w - 3.42 sqrt(h)`` (d50 units -> m) at
    every reading in ``fit_kg``."""
    cols, names, idx = [], [], []
    for k, m in enumerate(rd.mass_kg):
        if not any(np.isclose(m, f) for f in fit_kg):
            continue
        for mo, r_obs in IMZ_OBSERVED.items():
            if np.isclose(m, mo):
                cols.append((rd.radius[:, k] - r_obs) / _SCALE)
                names.append(f"radius at {m:g} kg")
                idx.append(k)
        cols.append((rd.width[:, k] - kinematic_width(rd.height[:, k])) / _SCALE)
        names.append(f"w - kinematic at {m:g} kg")
        idx.append(k)
    return np.stack(cols, 1), names, np.asarray(idx)


def _jacobian(res, scores):
    # score-function estimate of d E[res_j] / dn with the leave-one-out baseline
    J, se = [], []
    for j in range(res.shape[1]):
        _, g, s = flow.score_function_estimate(res[:, j], scores[:, j, :])
        J.append(float(g[0]))
        se.append(float(s[0]))
    return np.asarray(J), np.asarray(se)


def fit_isolated_draw(
    threshold: int,
    keys,
    *,
    n0: float = 4.0,
    steps: int = 6,
    n_bounds=(0.5, 20.0),
    backend: str = "auto",
    order: str = "sequential",
    log=print,
):
    """Fit n for one threshold by Gauss-Newton on the mean early residuals.

    Each step runs the ensemble at the current n (the same keys every step:
    common random numbers), estimates the mean residuals and their n-Jacobian
    (score function) and takes the Gauss-Newton step, clipped to 3 units and to
    ``n_bounds``; a step that does not lower the loss halves the clip and
    restarts from the best n so far. ``order`` is the processing order of the
    voids (``FlowParams.order``: the fit holds for that order; default
    ``"sequential"``, ``FlowParams``' own). Returns a dict
    with ``n``, ``loss`` (mean squared mean residual, cm^2), ``n_se`` and
    ``history``; ``flows`` False if the drawpoint could not draw (threshold too
    high for its footprint).
    """
    n = float(n0)
    hist = []
    delta = 3.0  # trust radius on the step (units of n)
    best = None
    for it in range(steps + 1):
        # the Jacobian is built from the runs' score: switched on here
        p = flow.FlowParams(n, 0.0, threshold, order=order, score=True)
        rd = isolated_draw_readings(p, keys, FIT_KG, backend=backend)
        if np.mean(rd.drawn_kg[:, -1]) < 0.5 * FIT_KG[-1]:
            log(f"  threshold {threshold}: the drawpoint cannot draw (blocked)")
            return dict(n=n, loss=np.inf, n_se=np.nan, history=hist, flows=False)
        res, names, idx = residuals(rd)
        mean = res.mean(0)
        loss = float(np.mean(mean**2))
        J, _ = _jacobian(res, rd.score[:, idx, :])
        res_se = res.std(0, ddof=1) / np.sqrt(res.shape[0])
        hist.append((n, loss, mean, J, res_se))
        log(
            f"  threshold {threshold} step {it}: n = {n:.3f}, loss = {loss:.3f} cm^2, "
            "residuals " + ", ".join(f"{v:+.2f}" for v in mean)
        )
        if best is not None and loss >= hist[best][1]:
            delta /= 2  # the step did not help: shrink and retry from the best
        else:
            best = len(hist) - 1
        if it == steps:
            break
        n_b, _, mean_b, J_b, _ = hist[best]
        step = -float(J_b @ mean_b) / max(float(J_b @ J_b), 1e-12)
        n_new = float(np.clip(n_b + np.clip(step, -delta, delta), *n_bounds))
        if abs(n_new - n_b) < 1e-3 or delta < 0.05:
            break
        n = n_new
    n_best, loss_best = hist[best][0], hist[best][1]
    # standard error of the fitted n: the residual means' standard errors
    # propagated through the Gauss-Newton normal equation at the optimum
    _, _, mean, J, res_se = hist[best]
    n_se = float(np.sqrt(np.sum((J * res_se) ** 2)) / max(float(J @ J), 1e-12))
    return dict(
        n=n_best, loss=loss_best, n_se=n_se, history=hist, flows=True, names=names,
    )  # fmt: skip
