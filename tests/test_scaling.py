"""Cell-size scaling rules: E, E_min (exact for the deep column, closed form for a
finite one), R (empirical, measured), and the flow's n (the lateral variance of
Eq. 4 in d50 units)."""

import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow, stress as S

E0, C0 = 0.9895, 0.02  # the Paper 4 E of the physical model, on its 2 cm cells


def _column_base(c, E, H=2.5, plan=4, rho=1420.0):
    nz = int(round(H / c))
    grid = S.StressGrid(jnp.full((plan, plan, nz), rho), c)
    res = S.ca_stress(grid, S.CAStressParams(E, 4.0), save_field=False)
    return float(np.mean(np.asarray(res.base_stress_Pa))), nz


def _closed(c, E, N, rho=1420.0, g=9.81):
    return rho * g * c * E * (1 - E**N) / (1 - E)


def test_same_column_two_cell_sizes_same_base_stress():
    ref, n0 = _column_base(C0, E0)
    assert ref == pytest.approx(_closed(C0, E0, n0), rel=1e-10)  # walls carry nothing
    for c in (0.01, 0.05):
        E = float(S.scale_E(E0, C0, c))
        got, n = _column_base(c, E)
        assert got == pytest.approx(_closed(c, E, n), rel=1e-10)
        # the rule fixes the deep-column stress; a finite column differs only by
        # the E^N term, below 0.5 % here (closed form), and the CA shows the same
        expect = _closed(c, E, n) / _closed(C0, E0, n0) - 1
        assert abs(expect) < 5e-3
        assert got / ref - 1 == pytest.approx(expect, abs=1e-9)
        # without the rule the base stress is off by tens of per cent
        assert abs(_column_base(c, E0)[0] / ref - 1) > 0.2
    L = float(S.transmission_length(E0, C0))
    assert float(S.transmission_length(S.scale_E(E0, C0, 0.5), 0.5)) == (
        pytest.approx(L)
    )


def test_geometric_scale_to_mine_cells():
    # the 2.5 m column of the 1:200 model on 2 cm cells, and its 500 m mine
    # counterpart on 2 m cells: stress scales with length (same density)
    lab, _ = _column_base(C0, E0)
    E_mine = float(S.scale_E(E0, C0, 2.0, length_scale=200.0))
    assert 0.99 < E_mine < 1.0
    mine, _ = _column_base(2.0, E_mine, H=500.0)
    assert mine / (200 * lab) == pytest.approx(1.0, abs=5e-3)


def _moving_core(c, E, R, Emin, H=1.0, W=0.24):
    nx, nz = int(round(W / c)), int(round(H / c))
    mv = np.zeros((nx, nx, nz), bool)
    a = nx // 3
    mv[a : nx - a, a : nx - a, :] = True
    grid = S.StressGrid(jnp.full((nx, nx, nz), 1420.0), c, moving=jnp.asarray(mv))
    fc = S.FlowCondition(
        R, S.PiecewiseLinear(jnp.asarray([0.0, 10.0]), jnp.asarray([Emin, Emin]))
    )
    res = S.ca_stress(grid, S.CAStressParams(E, 4.0), flow=fc, save_field=False)
    return float(np.asarray(res.base_stress_Pa)[mv[:, :, 0]].mean())


def test_R_rule_on_refinement_measured():
    # the empirical R rule: the moving zone's base stress of a column refined from
    # 2 to 1 cm cells (zone 8 -> 16 cells across), everything else scaled
    R0, Em = 0.3, 0.95
    ref = _moving_core(C0, E0, R0, Em)
    c = 0.01
    E, Emc = float(S.scale_E(E0, C0, c)), float(S.scale_E(Em, C0, c))
    rule = _moving_core(c, E, float(S.scale_R(R0, C0, c)), Emc)
    assert rule / ref == pytest.approx(1.0, abs=0.02)
    # the two limiting readings are both far off (docs/stress.md)
    assert abs(_moving_core(c, E, R0, Emc) / ref - 1) > 0.1
    assert abs(_moving_core(c, E, R0 ** (c / C0), Emc) / ref - 1) > 0.1


def test_scale_coupling_and_validation():
    """The scaled coupling keeps what the rules promise, checked through other
    functions than the rules themselves: E and every E_min value keep the
    transmission length in units of the column (the mine column is 200 times the
    model's), R's rule composes (two refinements = one) and is the identity at the
    same cell, the mine's R is the refined model's, and the E_min knots move with
    the geometry."""
    from jaxcave import scenarios as sc

    c = sc.physical_model_coupling()
    m = S.scale_coupling(c, 0.02, 2.0, 200.0)
    np.testing.assert_allclose(m.E_min.knots_x, 200 * np.asarray(c.E_min.knots_x))
    for lab, mine in [(c.E, m.E), *zip(c.E_min.values, m.E_min.values, strict=True)]:
        L_lab = float(S.transmission_length(lab, 0.02))
        assert float(S.transmission_length(mine, 2.0)) == pytest.approx(200 * L_lab)
    R = float(c.R)
    two = S.scale_R(S.scale_R(R, 0.02, 0.01), 0.01, 0.005)
    assert float(two) == pytest.approx(float(S.scale_R(R, 0.02, 0.005)), rel=1e-12)
    assert float(S.scale_R(R, 0.02, 0.02)) == pytest.approx(R, rel=1e-15)
    # similarity: 2 m cells in a column 200 times larger are the model's column on
    # 1 cm cells (2 / 200 m), the refinement test_R_rule_on_refinement_measured
    # measures
    assert float(m.R) == pytest.approx(float(S.scale_R(R, 0.02, 0.01)), rel=1e-12)
    with pytest.raises(ValueError, match="cell_to_m"):
        S.scale_E(0.9, 0.02, 0.0)


def test_lateral_variance_is_eq4_and_scale_n_keeps_spread_in_d50():
    # sigma2 by enumerating Eq. 4's nine weights
    dx, dy = np.meshgrid([-1, 0, 1], [-1, 0, 1], indexing="ij")
    for n in (0.0, 3.0, 6.0):
        w = np.sqrt(1.0 + dx**2 + dy**2) ** (-n)
        assert flow.lateral_variance(n) == pytest.approx((w * dx**2).sum() / w.sum())
    n2 = flow.scale_n(6.0, 0.02, 0.004, 2.0, 0.7)
    lhs = flow.lateral_variance(n2) * 2.0 / 0.7
    assert lhs == pytest.approx(flow.lateral_variance(6.0) * 0.02 / 0.004, rel=1e-9)
    # same cell in d50 units: same n
    assert flow.scale_n(4.0, 0.02, 0.004, 2.0, 0.4) == pytest.approx(4.0, abs=1e-9)
    with pytest.raises(ValueError, match="too small in d50"):
        flow.scale_n(0.5, 0.02, 0.004, 0.02, 0.02)


def test_ca_stress_default_walls_are_the_calibrations():
    grid = S.StressGrid(jnp.full((5, 4, 12), 1420.0), 0.02)
    p = S.CAStressParams(0.95, 3.0)
    default = S.ca_stress(grid, p).load_N
    ren = S.ca_stress(grid, p, boundary=S.RenormaliseAtWalls()).load_N
    drop = S.ca_stress(grid, p, boundary=S.DropAtWalls()).load_N
    np.testing.assert_array_equal(np.asarray(default), np.asarray(ren))
    assert float(jnp.sum(drop[..., 0])) < 0.9 * float(jnp.sum(ren[..., 0]))


def test_mine_scenario_uses_the_scaled_physical_model_calibration():
    from jaxcave import scenarios as sc

    stress, _, _ = sc.mine_coupling()
    cal = sc.CALIBRATED_STRESS
    assert float(stress.E) == pytest.approx(float(S.scale_E(E0, C0, 2.0, 200.0)))
    assert float(stress.R) == pytest.approx(float(S.scale_R(cal["R"], C0, 2.0, 200.0)))
    np.testing.assert_allclose(
        stress.E_min.knots_x, 200 * np.asarray(cal["E_min_knots_m"])
    )
    # the calibrated Castro et al. column with the default walls: 19.2 kPa
    # against 19.65 measured (9.1 kPa with DropAtWalls)
    from jaxcave.data import load_stress_static_models

    m = {x.test: x for x in load_stress_static_models()}[3]
    p = S.CAStressParams(m.E_percent_calibrated / 100, m.s_mean)
    res = S.ca_stress(S.static_model_grid(m), p, save_field=False)
    kPa = float(res.base_stress_Pa.mean()) / 1e3
    assert kPa == pytest.approx(m.sigma_exp_mean_kPa, rel=0.025)
