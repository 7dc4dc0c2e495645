"""The calibrated constants are derived: shipped as JSON with provenance by the
calibration experiments, loaded by the scenarios, and reproduced by a rerun."""

import math

import jax
import numpy as np
import pytest

from jaxcave import scenarios as sc

PROVENANCE = ("command", "commit", "date", "machine", "seed", "mode")


@pytest.mark.parametrize("name", ["flow", "stress"])
def test_shipped_calibration_has_provenance(name):
    rec = sc.load_calibration(name)
    p = rec["provenance"]
    missing = [k for k in PROVENANCE if k not in p]
    assert not missing, f"{name}.json provenance lacks {missing}"
    assert p["mode"] == "full", "a calibration is shipped from a full run"
    script = "flow_calibration.py" if name == "flow" else "stress_draw_strategies.py"
    assert script in p["command"] and "--write-calibration" in p["command"]


def test_scenarios_load_the_shipped_values():
    v = sc.load_calibration("flow")["values"]
    assert sc.CALIBRATED_FLOW == {k: v[k] for k in ("n", "m", "threshold", "order")}
    p = sc.calibrated_flow_params()
    assert (float(p.n), p.threshold, p.order) == (v["n"], v["threshold"], v["order"])
    assert p.order == "sequential"  # the fit's order, given explicitly
    s = sc.load_calibration("stress")["values"]
    assert sc.CALIBRATED_STRESS["R"] == s["R"]
    # the stress calibration was made on the shipped flow: rerunning the flow
    # calibration without the stress one leaves them inconsistent, caught here
    assert s["flow"] == sc.CALIBRATED_FLOW
    # and the mine scenario's stress coupling is built from it (scaled by 200)
    from jaxcave.stress import scale_R

    stress, _, _ = sc.mine_coupling()
    C0 = sc.PHYSICAL_MODEL["cell_size_m"]
    assert float(stress.R) == pytest.approx(float(scale_R(s["R"], C0, 2.0, 200.0)))


def test_el_salvador_states_its_flow_law():
    s = sc.el_salvador_scenario(0.1)
    p = s.flow_params
    assert (float(p.n), float(p.m), p.threshold, p.order) == (3.4, 0.4, 1, "sequential")
    assert "threshold 1" in s.notes and "sequential" in s.notes


def test_write_calibration_refuses_an_unknown_name():
    with pytest.raises(ValueError, match="calibration name"):
        sc.calibration_path("bccm")


@pytest.mark.slow
def test_flow_calibration_rerun_reproduces_n_within_its_standard_error():
    """The quick rerun of experiments/flow_calibration.py: 16 replicates on other
    keys than the shipped fit's, 3 Gauss-Newton steps from the shipped n, at the
    shipped threshold; n within 4 combined standard errors."""
    jax.config.update("jax_enable_x64", True)
    v = sc.load_calibration("flow")["values"]
    keys = jax.random.split(jax.random.key(7), 16)
    f = sc.fit_isolated_draw(
        v["threshold"], keys, n0=v["n"], steps=3, order=v["order"], log=lambda *a: 0
    )
    tol = 4 * math.hypot(f["n_se"], v["n_se"])
    assert abs(f["n"] - v["n"]) <= tol, (f["n"], f["n_se"], v)
    assert np.isfinite(f["n_se"]) and f["n_se"] > 0
