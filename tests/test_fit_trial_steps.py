"""A fit's trial steps never abort on the library's checks: an optimiser that
probes where the model is not defined gets a rejected step; the start and the
solution are checked (InvalidFitError naming the parameters), and a fit that can
only stop at the edge of the model's range says so instead of "converged"."""

import warnings

import jax
import jax.numpy as jnp
import numpy as np
import optax
import optimistix as optx
import pytest

from jaxcave import calibration as cal
from jaxcave._validate import check

TARGET = 0.1  # sqrt(1 - a) = 0.1 at a = 0.99 (closed form)


def _residuals(p, args):
    # defined for a < 1 only: a library check there (error_if under jit) and NaN
    # beyond; from a = 0 the first Gauss-Newton step goes to a = 1.8
    a = check(p["a"], lambda v: ~(v < 1), "a", "< 1")
    return jnp.atleast_1d(jnp.sqrt(1.0 - a) - TARGET)


def test_a_trial_step_outside_the_model_is_rejected_not_fatal():
    fit = cal.least_squares(
        _residuals, {"a": jnp.asarray(0.0)}, {"a": cal.Identity()}, None
    )
    assert fit.converged, fit.report()
    assert float(fit.params["a"]) == pytest.approx(1 - TARGET**2, abs=1e-10)
    assert "trial points outside the model's range rejected" in fit.message


def test_the_users_checks_stay_on_outside_the_fit():
    # the fit traces without them; the public function keeps them
    f = jax.jit(lambda a: _residuals({"a": a}, None))
    with pytest.raises(Exception, match="a: expected < 1"):
        jax.block_until_ready(f(jnp.asarray(1.5)))


def test_a_fit_that_starts_outside_the_model_is_refused_naming_it():
    with pytest.raises(cal.InvalidFitError) as e:
        cal.least_squares(
            _residuals, {"a": jnp.asarray(2.0)}, {"a": cal.Identity()}, None
        )
    msg = str(e.value)
    assert msg.startswith("the fit starts where the model is not valid")
    assert "a: expected < 1" in msg and "['a']=2" in msg, msg


def test_a_fit_that_ends_outside_the_model_is_refused_naming_it():
    # plain Gauss-Newton has no way to reject a step: it takes the penalised
    # point, and the final check catches it
    with pytest.raises(cal.InvalidFitError) as e:
        cal.least_squares(
            _residuals,
            {"a": jnp.asarray(0.0)},
            {"a": cal.Identity()},
            None,
            solver=optx.GaussNewton(rtol=1e-8, atol=1e-8),
            max_steps=5,
        )
    msg = str(e.value)
    assert msg.startswith("the fit ended where the model is not valid"), msg
    assert "a: expected < 1" in msg


def _edge_residuals(p, args):
    # decreasing towards a = 1, undefined beyond: the infimum is on the edge
    return jnp.atleast_1d(jnp.sqrt(1.0 - p["a"]) + 0.0 * p["a"])


def test_a_fit_stuck_at_the_edge_of_the_model_does_not_claim_convergence():
    with pytest.warns(cal.ConvergenceWarning, match="edge of the region"):
        fit = cal.least_squares(
            _edge_residuals, {"a": jnp.asarray(0.0)}, {"a": cal.Identity()}, None
        )
    assert not fit.converged
    assert 0.999 < float(fit.params["a"]) < 1.0


def test_minimise_undoes_a_step_outside_the_model():
    # (a - 0.5)^2, defined for a < 1 only (a check, NaN beyond). Plain gradient
    # descent at lr 0.9 from a = -1 first steps to a = 1.7: undone and halved
    # (a = 0.35), then it converges to the closed-form 0.5 (factor 0.8 a step)
    def loss(p, args):
        a = check(p["a"], lambda v: ~(v < 1), "a", "< 1")
        return (a - 0.5) ** 2 + 0.0 * jnp.sqrt(1.0 - a)

    fit = cal.minimise(
        loss,
        {"a": jnp.asarray(-1.0)},
        {"a": cal.Identity()},
        optimiser=optax.sgd(0.9),
        steps=200,
        atol=1e-20,
    )
    assert fit.converged, fit.report()
    assert np.all(np.isfinite(fit.history))
    assert "(1 steps outside the model's range undone)" in fit.message
    assert float(fit.params["a"]) == pytest.approx(0.5, abs=1e-12)
    assert fit.history[1] == pytest.approx(2.25)  # the start's loss, kept


def test_minimise_refuses_a_start_outside_the_model():
    with pytest.raises(cal.InvalidFitError, match="the fit starts"):
        cal.minimise(
            lambda p, _: jnp.sum(_residuals(p, None) ** 2),
            {"a": jnp.asarray(3.0)},
            {"a": cal.Identity()},
            steps=10,
        )


# --- the BCCM travel fit of Paper 2, end to end from its default start ---------


@pytest.fixture(scope="module")
def clay():
    from jaxcave.comminution import _travel as tr
    from jaxcave.data import load_travel_distance_psd

    data = tr.travel_data()
    rec = [
        r
        for r in load_travel_distance_psd()
        if r.travel_distance_m == 0 and r.material == "clay"
    ][0]
    feed = tr.reconstruct_feed(rec, tr.travel_sieves(dtype=jnp.float64))
    idx = [i for i, m in enumerate(data.material) if m == "clay"]
    return tr, feed, data.distance_m[idx], data.sigma_v_Pa[idx], data.d_measured_mm[idx]


@pytest.mark.slow  # about 1-2 minutes (the first steps of the real fit)
def test_travel_fit_of_clay_from_the_default_start_takes_its_steps(clay):
    # before: EquinoxRuntimeError "BCCM.fractions: expected a finite solution"
    # from inside optimistix at the third trial point (expm out of range); the
    # first 8 steps (the whole fit is the slow test below)
    tr, feed, dist, sig, meas = clay
    with pytest.warns(cal.ConvergenceWarning, match="maximum number of steps"):
        model, fit = tr.fit_bccm_travel(feed, dist, sig, meas, max_steps=8)
    assert "trial points outside the model's range rejected" in fit.message
    # the returned model is valid and predicts what the fit reports
    pred = np.asarray(tr.bccm_travel_percentiles(model, feed, dist, sig))
    assert np.all(np.isfinite(pred))
    assert float(np.sum((pred - meas) ** 2)) == pytest.approx(fit.loss, rel=1e-9)
    # and it improved on the start against the measured sizes
    start = tr.default_travel_start(jnp.float64)
    p0 = np.asarray(tr.bccm_travel_percentiles(start, feed, dist, sig))
    assert fit.loss < 0.8 * float(np.sum((p0 - meas) ** 2))


@pytest.mark.slow
def test_travel_fits_of_every_material_from_the_default_start():
    # what experiments/travel_distance.py runs, for all three materials
    from jaxcave.comminution import _travel as tr
    from jaxcave.data import load_travel_distance_psd

    data = tr.travel_data()
    sizes = tr.travel_sieves(dtype=jnp.float64)
    fits = {}
    for rec in [r for r in load_travel_distance_psd() if r.travel_distance_m == 0]:
        feed = tr.reconstruct_feed(rec, sizes)
        idx = [i for i, m in enumerate(data.material) if m == rec.material]
        dist, sig = data.distance_m[idx], data.sigma_v_Pa[idx]
        meas = data.d_measured_mm[idx]
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", cal.ConvergenceWarning)
            model, fit = tr.fit_bccm_travel(feed, dist, sig, meas)
        pred = np.asarray(tr.bccm_travel_percentiles(model, feed, dist, sig))
        fits[rec.material] = (fit, float(np.sqrt(np.mean((pred - meas) ** 2))))
    # gravel and concrete: the measured sizes within 0.2 mm RMS (their tube
    # tests change d10/d50/d80 by 0.5-2 mm); clay's fit runs into the edge of
    # Expm's range (rates beyond it give NaN) and says so instead of converging
    for mat in ("gravel", "concrete"):
        assert fits[mat][1] < 0.2, (mat, fits[mat])
    fit, rms = fits["clay"]
    assert np.isfinite(rms) and not fit.converged
    assert "edge of the region" in fit.message
