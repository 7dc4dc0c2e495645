"""``grade_tonnage.csv``: a tiny report against a hand computation, and a run's table
against its drawpoint report."""

import csv

import numpy as np
import pytest

from jaxcave import runner
from jaxcave.runner._grade_tonnage import grade_tonnage_table


def test_tiny_report_by_hand():
    """Four parcels, one of unknown AU: tonnes above each cut-off and the mean
    grades of those tonnes, worked by hand."""
    t = np.array([10.0, 20.0, 30.0, 40.0])
    cu = np.array([0.5, 1.0, 1.5, 2.0])
    au = np.array([0.1, np.nan, 0.3, 0.4])
    cols = grade_tonnage_table(
        [(t, {"CU": cu, "AU": au})],
        ("CU", "AU"),
        cutoffs={"CU": np.array([0.0, 1.0, 1.75, 3.0]), "AU": np.array([0.2])},
    )
    assert cols["grade"] == ["CU"] * 4 + ["AU"]
    assert cols["cutoff"] == [0.0, 1.0, 1.75, 3.0, 0.2]
    # CU >= 0: all 100 t; CU >= 1: 90 t; CU >= 1.75: 40 t; none >= 3
    assert cols["tonnes"][:4] == [100.0, 90.0, 40.0, 0.0]
    assert cols["CU"][0] == pytest.approx((5 + 20 + 45 + 80) / 100)
    assert cols["CU"][1] == pytest.approx((20 + 45 + 80) / 90)
    assert cols["CU"][2] == pytest.approx(2.0)
    assert np.isnan(cols["CU"][3])
    # AU over the tonnes of known AU only (the 20 t parcel left out)
    assert cols["AU"][0] == pytest.approx((1 + 9 + 16) / 80)
    assert cols["AU"][1] == pytest.approx((9 + 16) / 70)
    # cut-off on AU >= 0.2: parcels 3 and 4 (the unknown one is not above)
    assert cols["tonnes"][4] == 70.0
    assert cols["CU"][4] == pytest.approx((45 + 80) / 70)


def test_replicate_percentiles_by_hand():
    """Three replicates: mean and percentiles of the tonnes above a cut-off."""
    reps = [
        (np.array([10.0, 5.0]), {"CU": np.array([1.0, 0.2])}),
        (np.array([20.0, 5.0]), {"CU": np.array([1.2, 0.1])}),
        (np.array([40.0]), {"CU": np.array([0.9])}),
    ]
    cols = grade_tonnage_table(reps, ("CU",), (50.0,), cutoffs={"CU": [0.5]})
    assert cols["tonnes_mean"] == [pytest.approx(70.0 / 3)]
    assert cols["tonnes_p50"] == [20.0]
    assert cols["CU_p50"] == [1.0]


def test_default_cutoffs_span_the_grades_drawn():
    t, cu = np.array([1.0, 1.0]), np.array([0.25, 1.25])
    cols = grade_tonnage_table([(t, {"CU": cu})], ("CU",))
    assert len(cols["cutoff"]) == 21
    assert cols["cutoff"][0] == 0.25 and cols["cutoff"][-1] == 1.25
    assert cols["tonnes"][0] == 2.0 and cols["tonnes"][-1] == 1.0


def _read(path):
    with open(path) as f:
        rows = list(csv.DictReader(f))
    return {k: [r[k] for r in rows] for k in rows[0]}


def test_run_writes_grade_tonnage_with_percentiles(quiet_demo, tmp_path):
    """The demo (4 replicates): at the lowest cut-off the tonnes of each replicate
    are everything drawn and the mean grade is the report's tonnage-weighted CU."""
    out = tmp_path / "out"
    runner.run(quiet_demo, out, progress=False)
    gt = _read(out / "grade_tonnage.csv")
    assert list(gt)[:2] == ["grade", "cutoff"]
    assert {
        "tonnes_mean",
        "tonnes_p10",
        "tonnes_p50",
        "tonnes_p90",
        "CU_PCT_p90",
    } <= set(gt)
    rep = _read(out / "drawpoint_report_replicates.csv")
    t = np.array(rep["tonnes"], float).reshape(4, -1)
    cu = np.array([float(x) if x else 0.0 for x in rep["CU_PCT"]]).reshape(4, -1)
    total = t.sum(axis=1)
    mean = (t * cu).sum(axis=1) / total
    assert float(gt["tonnes_mean"][0]) == pytest.approx(total.mean(), rel=1e-12)
    assert float(gt["tonnes_p50"][0]) == pytest.approx(
        np.percentile(total, 50), rel=1e-12
    )
    assert float(gt["CU_PCT_mean"][0]) == pytest.approx(mean.mean(), rel=1e-12)
    tonnes = np.array(gt["tonnes_mean"], float)
    assert np.all(np.diff(tonnes) <= 1e-9)  # fewer tonnes at a higher cut-off
