"""Tests of the CA stress-transmission model (thesis, Paper 4, Eqs. 1-5, section 2.2).

References: exact conservation (E = 1 without walls), the homogeneous-column closed
form (Eq. 5), hand-computed weights for the relaxation rule, an independent
loop-per-cell NumPy implementation, and central finite differences for gradients.
Tolerances: float64 throughout; sums of a few thousand terms agree to ~1e-12
relative, so 1e-10 is used for exact identities.
"""

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave.stress import (
    CAStressParams,
    DropAtWalls,
    FlowCondition,
    Periodic,
    PiecewiseLinear,
    RenormaliseAtWalls,
    StressGrid,
    base_stress_statistics,
    ca_stress,
    ca_stress_ensemble,
)

G = 9.81
EXACT = 1e-10


def _random_grid(rng, shape=(6, 5, 7), void_frac=0.15, moving_frac=0.2, cell=0.1):
    density = rng.uniform(900.0, 2700.0, shape)
    void = rng.uniform(size=shape) < void_frac
    moving = rng.uniform(size=shape) < moving_frac
    return StressGrid(density, cell, void=void, moving=moving)


def _reference(grid, E, s, *, boundary, R=1.0, E_moving=None, flow=False):
    """Loop-per-source NumPy implementation of Eq. 2 with the weights of Eq. 4."""
    dens = np.asarray(grid.density_kg_m3)
    void = np.asarray(grid.void)
    moving = np.asarray(grid.moving) & ~void if flow else np.zeros_like(void)
    c = float(grid.cell_size_m)
    nx, ny, nz = dens.shape
    load = np.zeros((nx, ny, nz))
    base = np.zeros((nx, ny))
    received = np.zeros((nx, ny))
    retained = dropped = stranded = 0.0
    for k in range(nz - 1, -1, -1):
        w = np.where(void[:, :, k], 0.0, dens[:, :, k] * G * c**3)
        lev = w + received
        load[:, :, k] = lev
        received = np.zeros((nx, ny))
        for x in range(nx):
            for y in range(ny):
                e = E_moving if moving[x, y, k] else E
                p = e * lev[x, y]
                retained += lev[x, y] - p
                targets, out = [], 0.0
                for dx in (-1, 0, 1):
                    for dy in (-1, 0, 1):
                        a = (1.0 / math.sqrt(1 + dx * dx + dy * dy)) ** s[x, y, k]
                        tx, ty = x + dx, y + dy
                        if boundary == "periodic":
                            tx, ty = tx % nx, ty % ny
                        elif not (0 <= tx < nx and 0 <= ty < ny):
                            out += a if boundary == "drop" else 0.0
                            continue
                        if k > 0 and void[tx, ty, k - 1]:
                            continue
                        mv = k > 0 and moving[tx, ty, k - 1]
                        targets.append((tx, ty, a * (R if mv else 1.0)))
                den = sum(t[2] for t in targets) + out
                if den == 0.0:
                    stranded += p
                    continue
                for tx, ty, a in targets:
                    received[tx, ty] += p * a / den
                dropped += p * out / den
        if k == 0:
            base = received
    return load, base, retained, dropped, stranded


@pytest.mark.parametrize(
    "boundary,name",
    [
        (DropAtWalls(), "drop"),
        (RenormaliseAtWalls(), "renorm"),
        (Periodic(), "periodic"),
    ],
)
def test_matches_independent_loop_implementation(boundary, name):
    rng = np.random.default_rng(3)
    grid = _random_grid(rng)
    eps = rng.standard_normal(grid.shape)
    params = CAStressParams(0.83, 1.5, 2.0)  # sigma large: many negative s
    flow = FlowCondition(0.29, PiecewiseLinear([0.0, 1.0], [0.9, 0.5]))
    h = 0.0
    mv = np.asarray(grid.moving & ~grid.void).any(axis=(0, 1))
    if mv.any():
        idx = np.nonzero(mv)[0]
        h = (idx.max() - idx.min() + 1) * 0.1
    E_min = float(np.interp(h, [0.0, 1.0], [0.9, 0.5]))
    res = ca_stress(grid, params, eps=jnp.asarray(eps), flow=flow, boundary=boundary)
    s = 1.5 + 2.0 * eps
    load, base, retained, dropped, stranded = _reference(
        grid, 0.83, s, boundary=name, R=0.29, E_moving=E_min, flow=True
    )
    np.testing.assert_allclose(res.load_N, load, rtol=EXACT, atol=1e-12)
    np.testing.assert_allclose(res.base_load_N, base, rtol=EXACT, atol=1e-12)
    np.testing.assert_allclose(
        [res.retained_N, res.dropped_N, res.stranded_N],
        [retained, dropped, stranded],
        rtol=EXACT,
        atol=1e-12,
    )


@pytest.mark.parametrize("boundary", [Periodic(), RenormaliseAtWalls()])
def test_E_one_without_walls_base_carries_whole_weight(boundary):
    grid = StressGrid(np.random.default_rng(0).uniform(1000, 2000, (7, 6, 12)), 0.05)
    res = ca_stress(
        grid, CAStressParams(1.0, 2.0, 1.5), key=jax.random.key(1), boundary=boundary
    )
    np.testing.assert_allclose(jnp.sum(res.base_load_N), res.weight_N, rtol=EXACT)
    assert float(res.dropped_N) == 0.0 and float(res.stranded_N) == 0.0


def test_homogeneous_column_closed_form_eq5():
    # Periodic homogeneous plan: each level total obeys L_k = W/n + E L_(k-1), so the
    # floor receives P_T/n sum_{i=1}^n E^i (Eq. 5) whatever the random s field.
    nz, E, rho, c = 30, 0.93, 1420.0, 0.02
    grid = StressGrid.homogeneous((5, 4, nz), rho, c)
    res = ca_stress(
        grid, CAStressParams(E, 4.0, 3.0), key=jax.random.key(2), boundary=Periodic()
    )
    P_T = rho * G * c**3 * 5 * 4 * nz
    expected = P_T / nz * sum(E**i for i in range(1, nz + 1))
    np.testing.assert_allclose(jnp.sum(res.base_load_N), expected, rtol=EXACT)
    # Closed geometric sum of Eq. 5's right-hand side, n finite.
    np.testing.assert_allclose(expected, P_T * E / nz * (1 - E**nz) / (1 - E))


def test_eq5_with_thesis_walls_where_walls_play_no_part():
    # The load reaching a floor cell comes from a cone of half-width nz cells; a
    # cell more than nz cells from every wall sees no wall, even with DropAtWalls.
    nz, E, rho, c = 6, 0.8, 970.0, 0.02
    grid = StressGrid.homogeneous((15, 15, nz), rho, c)
    res = ca_stress(grid, CAStressParams(E, 2.0), boundary=DropAtWalls())
    sigma = rho * G * c * sum(E**i for i in range(1, nz + 1))
    np.testing.assert_allclose(res.base_stress_Pa[7, 7], sigma, rtol=EXACT)
    assert float(res.base_stress_Pa[0, 0]) < 0.9 * sigma  # the corner does see walls


def test_R_one_and_no_moving_cells_equals_static():
    rng = np.random.default_rng(5)
    grid = _random_grid(rng, moving_frac=0.0)
    p = CAStressParams(0.9, 3.0, 1.0)
    key = jax.random.key(7)
    static = ca_stress(grid, p, key=key)
    flow = FlowCondition(1.0, PiecewiseLinear([0.0, 5.0], [0.2, 0.4]))
    dyn = ca_stress(grid, p, key=key, flow=flow)
    np.testing.assert_allclose(dyn.load_N, static.load_N, rtol=EXACT)
    # R = 1 with moving cells whose E_min equals E: also the static model.
    grid2 = _random_grid(rng, moving_frac=0.4)
    flow2 = FlowCondition(1.0, PiecewiseLinear([0.0], [0.9]))
    np.testing.assert_allclose(
        ca_stress(grid2, p, key=key, flow=flow2).load_N,
        ca_stress(grid2, p, key=key).load_N,
        rtol=EXACT,
    )


def test_relaxation_weights_by_hand():
    # One loaded source over a periodic 3x3 plan: its 9 targets are distinct cells.
    # s = 0 gives equal raw weights; the moving centre gets R/(8 + R) of E P.
    density = np.zeros((3, 3, 2))
    density[1, 1, 1] = 2000.0
    moving = np.zeros((3, 3, 2), bool)
    moving[1, 1, 0] = True
    grid = StressGrid(density, 0.1, moving=moving)
    E, R = 0.7, 0.29
    flow = FlowCondition(R, PiecewiseLinear([0.0], [E]))
    res = ca_stress(grid, CAStressParams(E, 0.0), flow=flow, boundary=Periodic())
    P = 2000.0 * G * 0.1**3
    level0 = np.asarray(res.load_N[:, :, 0])
    np.testing.assert_allclose(level0[1, 1], E * P * R / (8 + R), rtol=EXACT)
    np.testing.assert_allclose(level0[0, 0], E * P / (8 + R), rtol=EXACT)
    np.testing.assert_allclose(level0.sum(), E * P, rtol=EXACT)  # P1 + P2 R = 100 %


def test_E_min_of_movement_height_applies_in_moving_cells():
    nz, c = 10, 0.05
    grid = StressGrid(np.full((4, 4, nz), 1500.0), c, moving=np.ones((4, 4, nz), bool))
    e_min = PiecewiseLinear([0.0, 1.0], [0.9, 0.4])  # h = 0.5 m -> E_min = 0.65
    res = ca_stress(
        grid,
        CAStressParams(0.99, 2.0),
        flow=FlowCondition(0.5, e_min),
        boundary=Periodic(),
    )
    em = 0.65
    expected = 1500.0 * G * c * sum(em**i for i in range(1, nz + 1))
    np.testing.assert_allclose(res.base_stress_Pa, expected, rtol=EXACT)


@pytest.mark.parametrize("boundary", [DropAtWalls(), RenormaliseAtWalls(), Periodic()])
def test_load_is_never_created(boundary):
    rng = np.random.default_rng(11)
    grid = _random_grid(rng, shape=(8, 7, 9), void_frac=0.3, moving_frac=0.3)
    # A solid cell over a 3x3 void patch has no admissible target: stranded load.
    void = np.asarray(grid.void).copy()
    void[3:6, 2:5, 3] = True
    void[4, 3, 4] = False
    grid = StressGrid(grid.density_kg_m3, grid.cell_size_m, void, grid.moving)
    flow = FlowCondition(0.2, PiecewiseLinear([0.0, 2.0], [1.0, 0.3]))
    res = ca_stress(
        grid,
        CAStressParams(0.97, 1.0, 4.0),
        key=jax.random.key(3),
        flow=flow,
        boundary=boundary,
    )
    base = jnp.sum(res.base_load_N)
    assert float(base) <= float(res.weight_N)
    total = base + res.retained_N + res.dropped_N + res.stranded_N
    np.testing.assert_allclose(total, res.weight_N, rtol=EXACT)
    assert float(jnp.min(res.load_N)) >= 0.0
    assert float(res.stranded_N) > 0.0  # the ledger is exercised


def test_extreme_exponents_are_finite():
    grid = StressGrid.homogeneous((5, 5, 6), 1000.0, 0.1)
    for mu in (-400.0, 400.0):
        res = ca_stress(grid, CAStressParams(1.0, mu), boundary=Periodic())
        assert np.isfinite(np.asarray(res.load_N)).all()
        np.testing.assert_allclose(jnp.sum(res.base_load_N), res.weight_N, rtol=EXACT)
    # s -> +inf sends everything straight down: each column carries its own weight.
    dens = np.random.default_rng(2).uniform(500, 2500, (4, 4, 5))
    res = ca_stress(StressGrid(dens, 0.1), CAStressParams(1.0, 400.0))
    np.testing.assert_allclose(res.base_load_N, dens.sum(-1) * G * 0.1**3, rtol=EXACT)


def test_clip_negative_s_spreads_uniformly():
    grid = StressGrid.homogeneous((3, 3, 2), 1000.0, 0.1)
    a = ca_stress(
        grid, CAStressParams(1.0, -3.0), boundary=Periodic(), clip_negative_s=True
    )
    b = ca_stress(grid, CAStressParams(1.0, 0.0), boundary=Periodic())
    np.testing.assert_allclose(a.load_N, b.load_N, rtol=EXACT)


def _mean_std(E, mu_s, sigma_s, grid, key):
    # DropAtWalls: with renormalised walls the mean conserves the load and does not
    # depend on mu_s, sigma_s (a zero gradient the FD noise cannot check)
    res = ca_stress(
        grid, CAStressParams(E, mu_s, sigma_s), key=key, boundary=DropAtWalls()
    )
    return base_stress_statistics(res.base_stress_Pa)


@pytest.mark.parametrize("which", [0, 1, 2])
def test_gradients_match_finite_differences(which):
    grid = _random_grid(np.random.default_rng(8), shape=(5, 4, 8), moving_frac=0.0)
    key = jax.random.key(4)
    x0 = np.array([0.8, 2.0, 0.7])

    def f(x):
        m, s = _mean_std(x[0], x[1], x[2], grid, key)
        return jnp.stack([m, s])

    jac = jax.jacfwd(f)(jnp.asarray(x0))[:, which]
    h = 1e-6
    e = np.zeros(3)
    e[which] = h
    fd = (f(jnp.asarray(x0 + e)) - f(jnp.asarray(x0 - e))) / (2 * h)
    # Central differences: truncation O(h^2) ~ 1e-12, rounding ~1e-16/h ~ 1e-10.
    np.testing.assert_allclose(jac, fd, rtol=1e-6, atol=1e-8)
    assert np.all(np.abs(np.asarray(jac)) > 0)


def test_ensemble_is_vmap_over_split_keys_and_reproducible():
    grid = StressGrid.homogeneous((4, 3, 5), 1200.0, 0.1)
    p = CAStressParams(0.9, 2.0, 1.0)
    key = jax.random.key(9)
    ens = ca_stress_ensemble(grid, p, key=key, n=4)
    keys = jax.random.split(key, 4)
    for i in range(4):
        one = ca_stress(grid, p, key=keys[i])
        np.testing.assert_allclose(ens.load_N[i], one.load_N, rtol=EXACT)
    batched = ca_stress_ensemble(grid, p, key=key, n=4, batch_size=2)
    np.testing.assert_allclose(batched.base_load_N, ens.base_load_N, rtol=EXACT)
    assert not np.allclose(ens.base_load_N[0], ens.base_load_N[1])


def test_float32_mode_keeps_dtype():
    grid = StressGrid(np.full((4, 3, 5), 1200.0, np.float32), np.float32(0.1))
    p = CAStressParams(np.float32(0.9), 2.0, 1.0)
    res = ca_stress(grid, p, key=jax.random.key(0))
    assert res.load_N.dtype == jnp.float32 and res.base_load_N.dtype == jnp.float32


def test_no_recompile_for_new_key_or_params():
    grid = StressGrid.homogeneous((4, 3, 5), 1200.0, 0.1)
    f = eqx.filter_jit(lambda p, k: ca_stress(grid, p, key=k).base_load_N)
    f(CAStressParams(0.9, 2.0, 1.0), jax.random.key(0))
    n = f._cached._cache_size()
    f(CAStressParams(0.5, 3.0, 0.2), jax.random.key(1))
    assert f._cached._cache_size() == n


def test_base_stress_statistics_against_numpy():
    x = np.random.default_rng(1).uniform(0, 10, (3, 4, 5))
    fp = np.zeros((4, 5), bool)
    fp[1:3, 1:4] = True
    m, s = base_stress_statistics(jnp.asarray(x), jnp.asarray(fp))
    sel = x[:, fp]
    np.testing.assert_allclose([m, s], [sel.mean(), sel.std()], rtol=EXACT)
    m, s = base_stress_statistics(jnp.asarray(x), jnp.asarray(fp), over="replicates")
    per = sel.mean(axis=1)
    np.testing.assert_allclose([m, s], [per.mean(), per.std(ddof=1)], rtol=EXACT)


# ----------------------------------------------------------------- bad input
def test_bad_density():
    d = np.full((3, 3, 3), 1000.0)
    d[0, 0, 0] = -1.0
    with pytest.raises(ValueError, match="density_kg_m3 must be finite and >= 0"):
        StressGrid(d, 0.1)
    d[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="density_kg_m3 contains 1 NaN"):
        StressGrid(d, 0.1)
    with pytest.raises(ValueError, match=r"\(nx, ny, nz\)"):
        StressGrid(np.ones((3, 3)), 0.1)


def test_bad_cell_size_and_shapes():
    d = np.full((3, 3, 3), 1000.0)
    with pytest.raises(ValueError, match="cell_size_m must be finite and > 0"):
        StressGrid(d, 0.0)
    with pytest.raises(ValueError, match=r"StressGrid.void has shape \(3, 3, 2\)"):
        StressGrid(d, 0.1, void=np.zeros((3, 3, 2), bool))
    with pytest.raises(ValueError, match="StressGrid.moving has shape"):
        StressGrid(d, 0.1, moving=np.zeros((2, 3, 3), bool))
    grid = StressGrid(d, 0.1)
    with pytest.raises(ValueError, match="eps has shape"):
        ca_stress(grid, CAStressParams(0.5, 2.0, 1.0), eps=jnp.zeros((3, 3, 2)))
    with pytest.raises(ValueError, match="footprint has shape"):
        base_stress_statistics(jnp.zeros((3, 3)), jnp.ones((2, 3), bool))


@pytest.mark.parametrize("E", [1.2, -0.1, np.nan])
def test_bad_E(E):
    with pytest.raises(
        ValueError, match=r"CAStressParams.E must be a scalar in \[0, 1\]"
    ):
        CAStressParams(E, 2.0)


def test_bad_E_inside_jit():
    grid = StressGrid.homogeneous((3, 3, 3), 1000.0, 0.1)

    @jax.jit
    def f(E):
        return ca_stress(grid, CAStressParams(E, 2.0)).base_load_N

    with pytest.raises(Exception, match=r"E outside \[0, 1\]"):
        jax.block_until_ready(f(jnp.asarray(1.5)))


def test_bad_sigma_and_flow():
    with pytest.raises(ValueError, match="sigma_s must be finite and >= 0"):
        CAStressParams(0.5, 2.0, -1.0)
    grid = StressGrid.homogeneous((3, 3, 3), 1000.0, 0.1)
    with pytest.raises(ValueError, match="needs a key"):
        ca_stress(grid, CAStressParams(0.5, 2.0, 1.0))
    with pytest.raises(ValueError, match=r"R must be a scalar in \[0, 1\]"):
        FlowCondition(1.5, PiecewiseLinear([0.0], [0.5]))
    with pytest.raises(ValueError, match=r"E_min values must lie in \[0, 1\]"):
        FlowCondition(0.5, PiecewiseLinear([0.0, 1.0], [0.5, 1.5]))
    with pytest.raises(ValueError, match="finite and increasing"):
        PiecewiseLinear([1.0, 0.0], [0.5, 0.5])
