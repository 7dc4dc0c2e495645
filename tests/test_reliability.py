"""Nothing trusted blindly: inputs that ``check`` accepts are runnable, and the
library refuses physically invalid input eagerly and under ``jit``.

Each test is one case a hostile user found: a schedule of 1e12 t, material ids
9999 and 2e9, a density of 1e-300, a TOML file with a BOM, a density given twice,
an extraction log too short, NaN or negative tonnes and exponents under jit, a
BCCM stress of -300 MPa, a feed summing to 2, a rising passing curve, a
percentile of 1.5, an infinite Janssen input.
"""

import csv

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import (
    _cli,
    comminution as cm,
    flow,
    jit_checks,  # the documented switch
    runner,
    stress,
)

# ------------------------------------------------ what check accepts, run runs


def _edit(path, old, new, count=1):
    text = path.read_text()
    assert old in text, (path, old)
    path.write_text(text.replace(old, new, count))


def _report(out):
    with open(out / runner.REPORT, newline="") as f:
        return list(csv.DictReader(f))


def _check_and_run(capsys, toml, out):
    rc_check = _cli.main(["check", str(toml)])
    err_check = capsys.readouterr().err
    rc_run = _cli.main(["run", str(toml), "--out", str(out), "--no-progress",
                        "--replicates", "1"])  # fmt: skip
    err_run = capsys.readouterr().err
    return (rc_check, err_check), (rc_run, err_run)


def test_huge_schedule_runs_with_a_log_bounded_by_the_cave(quiet_demo, capsys):
    sc = quiet_demo.parent
    _edit(sc / "schedule.csv", "1,DP1,120.0,30", "1,DP1,1e12,30")
    (rc, err), (rc_run, err_run) = _check_and_run(capsys, quiet_demo, sc.parent / "o")
    assert rc == 0 and rc_run == 0, (err, err_run)
    inputs = runner.build_inputs(runner.load_scenario(quiet_demo))
    n_gran = int(np.asarray(inputs.block_model.granular).sum())
    assert flow.log_capacity_for(inputs.block_model, inputs.schedule) <= n_gran + 1
    rows = _report(sc.parent / "o")
    drawn = sum(float(r["tonnes"]) for r in rows if r["drawpoint"] == "DP1")
    total = float(np.asarray(inputs.block_model.cell_tonnes)[
        np.asarray(inputs.block_model.granular)].sum())  # fmt: skip
    # DP1 draws what its column can give, not 1e12 t, and no more than the cave
    assert 0 < drawn <= total


@pytest.mark.parametrize("ids", [("9999", "10000"), ("9999", "2000000000")])
def test_material_ids_are_labels(quiet_demo, capsys, ids):
    sc = quiet_demo.parent
    ore, waste = ids
    _edit(sc / "blocks.csv", ",ore,", f",{ore},", count=10**6)
    _edit(sc / "blocks.csv", ",waste,", f",{waste},", count=10**6)
    _edit(quiet_demo, 'diluent = ["waste"]', f'diluent = ["{waste}"]')
    (rc, err), (rc_run, err_run) = _check_and_run(capsys, quiet_demo, sc.parent / "o")
    assert rc == 0 and rc_run == 0, (err, err_run)
    head = list(_report(sc.parent / "o")[0])
    t_cols = [c for c in head if c.startswith("t_")]
    assert t_cols == [f"t_{ore}", f"t_{waste}"]
    inputs = runner.build_inputs(runner.load_scenario(quiet_demo))
    assert inputs.material_labels == (ore, waste)
    assert inputs.block_model.n_materials == 2


def test_check_and_run_give_the_same_verdict_on_a_tiny_density(quiet_demo, capsys):
    sc = quiet_demo.parent
    _edit(sc / "blocks.csv", "1001.0,2001.0,501.0,2.7,", "1001.0,2001.0,501.0,1e-300,")
    (rc, err), (rc_run, err_run) = _check_and_run(capsys, quiet_demo, sc.parent / "o")
    assert rc == rc_run == 2
    assert err.strip() == err_run.strip()
    assert len(err.strip().splitlines()) == 1 and "density" in err and "1e-300" in err
    assert not (sc.parent / "o").exists()


def test_toml_with_a_byte_order_mark_reads(quiet_demo, capsys):
    quiet_demo.write_bytes(b"\xef\xbb\xbf" + quiet_demo.read_bytes())
    assert _cli.main(["check", str(quiet_demo)]) == 0, capsys.readouterr().err


def test_density_given_twice_is_refused(quiet_demo, capsys):
    _edit(quiet_demo, 'd50 = "MeanDia"', 'd50 = "MeanDia"\ndensity_kg_m3 = 2600.0')
    rc = _cli.main(["check", str(quiet_demo)])
    err = capsys.readouterr().err
    assert rc == 2 and "block_model.density_kg_m3" in err and "density column" in err


def test_seed_out_of_range_is_refused_by_the_library(quiet_demo, tmp_path):
    with pytest.raises(ValueError, match="seed"):
        runner.run(quiet_demo, tmp_path / "o", seed=2**64, progress=False)
    assert not (tmp_path / "o").exists()


# ----------------------------------------------------------- the flow library


def _model():
    nx, ny, nz = 5, 4, 6
    mat = np.zeros((nx, ny, nz), np.int32)
    mat[:, :, 3:] = 1
    bm = flow.BlockModel(mat, np.full(mat.shape, 2500.0), np.full(mat.shape, 0.3),
                         n_materials=2)  # fmt: skip
    dps = flow.Drawpoints(["a", "b"], [(1, 1, 0), (3, 2, 0)])
    return bm, dps


P = flow.FlowParams(4.0, 0.0)
KEY = jax.random.key(3)


def test_short_log_raises_instead_of_truncating():
    bm, dps = _model()
    sched = np.full((3, 2), 100.0)  # 5 cells of 20 t per period and drawpoint
    st = flow.init_state(bm, dps, log_capacity=4)
    with pytest.raises(ValueError, match="log_capacity 4"):
        flow.run_period(st, jnp.asarray(sched[0]), P, key=KEY)
    run = eqx.filter_jit(lambda s, t: flow.run_period(s, t, P, key=KEY))
    with pytest.raises(Exception, match="log_capacity 4"):
        jax.block_until_ready(run(st, jnp.asarray(sched[0])))


def test_resume_from_a_state_built_for_a_shorter_schedule_logs_every_cell():
    bm, dps = _model()
    sched = np.full((4, 2), 100.0)
    whole, _ = flow.simulate(bm, dps, sched, P, key=KEY)
    st0 = flow.init_state(bm, dps, log_capacity=flow.log_capacity_for(bm, sched[:1]))
    st1, _ = flow.simulate(bm, dps, sched[:1], P, key=KEY, state=st0)
    st2, _ = flow.simulate(bm, dps, sched[1:], P, key=KEY, state=st1)
    assert st0.geometry.log_capacity < int(whole.log_count)  # it had to grow
    log, ref = flow.extraction_log(st2), flow.extraction_log(whole)
    for k in ref:
        np.testing.assert_array_equal(log[k], ref[k])
    np.testing.assert_array_equal(np.asarray(st2.grid), np.asarray(whole.grid))


@pytest.mark.parametrize("bad", [np.nan, -5.0, np.inf])
def test_bad_tonnes_raise_eagerly_and_under_jit(bad):
    bm, dps = _model()
    st = flow.init_state(bm, dps, log_capacity=64)
    t = jnp.asarray([bad, 10.0])
    with pytest.raises(ValueError, match="tonnes"):
        flow.run_period(st, t, P, key=KEY)
    run = eqx.filter_jit(lambda s, tt: flow.run_period(s, tt, P, key=KEY))
    with pytest.raises(Exception, match="tonnes"):
        jax.block_until_ready(run(st, t))
    with pytest.raises(ValueError, match="tonnes"):
        flow.simulate(bm, dps, np.asarray([[bad, 10.0]]), P, key=KEY)


def test_nan_exponent_under_jit_raises_and_the_switch_turns_it_off():
    bm, dps = _model()
    st = flow.init_state(bm, dps, log_capacity=64)
    t = jnp.asarray([43.2, 0.0])

    def period(s, tt, n):
        return flow.run_period(s, tt, eqx.tree_at(lambda p: p.n, P, n), key=KEY)

    with pytest.raises(Exception, match="FlowParams.n"):
        jax.block_until_ready(eqx.filter_jit(period)(st, t, jnp.asarray(np.nan)))
    with jit_checks(False):  # traced afresh without the checks: no error
        fast = eqx.filter_jit(lambda s, tt, n: period(s, tt, n))
        _, rec = fast(st, t, jnp.asarray(np.nan))
    assert np.isfinite(np.asarray(rec.tonnes)).all()


# ----------------------------------------------------------------- stress


def test_ca_stress_refuses_nan_parameters_under_jit():
    g = stress.StressGrid.homogeneous((3, 3, 4), 2000.0, 1.0)

    def base(E, mu):
        return stress.ca_stress(g, stress.CAStressParams(E, mu, 0.0)).base_stress_Pa

    f = eqx.filter_jit(base)
    assert np.isfinite(np.asarray(f(jnp.asarray(0.5), jnp.asarray(1.0)))).all()
    for E, mu in ((np.nan, 1.0), (0.5, np.nan)):
        with pytest.raises(Exception, match="ca_stress"):
            jax.block_until_ready(f(jnp.asarray(E), jnp.asarray(mu)))
    with pytest.raises(ValueError, match="E"):
        stress.CAStressParams(np.nan, 1.0)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"z_m": np.inf}, "z_m"),
        ({"hydraulic_radius_m": np.inf}, "hydraulic_radius_m"),
        ({"bulk_density_kg_m3": np.inf}, "bulk_density_kg_m3"),
        ({"overload_Pa": np.inf}, "overload_Pa"),
    ],
)
def test_janssen_finite_means_finite(kw, field):
    args = dict(z_m=10.0, hydraulic_radius_m=2.0, bulk_density_kg_m3=1800.0,
                phi_deg=35.0, phi_w_deg=25.0)  # fmt: skip
    args.update(kw)
    with pytest.raises(ValueError, match=field):
        stress.janssen_vertical_stress(**args)


# ------------------------------------------------------------ comminution

SIZES = jnp.asarray([100.0, 50, 25, 12.5, 6.3, 3.2, 1.0])
FEED = jnp.asarray([0.3, 0.3, 0.2, 0.1, 0.05, 0.03, 0.02])


@pytest.mark.parametrize("sigma", [-300.0, np.nan, np.inf])
def test_bccm_refuses_bad_stress(sigma):
    m = cm.bccm_preset("A")
    with pytest.raises(ValueError, match="sigma_v_MPa"):
        m.fractions(SIZES, FEED, sigma, 1.0)
    f = eqx.filter_jit(lambda s: m.fractions(SIZES, FEED, s, 1.0))
    with pytest.raises(Exception, match="sigma_v_MPa"):
        jax.block_until_ready(f(jnp.asarray(sigma)))


def test_bccm_refuses_a_feed_that_does_not_sum_to_one():
    m = cm.bccm_preset("A")
    with pytest.raises(ValueError, match="feed_fractions"):
        m.fractions(SIZES, 2 * FEED, 3.0, 1.0)
    f = eqx.filter_jit(lambda fd: m.fractions(SIZES, fd, 3.0, 1.0))
    with pytest.raises(Exception, match="feed_fractions"):
        jax.block_until_ready(f(2 * FEED))


@pytest.mark.parametrize("rock", ["A", "B", "C", "D"])
def test_bccm_long_residence_is_finite_and_matches_reid(rock):
    # 30 MPa for 1e4 days: NaN with JAX's default of 16 squarings. Reid's closed
    # form (Paper 1 Eq. 3, distinct rates) is the independent reference. About 18
    # squarings amplify the rounding by ~2^18 (2^18 * 1e-16 ~ 3e-11), hence 1e-10
    # absolute on fractions of 1, far below any sieve's resolution.
    m = cm.bccm_preset(rock)
    out = np.asarray(m.fractions(SIZES, FEED, 30.0, 1e4))
    ref = np.asarray(m.fractions(SIZES, FEED, 30.0, 1e4, solver=cm.Reid()))
    assert np.isfinite(out).all() and (out >= -1e-12).all()
    assert out.sum() == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(out, ref, rtol=0, atol=1e-10)
    # far beyond the solver's range: an error naming the function, not NaN
    with pytest.raises(ValueError, match="BCCM.fractions"):
        m.fractions(SIZES, FEED, 1e6, 1e9)


def test_passing_to_fractions_refuses_a_rising_curve():
    rising = jnp.asarray([0.2, 0.5, 1.0])
    with pytest.raises(ValueError, match="passing"):
        cm.passing_to_fractions(rising)
    with pytest.raises(Exception, match="passing"):
        jax.block_until_ready(eqx.filter_jit(cm.passing_to_fractions)(rising))
    got = np.asarray(cm.passing_to_fractions(jnp.asarray([1.0, 0.6, 0.1])))
    np.testing.assert_allclose(got, [0.4, 0.5, 0.1])


@pytest.mark.parametrize("p", [1.5, 0.0, -0.1, np.nan])
def test_percentile_outside_zero_one_is_refused(p):
    psd = cm.PSD(SIZES, FEED)
    with pytest.raises(ValueError, match="p: expected"):
        psd.percentile(p)
    f = eqx.filter_jit(lambda q: psd.percentile(q))
    with pytest.raises(Exception, match="passing fraction"):
        jax.block_until_ready(f(jnp.asarray(p)))
    assert float(psd.percentile(1.0)) == pytest.approx(100.0)
