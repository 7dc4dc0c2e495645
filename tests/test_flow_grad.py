"""Unbiased gradients of expected flow outputs (score function), in both kernels.

References independent of the kernels: (1) the single-void endpoint law is the H-fold
convolution of Eq. 4's 3x3 kernel, so E[x^2] = (H - 1) P(|dx| = 1) has a closed form
in n, differentiated here with jax.grad of that formula; (2) a one-step choice among
9 candidates of different d50, E[f(j)] = sum_j p_j(n, m) f_j by hand, for d/dm;
(3) common-random-number central finite differences of ensemble means on a small
two-material mine.

Tolerances: the estimator is unbiased and averages R independent replicates, so it is
close to normal; with fixed keys each check is deterministic, and a margin of 4
standard errors (reported by the estimator itself) is exceeded by a correct
estimator with probability 6e-5 per check. The finite-difference comparison adds the
difference quotient's own standard error in quadrature.
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow

K_SE = 4.0
BACKENDS = [
    "jax",
    pytest.param(
        "native",
        marks=pytest.mark.skipif(
            not flow.native_available(), reason="no C compiler for the native kernel"
        ),
    ),
]


def _vmap_states(fn, st, h):
    """vmap over an ensemble's replicates (its shared parcel tables have no axis)."""
    return jax.vmap(fn, in_axes=(flow.replicate_axes(st), 0))(st, h)


def _column(H, half, d50=1.0):
    n = 2 * half + 1
    mat = np.zeros((n, n, H + 1), np.int32)
    air = np.zeros(mat.shape, bool)
    air[:, :, H:] = True
    return flow.BlockModel(mat, 2700.0, d50, air=air, cell_size=2.0)


def _p_lateral(n):
    # one step of Eq. 4 with m = 0: weights 1 (d = 1), 2^-n/2 (4 cells at d = sqrt 2),
    # 3^-n/2 (4 cells at d = sqrt 3); |dx| = 1 for 2 of the sqrt 2 and all sqrt 3
    a, b = 2.0 ** (-n / 2), 3.0 ** (-n / 2)
    return (2 * a + 4 * b) / (1 + 4 * a + 4 * b)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("n", [2.0, 4.0])
def test_dE_x2_dn_matches_h_fold_convolution_closed_form(backend, n):
    H, half = 6, 6
    bm = _column(H, half)
    dps = flow.Drawpoints(["dp"], [(half, half, 0)])
    x = jnp.arange(2 * half + 1) - half

    def loss(st, _h):
        top = flow.cell_markers(st)[:, :, H - 1] == flow.AIR  # the vacated top cell
        return jnp.sum(
            jnp.where(top, (x[:, None] ** 2).astype(st.parcel_density.dtype), 0.0)
        )

    keys = jax.random.split(jax.random.key(3), 4000)
    mean, g, se = flow.expected_grad(
        loss,
        flow.FlowParams(n, 0.0),
        keys,
        bm,
        dps,
        [[float(bm.cell_tonnes[0, 0, 0])]],
        backend=backend,
    )

    def closed(nn):
        return (H - 1) * _p_lateral(nn)

    exact = float(jax.grad(closed)(jnp.asarray(n)))
    assert abs(float(g.n) - exact) < K_SE * float(se.n), (float(g.n), exact, se.n)
    assert float(se.n) < 0.1 * abs(exact)  # the check has power
    # uniform d50: every d/dm log p is 0, so the m-gradient is exactly 0
    assert float(g.m) == 0.0 and float(se.m) == 0.0


@pytest.mark.parametrize("backend", BACKENDS)
def test_dE_dn_dm_one_choice_by_hand(backend):
    # a void at the centre of a 3x3 plan chooses one of 9 cells of different d50
    d50 = np.ones((3, 3, 3))
    lvl = np.array([[0.2, 1.0, 0.5], [0.8, 0.3, 1.5], [0.4, 2.0, 0.6]])
    d50[:, :, 1] = lvl
    mat = np.zeros((3, 3, 3), np.int32)
    air = np.zeros(mat.shape, bool)
    air[:, :, 2] = True
    bm = flow.BlockModel(mat, 2700.0, d50, air=air, cell_size=2.0)
    dps = flow.Drawpoints(["dp"], [(1, 1, 0)])
    i, j = np.meshgrid(np.arange(3) - 1, np.arange(3) - 1, indexing="ij")
    f = jnp.asarray(lvl + i**2 + j**2)  # any f(cell); this one moves with n and m

    def loss(st, _h):
        hole = flow.cell_markers(st)[:, :, 1] == flow.AIR  # where the void went
        return jnp.sum(jnp.where(hole, f, 0.0))

    def closed(nm):
        d = np.sqrt(1.0 + i**2 + j**2)
        w = d ** (-nm[0]) * jnp.asarray(lvl) ** (-nm[1])
        return jnp.sum(w / jnp.sum(w) * f)

    nm = jnp.asarray([3.0, 1.0])
    exact = np.asarray(jax.grad(closed)(nm))
    keys = jax.random.split(jax.random.key(5), 4000)
    t = [[float(bm.cell_tonnes[1, 1, 0])]]
    mean, g, se = flow.expected_grad(
        loss, flow.FlowParams(3.0, 1.0), keys, bm, dps, t, backend=backend
    )
    assert abs(float(mean) - float(closed(nm))) < K_SE * float(jnp.std(f)) / np.sqrt(
        4000
    )
    for k, name in enumerate(("n", "m")):
        est, s = float(getattr(g, name)), float(getattr(se, name))
        assert abs(est - exact[k]) < K_SE * s, (name, est, exact[k], s)
        assert s < 0.15 * abs(exact[k])


def _small_mine():
    # ore (0) below waste (1); one drawpoint; waste reports once the draw zone
    # reaches it, earlier for a narrow (high n) zone
    nx, ny, nz = 7, 7, 9
    mat = np.zeros((nx, ny, nz), np.int32)
    mat[:, :, 5:] = 1
    air = np.zeros(mat.shape, bool)
    air[:, :, 8] = True
    bm = flow.BlockModel(mat, 2700.0, 1.0, air=air, cell_size=2.0)
    dps = flow.Drawpoints(["dp"], [(3, 3, 0)])
    t = float(bm.cell_tonnes[0, 0, 0])
    return bm, dps, np.full((3, 1), 6 * t)


def _waste(st, h):
    return jnp.sum(h.tonnes_by_material[:, :, 1])


@pytest.mark.parametrize("backend", BACKENDS)
def test_expected_grad_matches_crn_finite_differences(backend):
    bm, dps, sched = _small_mine()
    R, n0, dn = 600, 3.0, 0.5
    keys = jax.random.split(jax.random.key(11), R)
    mean, g, se = flow.expected_grad(
        _waste, flow.FlowParams(n0, 0.0), keys, bm, dps, sched, backend=backend
    )

    def losses(n):
        st, h = flow.simulate_ensemble(
            bm,
            dps,
            sched,
            flow.FlowParams(n, 0.0),
            keys=keys,
            progress=False,
            backend=backend,
        )
        return np.asarray(_vmap_states(_waste, st, h))

    diff = (losses(n0 + dn) - losses(n0 - dn)) / (2 * dn)  # same keys: CRN
    fd, se_fd = diff.mean(), diff.std(ddof=1) / np.sqrt(R)
    tol = K_SE * np.hypot(float(se.n), se_fd)
    assert abs(float(g.n) - fd) < tol, (float(g.n), fd, float(se.n), se_fd)
    assert abs(fd) > 3 * se_fd  # a real slope, not 0 = 0


def test_one_candidate_choices_contribute_nothing():
    # a 1-cell-wide column: every choice has one candidate
    mat = np.zeros((1, 1, 6), np.int32)
    air = np.zeros(mat.shape, bool)
    air[:, :, 5] = True
    bm = flow.BlockModel(mat, 2700.0, 1.0, air=air, cell_size=2.0)
    dps = flow.Drawpoints(["dp"], [(0, 0, 0)])
    st, _ = flow.simulate(
        bm,
        dps,
        [[float(bm.cell_tonnes[0, 0, 0])]] * 2,
        flow.FlowParams(3.0, 1.0),
        key=jax.random.key(0),
        progress=False,
    )
    np.testing.assert_array_equal(np.asarray(st.score), 0.0)


@pytest.mark.parametrize("backend", BACKENDS)
def test_pathwise_gradient_raises_naming_expected_grad(backend):
    bm, dps, sched = _small_mine()
    st0 = flow.init_state(bm, dps, log_capacity=64)
    t = jnp.asarray(sched[0], st0.parcel_density.dtype)

    def f(n):
        _, rec = flow.run_period(
            st0, t, flow.FlowParams(n, 0.0), key=jax.random.key(0), backend=backend
        )
        return jnp.sum(rec.tonnes_by_material[:, 1])

    with pytest.raises(flow.PathwiseGradientError, match="expected_grad"):
        jax.grad(f)(jnp.asarray(3.0))
    with pytest.raises(flow.PathwiseGradientError, match="expected_grad"):
        jax.jvp(f, (jnp.asarray(3.0),), (jnp.asarray(1.0),))

    def g(m):
        _, h = flow.simulate(
            bm,
            dps,
            sched,
            flow.FlowParams(3.0, m),
            key=jax.random.key(0),
            progress=False,
            backend=backend,
        )
        return jnp.sum(h.tonnes)

    with pytest.raises(flow.PathwiseGradientError, match="expected_grad"):
        jax.grad(g)(jnp.asarray(1.0))
    # the forward run is unaffected
    assert float(f(jnp.asarray(3.0))) >= 0.0


def test_score_function_estimate_validates_and_baseline_cuts_variance():
    rng = np.random.default_rng(0)
    s = rng.normal(size=(2000, 2))
    L = 100.0 + s[:, 0]  # dE/dn = 1, dE/dm = 0 for a unit-variance score
    _, g, se = flow.score_function_estimate(L, s)
    _, g0, se0 = flow.score_function_estimate(L, s, baseline="none")
    assert abs(float(g[0]) - 1.0) < K_SE * float(se[0])
    assert float(se[0]) < 0.1 * float(se0[0])  # the offset of 100 is removed
    with pytest.raises(ValueError, match="R, 2"):
        flow.score_function_estimate(L, s[:, :1])
    with pytest.raises(ValueError, match="at least 2"):
        flow.score_function_estimate(L[:1], s[:1])
    with pytest.raises(ValueError, match="baseline"):
        flow.score_function_estimate(L, s, baseline="mean")


def test_expected_grad_batches_numpy_losses_and_resume_agree():
    bm, dps, sched = _small_mine()
    keys = jax.random.split(jax.random.key(2), 6)
    p = flow.FlowParams(3.0, 0.0)
    ref = flow.expected_grad(_waste, p, keys, bm, dps, sched)
    bat = flow.expected_grad(_waste, p, keys, bm, dps, sched, batch_size=4)

    def np_loss(st, h):
        return float(np.asarray(h.tonnes_by_material)[:, :, 1].sum())

    loop = flow.expected_grad(np_loss, p, keys, bm, dps, sched, vmap_loss=False)
    for other in (bat, loop):
        for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(other), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    # resuming: the score of the first periods is subtracted (the expectation is
    # conditional on the given states)
    st1, _ = flow.simulate_ensemble(bm, dps, sched[:1], p, keys=keys, progress=False)
    st2, h2 = flow.simulate_ensemble(
        bm, dps, sched[1:], p, keys=keys, states=st1, progress=False
    )
    got = flow.expected_grad(_waste, p, keys, bm, dps, sched[1:], states=st1)
    manual = flow.score_function_estimate(
        _vmap_states(_waste, st2, h2), st2.score - st1.score
    )
    np.testing.assert_allclose(float(got[1].n), float(manual[1][0]), rtol=1e-12)
    assert np.all(np.abs(np.asarray(st1.score[:, 0])) > 0)  # something subtracted
    with pytest.raises(ValueError, match="batch_size"):
        flow.expected_grad(_waste, p, keys, bm, dps, sched, batch_size=0)
