"""Calibration reports: an unconverged parameter is reported as not identified,
one warning line per fit, units in the table's headers."""

import warnings

from jaxcave import _cli, stress
from jaxcave.calibration import ConvergenceWarning
from jaxcave.data import load_stress_static_models


def _result(model, converged, mean_kPa, std_kPa):
    return stress.StaticCalibration(
        model, (2, 2, 2), stress.CAStressParams(0.9725, 49.67, 50.19),
        mean_kPa, std_kPa, converged, 200, "Fit DID NOT CONVERGE after 200 steps", 0.0,
    )  # fmt: skip


def test_unconverged_parameters_are_not_identified():
    from jaxcave.stress._ca_calibration import calibration_table

    model = load_stress_static_models()[1]  # Orellana
    # mean met (E identified), std missed by 3.5 % (s not): as the Orellana fit
    stuck = _result(
        model, False, model.sigma_exp_mean_kPa, 0.965 * model.sigma_exp_std_kPa
    )
    lines = calibration_table([stuck]).splitlines()
    assert "kPa" in lines[1] and "%" in lines[1]  # the units row
    row = lines[2]
    assert "49.67" not in row and "50.19" not in row and row.count("n.i.") == 2
    assert "97.25" in row  # E: its target was met
    assert lines[-1].startswith("n.i.: not identified")
    # both targets missed: nothing identified
    lost = _result(model, False, 0.5 * model.sigma_exp_mean_kPa, 0.5)
    assert calibration_table([lost]).splitlines()[2].count("n.i.") == 3
    # converged: the values, no footnote
    good = _result(model, True, 1.0, 1.0)
    text = calibration_table([good])
    assert "49.67" in text and "n.i." not in text


def test_the_warning_is_printed_once(tmp_path, capsys, monkeypatch):
    model = load_stress_static_models()[1]

    def stuck(m, **k):
        # as jaxcave.calibration.least_squares does for a fit that stops early
        warnings.warn("Fit DID NOT CONVERGE", ConvergenceWarning, stacklevel=2)
        return _result(m, False, m.sigma_exp_mean_kPa, 0.5 * m.sigma_exp_std_kPa)

    monkeypatch.setattr(stress, "calibrate_static_model", stuck)
    monkeypatch.setattr(
        "jaxcave.data.load_stress_static_models", lambda path=None: [model]
    )
    with warnings.catch_warnings(record=True) as shown:
        warnings.simplefilter("always")  # what a user's interpreter would show
        assert _cli.main(["calibrate", "stress", "--out", str(tmp_path), "-q"]) == 0
    err = capsys.readouterr().err
    assert err.count("did not converge") == 1, err
    assert not [w for w in shown if issubclass(w.category, ConvergenceWarning)]
