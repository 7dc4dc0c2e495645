"""Unbiased gradients of expected flow outputs (score function), in both kernels and
both processing orders.

References independent of the kernels: (1) the single-void endpoint law is the H-fold
convolution of Eq. 4's 3x3 kernel, so E[x^2] = (H - 1) P(|dx| = 1) has a closed form
in n, differentiated here with jax.grad of that formula; (2) a one-step choice among
9 candidates of different d50, E[f(j)] = sum_j p_j(n, m) f_j by hand, for d/dm;
(3) common-random-number (CRN) central finite differences of ensemble means, of the
single void's x^2 (against the closed form's own central difference too) and of the
waste tonnes of a small two-material mine. A lone void sees Eq. 4 at every level in
either order, so (1) and (2) hold for both; each of the four backend x order pairs
runs (1)-(3) with its own kernel.

Tolerances: the estimator is unbiased and averages R independent replicates, so it is
close to normal; with fixed keys each check is deterministic, and a margin of
|z| < 4 standard errors (reported by the estimator itself) is exceeded by a correct
estimator with probability 6e-5 per check. The finite-difference comparison adds the
difference quotient's own standard error in quadrature. A check cannot pass by
accident: each test also asserts that its standard error is small enough that the
same check rejects the estimate with the wrong sign, doubled, or halved (|z| > 4 for
each, at the same keys).

``FlowParams`` defaults to ``score=False``: the tests pass such parameters to
``expected_grad``, which switches the score on itself; the CRN runs use
``flow.with_score`` only so that they reuse the estimator's compiled kernel (the
trajectory is the same either way: tests/test_flow_score_option.py).
"""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow

K_SE = 4.0
_needs_native = pytest.mark.skipif(
    not flow.native_available(), reason="no C compiler for the native kernel"
)
BACKENDS = ["jax", pytest.param("native", marks=_needs_native)]
#: every backend x processing order pair
PAIRS = [
    pytest.param(b, o, marks=[_needs_native] if b == "native" else [], id=f"{b}-{o}")
    for b in ("jax", "native")
    for o in ("sequential", "sweep")
]


def _z(est, exact, se):
    return (est - exact) / se


def _assert_within_and_has_power(est, exact, se, what, factors=True):
    """|z| < K_SE for the estimate, and |z| > K_SE for the estimate with the wrong
    sign and (``factors``) doubled and halved, each with its standard error scaled
    alike."""
    z = _z(est, exact, se)
    assert abs(z) < K_SE, (what, est, exact, se, z)
    wrongs = [(-est, se)]
    if factors:
        wrongs += [(2 * est, 2 * se), (est / 2, se / 2)]
    for wrong, s in wrongs:
        assert abs(_z(wrong, exact, s)) > K_SE, (what, "no power", wrong, exact, s)


def _assert_agrees_with_reference(est, se, ref, se_ref, what, slack=0.0, wrong=()):
    """The estimate against a noisy reference (a CRN difference quotient): |est -
    ref| < K_SE hypot(se, se_ref) + slack, and the estimate times each factor of
    ``wrong`` (-1: the wrong sign; 2, 0.5; its standard error scaled alike) fails
    the same check."""
    tol = lambda s: K_SE * np.hypot(s, se_ref) + slack  # noqa: E731
    assert abs(est - ref) < tol(se), (what, est, ref, se, se_ref, slack)
    for f in wrong:
        w, s = f * est, abs(f) * se
        assert abs(w - ref) > tol(s), (what, "no power", f, w, ref, s, se_ref)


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


def _x2_problem(H=6, half=6):
    bm = _column(H, half)
    dps = flow.Drawpoints(["dp"], [(half, half, 0)])
    x = jnp.arange(2 * half + 1) - half

    def loss(st, _h):
        top = flow.cell_markers(st)[:, :, H - 1] == flow.AIR  # the vacated top cell
        return jnp.sum(
            jnp.where(top, (x[:, None] ** 2).astype(st.parcel_density.dtype), 0.0)
        )

    def closed(nn):  # E[x^2] of the top cell vacated, in cells^2
        return (H - 1) * _p_lateral(nn)

    return bm, dps, [[float(bm.cell_tonnes[0, 0, 0])]], loss, closed


def _check_x2(backend, order, n, R, dn, seed=3, wrong=(-1, 2)):
    bm, dps, sched, loss, closed = _x2_problem()
    keys = jax.random.split(jax.random.key(seed), R)
    p = flow.FlowParams(n, 0.0, order=order)  # score=False: expected_grad turns it on
    assert not p.score
    mean, g, se = flow.expected_grad(loss, p, keys, bm, dps, sched, backend=backend)
    exact = float(jax.grad(closed)(jnp.asarray(n)))
    _assert_within_and_has_power(float(g.n), exact, float(se.n), "score vs closed form")
    # uniform d50: every d/dm log p is 0, so the m-gradient is exactly 0
    assert float(g.m) == 0.0 and float(se.m) == 0.0

    def losses(nn):
        st, h = flow.simulate_ensemble(
            bm, dps, sched, flow.with_score(flow.FlowParams(nn, 0.0, order=order)),
            keys=keys, progress=False, backend=backend,
        )  # fmt: skip
        return np.asarray(_vmap_states(loss, st, h))

    lo, hi = losses(n - dn), losses(n + dn)
    # the forward law at n +- dn against the closed form
    for L, nn in ((lo, n - dn), (hi, n + dn)):
        se_L = L.std(ddof=1) / np.sqrt(R)
        assert abs(L.mean() - float(closed(nn))) < K_SE * se_L, (nn, L.mean(), se_L)
    diff = (hi - lo) / (2 * dn)  # the same keys: common random numbers
    fd, se_fd = float(diff.mean()), float(diff.std(ddof=1) / np.sqrt(R))
    exact_fd = float((closed(n + dn) - closed(n - dn)) / (2 * dn))
    # the CRN difference quotient against the closed form's difference quotient
    # (a second reference, coarser than the closed form: a lone void's paths at
    # n +- dn part after the first choice that flips, so its standard error is
    # about 1.5x the score's; only the sign is asserted to be resolved)
    _assert_within_and_has_power(fd, exact_fd, se_fd, "CRN FD vs closed", False)
    # the score estimate against the CRN difference quotient: the standard errors
    # of both in quadrature, plus the quotient's O(dn^2) bias (from the closed
    # form; small against them). The wrong sign and twice the estimate fail it;
    # half the estimate only with the slow test's replicates
    bias = abs(exact_fd - exact)
    assert bias < 0.5 * np.hypot(float(se.n), se_fd), bias
    _assert_agrees_with_reference(
        float(g.n), float(se.n), fd, se_fd, "score vs CRN FD", bias, wrong
    )
    return float(g.n), float(se.n), fd, se_fd, exact


@pytest.mark.parametrize(("backend", "order"), PAIRS)
@pytest.mark.parametrize("n", [2.0, 4.0])
def test_dE_x2_dn_closed_form_and_crn_finite_differences(backend, order, n):
    # R = 4000: the score's standard error is small enough against the slope that
    # a wrong sign or a factor 2 is rejected by the closed form, and a wrong sign
    # or twice the estimate by the CRN quotient (asserted in _check_x2). dn = 1: the CRN
    # quotient's standard error falls like 1 / sqrt(dn) (a choice flips with
    # probability ~ dn), its bias (closed form: < 0.005 here) like dn^2
    _check_x2(backend, order, n, R=4000, dn=1.0)


@pytest.mark.slow  # 5x the replicates: a 2.2x tighter check of the same quantities
@pytest.mark.parametrize(("backend", "order"), PAIRS)
@pytest.mark.parametrize("n", [1.0, 3.0, 6.0])
def test_dE_x2_dn_many_replicates(backend, order, n):
    _check_x2(backend, order, n, R=20000, dn=0.5, seed=17, wrong=(-1, 2, 0.5))


@pytest.mark.parametrize(("backend", "order"), PAIRS)
def test_dE_dn_dm_one_choice_by_hand(backend, order):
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
    R = 4000
    keys = jax.random.split(jax.random.key(5), R)
    t = [[float(bm.cell_tonnes[1, 1, 0])]]
    mean, g, se = flow.expected_grad(
        loss, flow.FlowParams(3.0, 1.0, order=order), keys, bm, dps, t,
        backend=backend,
    )  # fmt: skip
    assert abs(float(mean) - float(closed(nm))) < K_SE * float(jnp.std(f)) / np.sqrt(R)
    for k, name in enumerate(("n", "m")):
        est, s = float(getattr(g, name)), float(getattr(se, name))
        _assert_within_and_has_power(est, float(exact[k]), s, name)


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


@pytest.mark.parametrize(("backend", "order"), PAIRS)
def test_expected_grad_matches_crn_finite_differences(backend, order):
    # interacting voids of one drawpoint over 3 periods: no closed form, so the
    # reference is the CRN difference quotient of the same kernel and order
    bm, dps, sched = _small_mine()
    R, n0, dn = 1500, 3.0, 0.5  # R: the CRN quotient resolves its slope (> 4 se)
    keys = jax.random.split(jax.random.key(11), R)
    mean, g, se = flow.expected_grad(
        _waste, flow.FlowParams(n0, 0.0, order=order), keys, bm, dps, sched,
        backend=backend,
    )  # fmt: skip

    def losses(n):
        # with_score: the estimator's compiled kernel (the same trajectory)
        p = flow.with_score(flow.FlowParams(n, 0.0, order=order))
        st, h = flow.simulate_ensemble(
            bm, dps, sched, p, keys=keys, progress=False, backend=backend
        )
        return np.asarray(_vmap_states(_waste, st, h))

    diff = (losses(n0 + dn) - losses(n0 - dn)) / (2 * dn)  # same keys: CRN
    fd, se_fd = diff.mean(), diff.std(ddof=1) / np.sqrt(R)
    assert abs(fd) > K_SE * se_fd  # a real slope, not 0 = 0
    # long paths: the score's standard error is ~25 % of the slope here, so only
    # the wrong sign is asserted to fail (a factor 2 is the closed forms' check)
    _assert_agrees_with_reference(
        float(g.n), float(se.n), fd, se_fd, "waste", wrong=(-1,)
    )


def test_one_candidate_choices_contribute_nothing():
    # a 1-cell-wide column: every choice has one candidate
    mat = np.zeros((1, 1, 6), np.int32)
    air = np.zeros(mat.shape, bool)
    air[:, :, 5] = True
    bm = flow.BlockModel(mat, 2700.0, 1.0, air=air, cell_size=2.0)
    dps = flow.Drawpoints(["dp"], [(0, 0, 0)])
    st, h = flow.simulate(
        bm,
        dps,
        [[float(bm.cell_tonnes[0, 0, 0])]] * 2,
        flow.FlowParams(3.0, 1.0, score=True),  # the score kept, and it stays 0
        key=jax.random.key(0),
        progress=False,
    )
    assert int(np.asarray(h.moves).sum()) > 0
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


# slow: three compilations of the period step (score on, batches, resume: 49 s in
# the 2-worker suite); the estimator itself is checked against closed forms and
# finite differences in the default run
@pytest.mark.slow
def test_expected_grad_batches_numpy_losses_and_resume_agree():
    bm, dps, sched = _small_mine()
    keys = jax.random.split(jax.random.key(2), 6)
    p = flow.FlowParams(3.0, 0.0)  # the default order, score=False
    ref = flow.expected_grad(_waste, p, keys, bm, dps, sched)
    assert ref[1].score and ref[1].order == "sequential"  # switched on, order kept
    bat = flow.expected_grad(_waste, p, keys, bm, dps, sched, batch_size=3)

    def np_loss(st, h):
        return float(np.asarray(h.tonnes_by_material)[:, :, 1].sum())

    loop = flow.expected_grad(np_loss, p, keys, bm, dps, sched, vmap_loss=False)
    for other in (bat, loop):
        for a, b in zip(jax.tree.leaves(ref), jax.tree.leaves(other), strict=True):
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=1e-12)
    # resuming: the score of the first periods is subtracted (the expectation is
    # conditional on the given states); the manual runs ask for the score
    ps = flow.with_score(p)
    st1, _ = flow.simulate_ensemble(bm, dps, sched[:1], ps, keys=keys, progress=False)
    st2, h2 = flow.simulate_ensemble(
        bm, dps, sched[1:], ps, keys=keys, states=st1, progress=False
    )
    got = flow.expected_grad(_waste, p, keys, bm, dps, sched[1:], states=st1)
    manual = flow.score_function_estimate(
        _vmap_states(_waste, st2, h2), st2.score - st1.score
    )
    np.testing.assert_allclose(float(got[1].n), float(manual[1][0]), rtol=1e-12)
    assert np.all(np.abs(np.asarray(st1.score[:, 0])) > 0)  # something subtracted
    with pytest.raises(ValueError, match="batch_size"):
        flow.expected_grad(_waste, p, keys, bm, dps, sched, batch_size=0)
