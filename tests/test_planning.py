"""The thesis's planning relations (chapter 2, 3.3) against hand-computed values
of the printed equations and against Table 1; validity ranges at the boundary."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import planning as pl

# --- Eq. 2.1 Kvapil ---------------------------------------------------------------


def test_kvapil_eq_2_1_hand_values():
    # a = sqrt(1.4 (5 d50)^2): d50 = 0.5 m -> sqrt(1.4 * 6.25) = sqrt(8.75)
    assert float(pl.kvapil_opening_width(0.5)) == pytest.approx(8.75**0.5, rel=1e-14)
    # d50 = 0.2 m -> sqrt(1.4) = 1.183216
    assert float(pl.kvapil_opening_width(0.2)) == pytest.approx(1.1832159566, 1e-9)
    assert pl.KVAPIL_WIDTH_PER_D50 == pytest.approx(5.9160797831, rel=1e-10)


@pytest.mark.parametrize("bad", [0.0, -0.3, float("nan")])
def test_kvapil_range(bad):
    with pytest.raises(ValueError, match=r"d50_m: expected .*> 0"):
        pl.kvapil_opening_width(bad)


def test_kvapil_checked_inside_jit():
    import equinox as eqx

    with pytest.raises(
        (eqx.EquinoxRuntimeError, jax.errors.JaxRuntimeError), match="d50_m"
    ):
        eqx.filter_jit(pl.kvapil_opening_width)(jnp.asarray(-1.0))


# --- Eqs. 2.2-2.4 ----------------------------------------------------------------


def test_ellipsoid_eq_2_2_hand_values():
    # phi = 45 deg: tan = 1, D = 5 d80
    assert float(pl.ellipsoid_diameter(1.2, 45.0)) == pytest.approx(6.0, rel=1e-12)
    # phi = 40 deg: tan 40 = 0.8390996, ^7 = 0.2928828 -> D = 5 / 0.2928828
    t7 = 0.83909963117728**7
    assert float(pl.ellipsoid_diameter(1.0, 40.0)) == pytest.approx(5 / t7, 1e-12)
    assert 5 / t7 == pytest.approx(17.0716, abs=1e-4)


@pytest.mark.parametrize(
    "d80,phi,field",
    [(0.0, 40.0, "d80_m"), (1.0, 0.0, "phi_deg"), (1.0, 90.0, "phi_deg")],
)
def test_ellipsoid_range(d80, phi, field):
    with pytest.raises(ValueError, match=field):
        pl.ellipsoid_diameter(d80, phi)


def test_friction_angle_eq_2_3_hand_values():
    # phi = 100 Cu / (1 + 2.332 Cu)
    assert float(pl.friction_angle_from_cu(1.0)) == pytest.approx(100 / 3.332, 1e-14)
    assert float(pl.friction_angle_from_cu(2.0)) == pytest.approx(200 / 5.664, 1e-14)
    with pytest.raises(ValueError, match=r"cu: expected >= 1"):
        pl.friction_angle_from_cu(0.9)


def test_interaction_diameter_eq_2_4():
    assert float(pl.interaction_diameter(15.0, 12.0)) == 27.0
    with pytest.raises(ValueError, match="imz_diameter_m"):
        pl.interaction_diameter(15.0, 0.0)
    with pytest.raises(ValueError, match="drawpoint_spacing_m"):
        pl.interaction_diameter(-1.0, 12.0)


# --- Eqs. 2.5-2.6 Laubscher ------------------------------------------------------


def test_dcf_eq_2_6_hand_values():
    # DCF = 1 - 0.055 d_e / 100: d_e = 500 t -> 0.725; 0 t -> 1
    assert float(pl.draw_control_factor(500.0)) == pytest.approx(0.725, rel=1e-14)
    assert float(pl.draw_control_factor(0.0)) == 1.0
    with pytest.raises(ValueError, match=r"std_t: expected .*1818\.18"):
        pl.draw_control_factor(2000.0)
    with pytest.raises(ValueError, match="std_t"):
        pl.draw_control_factor(-1.0)


def test_laubscher_eq_2_5_hand_values():
    # H_dc = 100 m, sf = 1.12, H_iz = 40 m, DCF = 0.725:
    # 100 (112 - 40) / 112 * 0.725 = 46.607142857
    de = pl.laubscher_dilution_entry(100.0, 1.12, 40.0, 0.725)
    assert float(de) == pytest.approx(100 * 72 / 112 * 0.725, rel=1e-14)
    assert float(de) == pytest.approx(46.607142857, rel=1e-9)
    # perfect draw control and no interaction zone: the whole column
    assert float(pl.laubscher_dilution_entry(80.0, 1.08, 0.0)) == pytest.approx(100.0)
    assert pl.swell_factor("fine") == 1.16 and pl.swell_factor("coarse") == 1.08


@pytest.mark.parametrize(
    "args,field",
    [
        ((0.0, 1.12, 10.0, 1.0), "column_height_m"),
        ((100.0, 1.2, 10.0, 1.0), "swell"),
        ((100.0, 1.0, 10.0, 1.0), "swell"),
        ((100.0, 1.12, -1.0, 1.0), "interaction_height_m"),
        ((100.0, 1.12, 113.0, 1.0), "interaction_height_m"),
        ((100.0, 1.12, 10.0, 0.0), "dcf"),
        ((100.0, 1.12, 10.0, 1.5), "dcf"),
    ],
)
def test_laubscher_range(args, field):
    with pytest.raises(ValueError, match=field):
        pl.laubscher_dilution_entry(*args)
    with pytest.raises(ValueError, match="fragmentation"):
        pl.swell_factor("medium-fine")


def test_monthly_std_from_schedule():
    # two periods of 91.3125 days (3 months): period tonnes / 3 per month
    days = 3 * pl.DAYS_PER_MONTH
    t = np.array([[300.0, 600.0, 0.0], [300.0, 300.0, 900.0]])
    # period 0: monthly [100, 200] -> std 50; period 1: [100, 100, 300] -> std
    # sqrt(((-66.67)^2 * 2 + 133.33^2) / 3) = 94.28
    want = (50.0 + np.std([100.0, 100.0, 300.0])) / 2
    assert pl.monthly_extraction_std(t, days) == pytest.approx(want, rel=1e-12)
    assert np.isnan(pl.monthly_extraction_std(np.array([[1.0, 0.0]]), 30.0))
    with pytest.raises(ValueError, match="period_days"):
        pl.monthly_extraction_std(t, 0.0)


def test_interaction_height_from_zone():
    mz = np.zeros((5, 1, 10), bool)
    mz[[0, 4], 0, :] = True  # two drawpoint columns
    mz[:, 0, 6:] = True  # merged from level 6
    cells = [[(0, 0, 0)], [(4, 0, 0)]]
    assert pl.interaction_height(mz, cells, 2.0, coverage=1.0) == 12.0
    mz[2, 0, 6] = False  # a hole at level 6: full coverage from level 7
    assert pl.interaction_height(mz, cells, 2.0, coverage=1.0) == 14.0
    assert pl.interaction_height(mz, cells, 2.0, coverage=0.8) == 12.0
    assert math.isnan(pl.interaction_height(mz[:, :, :6], cells, 2.0))


# --- Eq. 2.8 UI / SUI ---------------------------------------------------------------


def test_ui_eq_2_8_hand_values_line():
    # three mutual neighbours drawing 100, 50, 0 t
    t = jnp.asarray([100.0, 50.0, 0.0])
    ui, sui, delta = pl.uniformity_index(t, np.ones((3, 3), bool))
    # p = 0: Delta = 1; group {0, 1}: t_max 100, t_min 50, n 2, sum (100-t_i) = 50
    # SUI = 99/89 * (100 - 50) / (100^2 * 2) * 50 = 99/89 * 0.125
    assert float(sui[0]) == pytest.approx(99 / 89 * 0.125, rel=1e-14)
    assert float(ui[0]) == pytest.approx(1 + 99 / 89 * 0.125, rel=1e-14)
    # p = 1 draws the group's minimum: SUI = 0, UI = Delta = 1
    assert float(sui[1]) == 0.0 and float(ui[1]) == 1.0
    assert np.isnan(float(ui[2])) and float(delta[2]) == 0.0


def test_ui_eq_2_8_centre_of_3x3():
    # centre draws 100 t, eight neighbours 10 t each: group of 9,
    # SUI = 99/89 * (100 - 10) / (100^2 * 9) * 8 * 90 = 99/89 * 0.72
    xy = np.array([(i, j) for j in range(3) for i in range(3)], float) * 15.0
    nb = pl.neighbours_within(xy, pl.default_neighbour_radius(xy))
    assert nb[4].sum() == 8 and nb[0].sum() == 3
    t = np.full(9, 10.0)
    t[4] = 100.0
    ui, sui, delta = pl.uniformity_index(jnp.asarray(t), nb)
    assert float(sui[4]) == pytest.approx(99 / 89 * 0.72, rel=1e-14)
    assert float(delta[4]) == 0.0
    # uniform draw: SUI = 0 everywhere (Eq. 2.8's "absolutely uniform")
    ui, sui, _ = pl.uniformity_index(jnp.full(9, 7.0), nb)
    np.testing.assert_array_equal(np.asarray(sui), 0.0)
    # near-isolated draw tends to Gamma * 8 / 9 < 1 (the thesis's 0..1 range)
    t = np.full(9, 1e-9)
    t[4] = 1.0
    _, sui, _ = pl.uniformity_index(jnp.asarray(t), nb)
    assert float(sui[4]) == pytest.approx(99 / 89 * 8 / 9, rel=1e-6)
    assert float(sui[4]) < 1.0


def test_ui_batched_and_errors():
    nb = np.ones((3, 3), bool)
    t = jnp.asarray([[100.0, 50.0, 0.0], [1.0, 1.0, 1.0]])
    ui, _, _ = jax.jit(pl.uniformity_index)(t, nb)
    assert ui.shape == (2, 3) and float(ui[1, 0]) == 0.0
    with pytest.raises(ValueError, match=r"neighbours: expected a \(3, 3\)"):
        pl.uniformity_index(t, np.ones((2, 2), bool))
    with pytest.raises(ValueError, match="tonnes"):
        pl.uniformity_index(jnp.asarray([1.0, -1.0, 0.0]), nb)


# --- Table 1 ----------------------------------------------------------------------


def test_table1_bundled_as_in_the_thesis():
    rows = pl.load_uniformity_table()
    got = [
        (r.mine, r.sector, r.pct_tonnes_isolation, r.pct_tonnes_uniform_semi,
         r.dilution_entry_pct)
        for r in rows
    ]  # fmt: skip
    assert got == [
        ("El Salvador", "Inca Norte", 34, 66, 57),
        ("El Salvador", "Inca Central", 57, 43, 41),
        ("El Teniente", "Quebrada Teniente", 19, 81, 62),
        ("El Teniente", "Teniente 4", 34, 66, 54),
    ]
    assert all(r.pct_tonnes_isolation + r.pct_tonnes_uniform_semi == 100 for r in rows)
    assert any("Table 1" in line for line in pl.uniformity_table_provenance())


def test_table1_relation_hand_fit():
    # least squares by hand: mean x 36, mean y 53.5, Sxx 738, Sxy -415
    a, b = pl.table1_fit()
    assert b == pytest.approx(-415 / 738, rel=1e-14)
    assert a == pytest.approx(53.5 + 415 / 738 * 36, rel=1e-14)
    # the relation reproduces Table 1 within its scatter (max residual 2.4 points)
    for r in pl.load_uniformity_table():
        pred = float(pl.dilution_entry_from_isolation(r.pct_tonnes_isolation))
        assert abs(pred - r.dilution_entry_pct) < 2.5
    # more tonnes in isolation, earlier dilution entry (the table's trend)
    assert float(pl.dilution_entry_from_isolation(57.0)) < float(
        pl.dilution_entry_from_isolation(19.0)
    )
    with pytest.raises(ValueError, match=r"pct_isolation: expected in \[19, 57\]"):
        pl.dilution_entry_from_isolation(70.0)


def test_isolated_tonnage_pct():
    t = jnp.asarray([[10.0, 30.0], [20.0, 40.0]])
    ui = jnp.asarray([[0.5, 2.0], [jnp.nan, 1.0]])
    # UI >= 1: 30 + 40 of 100 t
    assert float(pl.isolated_tonnage_pct(t, ui, 1.0)) == pytest.approx(70.0)
    with pytest.raises(ValueError, match="isolated_ui"):
        pl.isolated_tonnage_pct(t, ui, 0.0)


# --- 3.3 hang-up indicators ----------------------------------------------------------


def test_hangup_ratios_and_levels():
    r = pl.opening_ratio(4.0, jnp.asarray([1.0, 0.5, jnp.nan]))
    np.testing.assert_allclose(np.asarray(r)[:2], [4.0, 8.0])
    lv = pl.hangup_risk_level(r, (pl.ORE_PASS_RATIO,))
    np.testing.assert_array_equal(np.asarray(lv), [1, 0, -1])  # 4 < 5: high
    assert pl.risk_names(1) == ("low", "high")
    lv = pl.hangup_risk_level(jnp.asarray([2.0, 4.0, 6.0]), (3.0, 5.0))
    np.testing.assert_array_equal(np.asarray(lv), [2, 1, 0])
    assert float(pl.drawbell_volume_ratio(1000.0, 2.0)) == 125.0
    with pytest.raises(ValueError, match="thresholds: expected increasing"):
        pl.hangup_risk_level(r, (5.0, 3.0))
    with pytest.raises(ValueError, match="opening_width_m"):
        pl.opening_ratio(0.0, 1.0)
    with pytest.raises(ValueError, match="fragment_m"):
        pl.opening_ratio(4.0, -1.0)


def test_largest_fragment_from_classes():
    sizes = jnp.asarray([100.0, 50.0, 25.0, 12.5])
    f = jnp.asarray([0.0, 0.005, 0.5, 0.495])
    # 1 % tail: the coarsest class past 1 % is the one retained on 25 mm,
    # whose upper edge is 50 mm
    assert float(pl.largest_fragment_m(f, sizes)) == pytest.approx(0.05)
    # tail 0: the coarsest non-empty class (on 50 mm, up to 100 mm)
    assert float(pl.largest_fragment_m(f, sizes, tail=0.0)) == pytest.approx(0.1)
    # mass on the top sieve: one sieve step above it (200 mm)
    f2 = jnp.asarray([0.3, 0.3, 0.2, 0.2])
    assert float(pl.largest_fragment_m(f2, sizes)) == pytest.approx(0.2)
    assert np.isnan(float(pl.largest_fragment_m(jnp.zeros(4), sizes)))


# --- second methods and gradients ---------------------------------------------


def _ui_loop(t, nb):
    """Eq. 2.8 drawpoint by drawpoint, in plain Python (the interpretation of the
    module docstring: the group of p and its active neighbours)."""
    D = len(t)
    ui, sui = np.full(D, np.nan), np.full(D, np.nan)
    for p in range(D):
        if t[p] <= 0:
            continue
        nbrs = [i for i in range(D) if i != p and nb[p, i]]
        delta = sum(1 for i in nbrs if t[i] <= 0)
        group = [p] + [i for i in nbrs if t[i] > 0]
        tmax = max(t[i] for i in group)
        tmin = min(t[i] for i in group)
        s = sum(tmax - t[i] for i in group)
        sui[p] = 99 / 89 * (t[p] - tmin) / (tmax**2 * len(group)) * s
        ui[p] = delta + sui[p]
    return ui, sui


@pytest.mark.parametrize("seed", range(4))
def test_ui_matches_a_loop(seed):
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 60, (11, 2))
    nb = pl.neighbours_within(xy, 25.0)
    t = rng.uniform(0, 500, 11) * (rng.random(11) > 0.3)
    ui, sui, _ = pl.uniformity_index(jnp.asarray(t), nb)
    want_ui, want_sui = _ui_loop(t, nb)
    np.testing.assert_allclose(np.asarray(ui), want_ui, rtol=1e-13)
    np.testing.assert_allclose(np.asarray(sui), want_sui, rtol=1e-13)


def test_gradients_match_finite_differences():
    """The relations differentiate (so they can sit inside a calibration)."""

    def fd(f, x, h=1e-6):
        fj = jax.jit(f)  # one compilation instead of one per eager op
        return (fj(jnp.asarray(x + h)) - fj(jnp.asarray(x - h))) / (2 * h)

    de = lambda hiz: pl.laubscher_dilution_entry(100.0, 1.12, hiz, 0.8)  # noqa: E731
    g = float(jax.jit(jax.grad(de))(jnp.asarray(30.0)))
    assert g == pytest.approx(-100 * 0.8 / 112, rel=1e-12)  # d DE / d H_iz
    assert g == pytest.approx(float(fd(de, 30.0)), rel=1e-6)
    dd = lambda phi: pl.ellipsoid_diameter(0.5, phi)  # noqa: E731
    assert float(jax.jit(jax.grad(dd))(jnp.asarray(38.0))) == pytest.approx(
        float(fd(dd, 38.0)), rel=1e-6
    )
    nb = np.ones((3, 3), bool)
    sui0 = lambda x: pl.uniformity_index(  # noqa: E731
        jnp.stack([x, jnp.asarray(50.0), jnp.asarray(20.0)]), nb
    )[1][0]
    assert float(jax.jit(jax.grad(sui0))(jnp.asarray(100.0))) == pytest.approx(
        float(fd(sui0, 100.0)), rel=1e-6
    )
    share = lambda T: pl.waterfill(  # noqa: E731
        T, jnp.ones(3), jnp.asarray([10.0, 50.0, 50.0])
    )[1]
    # above the first cap the two free drawpoints split what is left: d/dT = 1/2
    dshare = jax.jit(jax.grad(share))
    assert float(dshare(jnp.asarray(60.0))) == pytest.approx(0.5, rel=1e-12)
