"""``jaxcave run`` with a ``[coupling]`` table: the coupled driver's BCCM sizes in the
report, tonnes conserved against the simulator's own records, the zero-coupling limit
equal to the flow-only run, and bad coupling fields refused in one line (exit 2)."""

import csv
import json
import re
import shutil

import jax
import numpy as np
import pytest

from jaxcave import _cli, runner

BUNDLED = runner.bundled_scenario_path().parent


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _f(cell):
    return float("nan") if cell == "" else float(cell)


def _copy(tmp, name, edit=None):
    """The bundled folder in ``tmp``; ``NAME.toml`` edited by ``edit(text)``."""
    d = tmp / "sc"
    if not d.exists():
        shutil.copytree(BUNDLED, d)
    path = d / f"{name}.toml"
    if edit is not None:
        path.write_text(edit(path.read_text()))
    return path


def _no_figures(text):
    return text.replace("figures = true", "figures = false").replace(
        "fields = true", "fields = false"
    )


@pytest.fixture(scope="module")
def coupled(tmp_path_factory):
    """The bundled coupled demo, one replicate: (inputs, result, output folder)."""
    jax.config.update("jax_enable_x64", True)
    tmp = tmp_path_factory.mktemp("coupled")
    # stress every 3rd period (2 readings + the initial one) keeps the test short;
    # figures and fields on for the stress outputs
    path = _copy(
        tmp,
        "demo_coupled",
        lambda t: (
            t.replace("interval = 1 ", "interval = 3 ")
            .replace("figures = false", "figures = true")
            .replace("fields = false", "fields = true")
        ),
    )
    sc = runner.load_scenario(path)
    inputs = runner.build_inputs(sc)
    res = runner.simulate_scenario(inputs, replicates=1, progress=False)
    out = runner.write_outputs(res, tmp / "out")
    return inputs, res, out


def test_coupled_report_has_ordered_bccm_sizes_and_conserves_tonnes(coupled):
    inputs, res, out = coupled
    rows = _read(out / runner.REPORT)
    assert {"d10_m", "d50_m", "d80_m", "d50_cell_m"} <= set(rows[0])
    drawn = [r for r in rows if float(r["tonnes"]) > 0]
    assert drawn
    for r in drawn:
        d10, d50, d80 = (_f(r[k]) for k in ("d10_m", "d50_m", "d80_m"))
        assert 0 < d10 <= d50 <= d80
        # the BCCM reports sizes after breakage: never coarser than the initial PSD
        # of the coarsest material (Rosin-Rammler through ore d10 0.3, d50 0.6 m)
        assert d50 <= 0.6 * (1 + 1e-9)
    # breakage happened somewhere (alpha > 0, stress > 0): d50 fell below 0.6 m
    assert min(_f(r["d50_m"]) for r in drawn) < 0.59
    P, D = inputs.schedule.shape
    # report tonnes = the simulator's PeriodRecord tonnes, to the CSV's 15
    # significant digits
    ton = np.asarray([float(r["tonnes"]) for r in rows]).reshape(P, D)
    np.testing.assert_allclose(ton, np.asarray(res.history.tonnes)[0], rtol=5e-15)
    # ... and = the tonnes the BCCM report blended, counted independently from the
    # extraction log (cell by cell, density x volume); float sums in another order
    np.testing.assert_allclose(ton, res.frag_report["tonnes"][0], rtol=1e-12)
    s = json.loads((out / runner.SUMMARY).read_text())
    c = s["coupling"]
    assert (
        c["stress"]["R"] == 0.29
        and c["stress"]["interval"] == 3
        and c["stress"]["E_min"] == [0.95, 0.9, 0.85]
    )
    assert c["fragmentation"]["alpha"] == 0.002
    assert c["fragmentation"]["psd_values_m"]["ore"]["d50_m"] == 0.6
    assert c["period_days"] == [30.0] * P
    assert any(n.startswith("[coupling] coupled run") for n in s["notes"])
    assert s["totals_t"]["drawn_mean"] == pytest.approx(float(ton.sum()), rel=1e-12)


def test_coupled_stress_fields_equal_an_independent_ca_stress(coupled):
    """The .vti's sigma_v_MPa is ca_stress of the final flow state (built here from
    the public coupled.stress_grid, with the run's s-field key), and sigma_v_ratio
    is that over ca_stress of the undrawn model: same code path as the driver's
    readings, but through ``key=`` (level-by-level normals), not the driver's
    pre-drawn ``eps``."""
    pytest.importorskip("pyevtk")
    from jaxcave import coupled as cp, flow, io
    from jaxcave.stress import CAStressParams, FlowCondition, ca_stress

    inputs, res, out = coupled
    c = inputs.coupling.stress
    skey = cp.stress_key_for(jax.random.key(inputs.scenario.seed))

    def sigma(state):
        grid, h = cp.stress_grid(state, c.window)
        r = ca_stress(
            grid,
            CAStressParams(c.E, c.mu_s, c.sigma_s),
            key=skey,
            flow=FlowCondition(c.R, c.E_min, movement_height_m=h),
            boundary=c.boundary,
        )
        return np.where(np.asarray(flow.cell_markers(state)) >= 0, r.stress_Pa, np.nan)

    final = flow.replicate(res.states, 0)
    s1 = sigma(final)
    s0 = sigma(flow.init_state(inputs.block_model, inputs.drawpoints))
    vti = io.read_vti(out / "fields" / "blocks.vti")["cell_data"]
    got = vti["sigma_v_MPa"]
    assert got.shape == inputs.block_model.shape
    # NaN exactly where the final state has no parcel
    np.testing.assert_array_equal(np.isnan(got), np.isnan(s1))
    assert np.nanmax(s1) > 0
    # same sums in the same order; the s field of eps equals key's to the bit
    np.testing.assert_allclose(got, s1 / 1e6, rtol=1e-12, atol=0)
    ok = np.isfinite(s1) & (s0 > 0)
    np.testing.assert_allclose(vti["sigma_v_ratio"][ok], (s1 / s0)[ok], rtol=1e-12)
    assert np.isnan(vti["sigma_v_ratio"][~ok]).all()
    # the draw relaxes the stress somewhere (ratio < 1) and arches it elsewhere
    assert np.nanmin(vti["sigma_v_ratio"]) < 1 < np.nanmax(vti["sigma_v_ratio"])
    for name in ("stress.png", "stress_extraction_level.png"):
        png = (out / "figures" / name).read_bytes()
        assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000, name
    # the probe series: row 0 is the pre-draw reading (ratio 1), then every 3rd
    ps = res.stress["probes"]
    assert ps["names"] == ["drawpoints", "other_caved"]
    np.testing.assert_array_equal(ps["period"], [0, 3, 6])
    np.testing.assert_allclose(ps["ratio"][0], 1.0, rtol=1e-12)


def _zero_coupling(text):
    text = _no_figures(text).replace("replicates = 4", "replicates = 2")
    return text + (
        "\n[coupling.fragmentation]\nalpha = 0.0\nbeta = 1.0\nucs = 50.0\n"
        "[coupling.fragmentation.psd.ore]\nd10 = 0.3\nd50 = 0.6\ncu = 2.5\n"
        '[coupling.fragmentation.psd.waste]\nd10 = 0.1\nd50 = "MeanDia"\n'
    )


def test_zero_alpha_without_stress_reproduces_the_flow_only_report(tmp_path):
    jax.config.update("jax_enable_x64", True)
    flow_only = _copy(tmp_path, "demo", lambda t: _no_figures(t).replace(
        "replicates = 4", "replicates = 2"))  # fmt: skip
    a = runner.run(flow_only, tmp_path / "a", progress=False)
    shutil.copy(flow_only, flow_only.with_name("zero.toml"))
    zero = _copy(tmp_path, "zero", lambda t: _zero_coupling(t.replace(
        "replicates = 2", "replicates = 4")))  # fmt: skip
    b = runner.run(zero, tmp_path / "b", progress=False)
    for name in (runner.REPORT, runner.REPLICATE_REPORT):
        ra, rb = _read(a / name), _read(b / name)
        assert len(ra) == len(rb)
        for x, y in zip(ra, rb, strict=True):
            # alpha = 0: d50 never changes, so the flow draws the same cells with
            # the same keys: every flow column is equal as written
            for k, v in x.items():
                key = "d50_cell" + k[3:] if k.startswith("d50_m") else k
                if k.startswith(("CU_PCT", "d50_m")):
                    # tonnage-weighted means (grades, d50): the carried UCS
                    # attribute changes the attribute array's shape, so sums may
                    # round differently (1 ulp seen in both); tonnes, counts and
                    # every other column stay exactly equal
                    assert _f(y[key]) == pytest.approx(_f(v), rel=1e-12, nan_ok=True)
                else:
                    assert y[key] == v, (name, k)
            if name == runner.REPLICATE_REPORT and float(y["tonnes"]) > 0:
                assert _f(y["d10_m"]) <= _f(y["d50_m"]) <= _f(y["d80_m"])
    sb = json.loads((b / runner.SUMMARY).read_text())
    assert sb["coupling"]["stress"] is None
    assert sb["coupling"]["fragmentation"]["psd_values_m"]["waste"]["d50_m"] == 0.3


_BAD = [
    ("E = 0.9895", "E = 1.5", r"'coupling\.stress\.E'.*1\.5.*0\.\.1"),
    ("alpha = 0.002", "alpha = -1.0", r"'coupling\.fragmentation\.alpha'.*>= 0"),
    ("window = 1", "window = 0", r"'coupling\.stress\.window'.*integer in 1"),
    ("E_min = [0.95, 0.9, 0.85]", "E_min = [0.9, 0.8]", r"E_min'.*2 values for 3"),
    (
        "E_min_height_m = [0.0, 10.0, 30.0]",
        "E_min_height_m = [0.0, 30.0, 10.0]",
        r"E_min_height_m'.*increasing",
    ),
    ('bccm = "A"', 'bccm = "Z"', r"'coupling\.fragmentation\.bccm'.*'Z'.*A, B"),
    ("beta = 1.0", "betta = 1.0", r"'coupling\.fragmentation\.betta'.*unknown key"),
    ("d10 = 0.1", "d10 = 0.5", r"psd\.waste\.d10'.*0\.5.*d10 < d50 = 0\.3"),
    ("ucs = 0.2", 'ucs = "UCS"', r"'coupling\.fragmentation\.ucs'.*'UCS'.*no such"),
    (
        "[coupling.fragmentation.psd.waste]",
        "[coupling.fragmentation.psd.wast]",
        r"psd.*no initial PSD for material\(s\) waste",
    ),
    ("interval = 1 ", 'interval = "1" ', r"'coupling\.stress\.interval'.*integer"),
    ("d50_floor_m = 0.05", "d50_floor_m = 0", r"d50_floor_m'.*> 0"),
]


@pytest.mark.parametrize("old, new, match", _BAD, ids=[b[1] for b in _BAD])
def test_bad_coupling_field_exits_2_with_one_line(old, new, match, tmp_path, capsys):
    def edit(text):
        assert old in text
        return text.replace(old, new, 1)

    path = _copy(tmp_path, "demo_coupled", edit)
    assert _cli.main(["check", str(path)]) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1, err
    assert err.startswith(f"jaxcave: {path.resolve()}") or err.startswith(
        f"jaxcave: {path}"
    )
    assert re.search(match, err), err


def test_run_refuses_bad_coupling_before_writing(tmp_path, capsys):
    path = _copy(tmp_path, "demo_coupled", lambda t: t.replace("R = 0.29", "R = 2"))
    out = tmp_path / "out"
    argv = ["run", str(path), "--out", str(out), "--no-progress"]
    assert _cli.main(argv) == 2
    err = capsys.readouterr().err
    assert len(err.strip().splitlines()) == 1 and "coupling.stress.R" in err
    assert not out.exists()


def test_stress_true_is_every_default():
    sc = runner.parse_coupling(BUNDLED / "x.toml", {"stress": True})
    assert sc.stress == runner.StressSpec(
        E=0.9895, mu_s=4.0, sigma_s=3.0, R=0.29,
        E_min_height_m=(0.0, 100.0, 250.0, 500.0), E_min=(0.95, 0.9, 0.85, 0.8),
        window=1, interval=1,
    )  # fmt: skip
    assert sc.fragmentation is None
    assert runner.parse_coupling(BUNDLED / "x.toml", {"stress": False}).stress is None
