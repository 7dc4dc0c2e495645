"""The per-drawpoint summary of every run (HOD, dilution entry with its column, grades,
ensemble percentiles) checked against the flow's own outputs recomputed here, and a
run where a drawpoint draws nothing: no RuntimeWarning reaches the user."""

import csv
import dataclasses
import json
import shutil
import warnings
from pathlib import Path

import jax
import numpy as np
import pytest

from jaxcave import flow, runner

SPARSE = Path(__file__).parent / "data" / "sparse"


def _read(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def idle_dp_run(tmp_path_factory):
    """The sparse fixture with two replicates and DPB scheduled 0 t throughout."""
    d = tmp_path_factory.mktemp("idle") / "sc"
    shutil.copytree(SPARSE, d)
    sched = (d / "sparse_schedule.csv").read_text().splitlines()
    sched = [
        ",".join([*x.split(",")[:2], "0", x.split(",")[3]]) if ",DPB," in x else x
        for x in sched
    ]
    (d / "sparse_schedule.csv").write_text("\n".join(sched) + "\n")
    sc = runner.load_scenario(d / "sparse.toml")
    sc = dataclasses.replace(sc, replicates=2, column_width_m=12.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out = runner.run(sc, d.parent / "out", progress=False)
    return sc, out, [w for w in caught if issubclass(w.category, RuntimeWarning)]


def test_no_runtime_warning_when_a_drawpoint_draws_nothing(idle_dp_run):
    _, out, runtime = idle_dp_run
    assert runtime == [], [str(w.message) for w in runtime]
    rows = {r["drawpoint"]: r for r in _read(out / "drawpoint_summary.csv")}
    assert float(rows["DPB"]["tonnes_mean"]) == 0.0
    assert rows["DPB"]["dilution_pct_mean"] == ""  # nothing drawn: empty, not 0
    assert float(rows["DPB"]["hod_pct_mean"]) == 0.0


def test_summary_matches_the_flow_outputs(idle_dp_run):
    sc, out, _ = idle_dp_run
    inp = runner.build_inputs(sc)
    res = runner.simulate_scenario(inp, progress=False)
    # column_width_m = 12 m on 4 m cells: one cell either side of the footprint
    col = flow.draw_column_tonnes(inp.block_model, inp.drawpoints, half_width=1)
    s = json.loads((out / "summary.json").read_text())["drawpoint_summary"]
    assert s["column_half_width_cells"] == 1 and s["column_width_m"] == 12.0
    assert s["column_width_from"] == "[dilution] column_width_m"
    rows = {r["drawpoint"]: r for r in _read(out / "drawpoint_summary.csv")}
    dil = list(inp.diluent_ids)
    for d, name in enumerate(inp.drawpoints.names):
        r = rows[name]
        assert float(r["column_t"]) == pytest.approx(col[d], rel=1e-14)
        t = np.asarray(res.history.tonnes)[:, :, d].sum(axis=1)  # (R,)
        de = [
            flow.dilution_entry(
                jax.tree.map(lambda x, i=i: x[i], res.states), dil, col
            )[d]
            for i in range(2)
        ]
        hod = 100 * t / col[d]
        assert float(r["tonnes_mean"]) == pytest.approx(t.mean(), rel=1e-14)
        assert float(r["hod_pct_mean"]) == pytest.approx(hod.mean(), rel=1e-13)
        assert float(r["hod_pct_p90"]) == pytest.approx(
            np.percentile(hod, 90), rel=1e-13
        )
        reached = np.isfinite(de)
        assert float(r["dilution_entry_reached_fraction"]) == reached.mean()
        if reached.any():
            assert float(r["dilution_entry_pct_mean"]) == pytest.approx(
                np.mean(np.asarray(de)[reached]), rel=1e-13
            )


def test_default_column_width_from_the_drawpoint_spacing():
    inp = runner.build_inputs(runner.load_scenario(runner.bundled_scenario_path()))
    hw, how = runner._report.column_half_width(inp)
    # bundled drawpoints: nearest neighbours 6, 4, 6, 4 m apart -> median 5 m,
    # 2.5 cells of 2 m -> half-width 1 cell (a 6 m column)
    assert hw == 1 and "5 m" in how
