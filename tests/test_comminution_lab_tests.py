"""Confined-flow lab tests from CSV, the two-model BCCM comparison and its CLI.

The data are synthetic: the Table 3 presets evaluated on the reconstructed Paper 1
set-up (sieves, feed, test pressures), written as % passing. The reader must give
back exactly the fractions that generated the file, and the fits must recover the
generating parameters where Paper 1's design identifies them (S1E, Z1, Z2 always;
the alphas for rock A only, see test_comminution_fit.py).
"""

import csv

import jax.numpy as jnp
import numpy as np
import pytest

import jaxcave.comminution as cm
from jaxcave import _cli
from jaxcave.io import InputError

TAU = 0.1  # days, the Table 3 residence time


def _synthetic(rock, model="normalized"):
    sizes, feed = cm.paper1_sieves(), cm.paper1_feed()
    p = jnp.asarray(cm.bccm_test_pressures(rock))
    blank = jnp.zeros((p.shape[0], sizes.shape[0]))
    d0 = cm.BCCMTestData(sizes, feed.fractions, p, blank, jnp.asarray(TAU))
    pred = cm.bccm_predictions(cm.bccm_preset(rock, model), d0)
    return sizes, feed, p, pred


def _rows(rock, sizes, feed, p, pred, *, tau=TAU):
    rows = []
    fp = 100 * np.asarray(cm.fractions_to_passing(feed.fractions))
    for x, v in zip(np.asarray(sizes), fp, strict=True):
        rows.append([rock, "feed", "", tau, repr(float(x)), repr(float(v))])
    for k in range(p.shape[0]):
        pp = 100 * np.asarray(cm.fractions_to_passing(pred[k]))
        for x, v in zip(np.asarray(sizes), pp, strict=True):
            rows.append(
                [rock, f"P{k}", repr(float(p[k])), tau, repr(float(x)), repr(float(v))]
            )
    return rows


HEADER = ["Rock", "Test", "Pressure_MPa", "tau_day", "Size_mm", "Passing_pct"]


def _write(path, rows, header=HEADER):
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)
    return path


def test_reader_gives_back_the_generating_fractions(tmp_path):
    sizes, feed, p, pred = _synthetic("A")
    rows = _rows("A", sizes, feed, p, pred)
    rows += _rows("B", *_synthetic("B"))
    rng = np.random.default_rng(0)
    rows = [rows[i] for i in rng.permutation(len(rows))]  # any row order
    tests = cm.read_bccm_tests_csv(_write(tmp_path / "t.csv", rows))
    assert set(tests) == {"A", "B"}
    a = tests["A"]
    np.testing.assert_array_equal(np.asarray(a.data.sizes), np.asarray(sizes))
    # repr round trip of % passing, then differences: a few ulp of 100 %
    np.testing.assert_allclose(a.data.feed, feed.fractions, rtol=0, atol=1e-13)
    order = np.argsort(np.asarray(a.data.pressures_MPa))
    np.testing.assert_allclose(np.asarray(a.data.pressures_MPa)[order], p)
    np.testing.assert_allclose(
        np.asarray(a.data.measured)[order], pred, rtol=0, atol=1e-13
    )
    assert float(a.data.tau_day) == TAU
    assert sorted(a.test_names) == [f"P{k}" for k in range(p.shape[0])]
    assert a.passing_pct.shape == (p.shape[0], sizes.shape[0])
    # the override and a file without a rock column
    single = [r[1:3] + r[4:] for r in _rows("A", sizes, feed, p, pred)]
    path = _write(tmp_path / "s.csv", single, ["test", "pressure", "size", "passing"])
    (only,) = cm.read_bccm_tests_csv(path, tau_day=0.25).values()
    assert float(only.data.tau_day) == 0.25


def test_comparison_recovers_rock_a_and_nests_the_models():
    sizes, feed, p, pred = _synthetic("A")
    data = cm.BCCMTestData(sizes, feed.fractions, p, pred, jnp.asarray(TAU))
    res = cm.compare_bccm_models(data, cm.bccm_preset("C"))
    truth = cm.bccm_preset("A")
    fit = res.normalized.model
    # noise-free data: the normalized optimum is the generating model; 1e-3 as in
    # the noise-free recovery tests of test_comminution_fit.py (LM step budget)
    for got, want in (
        (fit.selection.S1E, truth.selection.S1E),
        (fit.selection.Z1, truth.selection.Z1),
        (fit.selection.Z2, truth.selection.Z2),
    ):
        assert float(got) == pytest.approx(float(want), rel=1e-3)
    assert res.normalized.mse_percent2 < 1e-6
    # nested: the 7-parameter fit starts at the 6-parameter optimum
    assert res.non_normalized.mse_percent2 <= res.normalized.mse_percent2 + abs(
        res.start_gap
    )
    assert res.ftest.dof_den == data.n_data - 7
    assert float(res.non_normalized.model.breakage.delta) > 0


def test_cli_writes_parameters_psds_and_figure(tmp_path, capsys):
    sizes, feed, p, pred = _synthetic("B")
    path = _write(tmp_path / "b.csv", _rows("B", sizes, feed, p, pred))
    out = tmp_path / "out"
    rc = _cli.main(["calibrate", "bccm", "--data", str(path), "--out", str(out)])
    assert rc == 0
    printed = capsys.readouterr().out
    assert "F test (Eq. 9)" in printed
    with open(out / "bccm_calibration.csv") as f:
        rows = list(csv.DictReader(f))
    assert [r["model"] for r in rows] == ["normalized", "non_normalized"]
    truth = cm.bccm_preset("B")
    for key, want in (("S1E", truth.selection.S1E), ("Z1", truth.selection.Z1)):
        assert float(rows[0][key]) == pytest.approx(float(want), rel=1e-3)
    assert float(rows[0]["delta"]) == 0.0 and float(rows[1]["delta"]) > 0
    assert int(rows[0]["n_data"]) == p.shape[0] * sizes.shape[0]
    with open(out / "bccm_calibration_psd.csv") as f:
        psd = list(csv.DictReader(f))
    assert len(psd) == p.shape[0] * sizes.shape[0]
    measured = np.array([float(r["measured_passing_pct"]) for r in psd])
    want = 100 * np.asarray(cm.fractions_to_passing(pred[0]))
    # CSV floats: 15 significant digits (docs/cli.md)
    np.testing.assert_array_equal(measured, [float(f"{float(v):.15g}") for v in want])
    fitted = np.array([float(r["normalized_passing_pct"]) for r in psd])
    np.testing.assert_allclose(fitted, measured, atol=1e-3)  # MSE ~ 1e-10 %^2
    png = (out / "bccm_calibration.png").read_bytes()
    assert png[:8] == b"\x89PNG\r\n\x1a\n" and len(png) > 5000


def _good(tmp_path):
    sizes, feed, p, pred = _synthetic("B")
    return _rows("B", sizes, feed, p, pred)


def _bad(rows, fn):
    rows = [list(r) for r in rows]
    fn(rows)
    return rows


def _set(i, j, v):
    def f(rows):
        rows[i][j] = v

    return f


@pytest.mark.parametrize(
    "edit, match",
    [
        (_set(10, 5, "abc"), r":12: column 'Passing_pct': value 'abc': not a number"),
        (_set(10, 5, "101"), r":12: .*between 0 and 100"),
        (_set(10, 4, "-1"), r":12: .*sieve size > 0"),
        (_set(10, 2, "0"), r":12: .*test pressure > 0"),
        (_set(10, 2, "3"), r"changes pressure"),
        (_set(11, 5, "99.9"), r"rises towards the finer sieve"),
        (_set(10, 4, "50.8"), r"sieve listed twice"),
        (_set(10, 3, "0.2"), r"share one residence time"),
        (_set(10, 3, ""), r"value is missing"),
        (lambda rows: [r.__setitem__(1, "Feed") for r in rows[9:]], r"one feed"),
        (lambda rows: rows.__delitem__(slice(9, None)), r"no tests besides the feed"),
        (lambda rows: rows.__delitem__(12), r"has sieves .* the feed has"),
    ],
)
def test_bad_files_name_line_column_and_value(tmp_path, edit, match):
    path = _write(tmp_path / "bad.csv", _bad(_good(tmp_path), edit))
    with pytest.raises(InputError, match=match):
        cm.read_bccm_tests_csv(path)


def test_missing_columns_and_time(tmp_path, capsys):
    rows = _good(tmp_path)
    path = _write(tmp_path / "a.csv", [r[:5] for r in rows], HEADER[:5])
    with pytest.raises(InputError, match="passing"):
        cm.read_bccm_tests_csv(path)
    path = _write(
        tmp_path / "b.csv", [r[:3] + r[4:] for r in rows], HEADER[:3] + HEADER[4:]
    )
    with pytest.raises(InputError, match="no residence time"):
        cm.read_bccm_tests_csv(path)
    # the CLI: one line, exit 2, nothing written
    out = tmp_path / "out"
    assert _cli.main(["calibrate", "bccm", "--data", str(path), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "no residence time" in err and "b.csv" in err
    assert not out.exists()
