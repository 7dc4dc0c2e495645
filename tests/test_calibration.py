"""The fitting layer against known optima and a second solver (scipy)."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
import pytest
from scipy.optimize import least_squares as scipy_least_squares

from jaxcave import calibration as cal


class Decay(eqx.Module):
    amplitude: jax.Array
    rate: jax.Array
    offset: jax.Array


def _residuals(p, args):
    x, y = args
    return p.amplitude * jnp.exp(-p.rate * x) + p.offset - y


X = jnp.linspace(0.0, 2.0, 40)
NOISE = 0.01 * jax.random.normal(jax.random.key(0), X.shape)
Y = 0.7 * jnp.exp(-3.0 * X) + 0.2 + NOISE
P0 = Decay(jnp.array(0.5), jnp.array(1.0), jnp.array(0.0))


@pytest.mark.parametrize(
    "transform, values",
    [
        (cal.Identity(), [-3.0, 0.0, 7.5]),
        (cal.Positive(), [1e-6, 0.3, 50.0]),
        (cal.Interval(0.0, 1.0), [1e-6, 0.5, 0.999]),
        (cal.Interval(-2.0, 5.0), [-1.9, 0.0, 4.9]),
    ],
)
def test_transforms_round_trip(transform, values):
    x = jnp.asarray(values)
    np.testing.assert_allclose(
        transform.to_constrained(transform.to_unconstrained(x)), x, rtol=1e-10
    )


def test_interval_stays_inside_for_any_real():
    t = cal.Interval(0.0, 1.0)
    u = jnp.array([-30.0, -1.0, 0.0, 1.0, 30.0])
    x = t.to_constrained(u)
    assert jnp.all((x >= 0) & (x <= 1))
    with pytest.raises(ValueError, match="lower < upper"):
        cal.Interval(1.0, 1.0)


def test_least_squares_matches_scipy_on_noisy_data():
    transforms = cal.transforms_like(P0, rate=cal.Positive())
    fit = cal.least_squares(_residuals, P0, transforms, (X, Y))
    assert fit.converged and fit.message == "successful"
    ref = scipy_least_squares(
        lambda v: np.asarray(_residuals(Decay(*map(jnp.asarray, v)), (X, Y))),
        x0=[0.5, 1.0, 0.0],
        xtol=1e-14,
        ftol=1e-14,
        gtol=1e-14,
    )
    ours = [
        float(fit.params.amplitude),
        float(fit.params.rate),
        float(fit.params.offset),
    ]
    # both solve the same smooth problem to machine-level tolerances
    np.testing.assert_allclose(ours, ref.x, rtol=1e-6)
    assert fit.loss == pytest.approx(2 * ref.cost, rel=1e-8)


def test_fixed_leaves_are_not_fitted():
    transforms = cal.transforms_like(P0, rate=cal.Positive(), offset=cal.Fixed())
    fit = cal.least_squares(_residuals, P0, transforms, (X, Y))
    assert float(fit.params.offset) == 0.0
    assert fit.converged
    with pytest.raises(ValueError, match="every parameter is Fixed"):
        cal.least_squares(
            _residuals,
            P0,
            cal.transforms_like(
                P0, amplitude=cal.Fixed(), rate=cal.Fixed(), offset=cal.Fixed()
            ),
            (X, Y),
        )


def test_non_convergence_is_reported_and_warned():
    transforms = cal.transforms_like(P0, rate=cal.Positive())
    with pytest.warns(cal.ConvergenceWarning, match="DID NOT CONVERGE"):
        fit = cal.least_squares(_residuals, P0, transforms, (X, Y), max_steps=2)
    assert not fit.converged
    assert "maximum number of steps" in fit.message


def test_minimise_reaches_the_analytic_optimum_of_a_quadratic():
    class Q(eqx.Module):
        x: jax.Array

    target = jnp.array([0.25, 0.6])

    def loss(p, _):
        return jnp.sum((p.x - target) ** 2)

    fit = cal.minimise(
        loss,
        Q(jnp.array([0.5, 0.5])),
        cal.transforms_like(Q(jnp.zeros(2)), x=cal.Interval(0.0, 1.0)),
        optimiser=optax.adam(5e-2),
        steps=1500,
    )
    assert fit.converged, fit.report()
    np.testing.assert_allclose(fit.params.x, target, atol=1e-5)
    assert fit.history.shape == (1500,)
    assert fit.history[-1] < fit.history[0]


def test_starting_value_on_the_boundary_is_rejected():
    transforms = cal.transforms_like(P0, amplitude=cal.Interval(0.0, 0.5))
    with pytest.raises(ValueError, match="boundary"):
        cal.least_squares(_residuals, P0, transforms, (X, Y))
    with pytest.raises(ValueError, match="no field 'nope'"):
        cal.transforms_like(P0, nope=cal.Positive())


def test_common_random_numbers_are_reproducible():
    a = cal.common_random_normals(jax.random.key(3), (4, 5), 7)
    b = cal.common_random_normals(jax.random.key(3), (4, 5), 7)
    c = cal.common_random_normals(jax.random.key(4), (4, 5), 7)
    assert a.shape == (7, 4, 5)
    assert jnp.array_equal(a, b) and not jnp.array_equal(a, c)


def test_repeated_fits_reuse_the_compiled_solver():
    # count the calls that trace (tracer arguments; the final eager evaluation of
    # the residuals is not one): a second fit with the same residual function and
    # new data must not trace again
    traces = []

    def residuals(p, args):
        if isinstance(p["a"], jax.core.Tracer):
            traces.append(1)
        x, y = args
        return p["a"] * jnp.exp(-p["b"] * x) - y

    def loss(p, args):
        return jnp.sum(residuals(p, args) ** 2)

    tr = {"a": cal.Positive(), "b": cal.Positive()}
    x = jnp.linspace(0.0, 1.0, 20)
    fits = []
    for a, b in ((2.0, 1.3), (1.5, 0.7)):
        p0 = {"a": jnp.asarray(1.0), "b": jnp.asarray(0.5)}
        fits.append(cal.least_squares(residuals, p0, tr, (x, a * jnp.exp(-b * x))))
        if len(fits) == 1:
            n_first = len(traces)
    assert n_first > 0 and len(traces) == n_first
    np.testing.assert_allclose(float(fits[1].params["b"]), 0.7, rtol=1e-6)

    traces.clear()
    for i in range(2):
        y = (2.0 + i) * jnp.exp(-1.3 * x)
        with pytest.warns(cal.ConvergenceWarning):
            cal.minimise(loss, p0, tr, (x, y), steps=20)
        if i == 0:
            n_min = len(traces)
    assert n_min > 0 and len(traces) == n_min
