"""The isolated-draw flow calibration's model and measurements (fast parts)."""

import jax
import numpy as np
import pytest

from jaxcave import flow, scenarios as sc
from jaxcave.scenarios._flow_calibration import residuals


def test_kinematic_width_in_d50_units():
    # w / d50 = 3.42 sqrt(h / d50): at h = 100 d50, w = 34.2 d50
    assert sc.kinematic_width(0.4) == pytest.approx(34.2 * 0.004)


def test_threshold_two_grows_the_imz_gradually_and_threshold_one_does_not():
    keys = jax.random.split(jax.random.key(0), 3)
    # with the score (the fit's runs ask for it; the default runs skip it)
    p2 = flow.FlowParams(6.0, 0.0, 2, score=True)
    rd2 = sc.isolated_draw_readings(p2, keys, (0.35, 1.4))
    np.testing.assert_allclose(rd2.drawn_kg, [[0.35, 1.4]] * 3, atol=0.012)
    assert np.all(rd2.height[:, 0] < 1.0)  # not the full 2.5 m at once
    assert np.all(rd2.height[:, 1] > rd2.height[:, 0])
    assert np.all(rd2.width[:, 1] >= rd2.width[:, 0])
    rd1 = sc.isolated_draw_readings(flow.FlowParams(6.0, 0.0, 1), keys, (0.35,))
    np.testing.assert_allclose(rd1.height, 2.5)  # every void climbs to the top
    res, names, idx = residuals(rd2, fit_kg=(0.35, 1.4))
    assert res.shape == (3, 2) and names[0].startswith("w - kinematic")
    assert rd2.score.shape == (3, 2, 2)
    assert np.all(rd2.score[..., 0] != 0)  # accumulated: the voids had choices
    np.testing.assert_allclose(rd2.score[..., 1], 0.0, atol=1e-9)  # uniform d50


def test_physical_model_drawpoints_footprint():
    d2 = sc.physical_model_drawpoints()
    assert len(d2) == 36 and all(len(c) == 2 for c in d2.cells)
    assert d2.cells[d2.names.index("ED5-2")] == ((17, 4, 0), (18, 4, 0))
    d1 = sc.physical_model_drawpoints(footprint=1)
    assert all(len(c) == 1 for c in d1.cells)
    with pytest.raises(ValueError, match="footprint"):
        sc.physical_model_drawpoints(footprint=3)
    d2.validate(sc.physical_model_block_model())
