"""The per-drawpoint summary of every run (HOD, dilution entry with its column, grades,
ensemble percentiles) checked against the flow's own outputs recomputed here, and a
run where a drawpoint draws nothing: no RuntimeWarning reaches the user."""

import csv
import dataclasses
import json
import shutil
import warnings
from pathlib import Path

import numpy as np
import pytest

from jaxcave import flow, runner
from jaxcave.runner._draw_column import default_tributary_radius, draw_columns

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
    sc = dataclasses.replace(sc, replicates=2, tributary_radius_m=6.0)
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
    # the one draw column (hand-checked in test_runner_draw_column.py), with the
    # scenario's edge rule of 6 m
    dc = draw_columns(inp.block_model, inp.drawpoints, radius_m=6.0,
                      diluent=inp.diluent_ids)  # fmt: skip
    col = dc.column_t
    full = json.loads((out / "summary.json").read_text())
    assert full["backend"] == "jax"  # the kernel that ran (the default)
    s = full["drawpoint_summary"]
    assert s["tributary_radius_m"] == 6.0
    assert s["tributary_radius_from"] == "[drawpoints] tributary_radius_m"
    rows = {r["drawpoint"]: r for r in _read(out / "drawpoint_summary.csv")}
    dil = list(inp.diluent_ids)
    for d, name in enumerate(inp.drawpoints.names):
        r = rows[name]
        assert float(r["column_t"]) == pytest.approx(col[d], rel=1e-14)
        t = np.asarray(res.history.tonnes)[:, :, d].sum(axis=1)  # (R,)
        # the dilution entry from the extraction log, by hand: the tonnes drawn
        # at d before its first diluent cell, over the ore column (the column's
        # non-diluent tonnes, summed here from the block model) and over the
        # whole column
        ore_d = _ore_column_t(inp, dc, d)
        assert float(r["ore_t"]) == pytest.approx(ore_d, rel=1e-13)
        assert ore_d < col[d]  # the fixture's column holds diluent
        before = []
        for i in range(2):
            log = flow.extraction_log(flow.replicate(res.states, i))
            mine = log["drawpoint"] == d
            t_d, is_dil = log["tonnes"][mine], np.isin(log["material"][mine], dil)
            before.append(t_d[: np.argmax(is_dil)].sum() if is_dil.any() else np.nan)
        de = 100 * np.asarray(before) / ore_d
        de_col = 100 * np.asarray(before) / col[d]
        hod = 100 * t / col[d]
        assert float(r["tonnes_mean"]) == pytest.approx(t.mean(), rel=1e-14)
        assert float(r["hod_pct_mean"]) == pytest.approx(hod.mean(), rel=1e-13)
        hod_m = t / dc.tonnes_per_m[d]
        assert float(r["hod_m_mean"]) == pytest.approx(hod_m.mean(), rel=1e-13)
        assert float(r["tonnes_per_m"]) == pytest.approx(dc.tonnes_per_m[d], rel=1e-14)
        assert float(r["hod_pct_p90"]) == pytest.approx(
            np.percentile(hod, 90), rel=1e-13
        )
        reached = np.isfinite(de)
        assert float(r["dilution_entry_reached_fraction"]) == reached.mean()
        if reached.any():
            assert float(r["dilution_entry_pct_mean"]) == pytest.approx(
                np.mean(de[reached]), rel=1e-13
            )
            assert float(r["dilution_entry_column_pct_mean"]) == pytest.approx(
                np.mean(de_col[reached]), rel=1e-13
            )
    assert any(float(r["dilution_entry_reached_fraction"]) > 0 for r in rows.values())


def _ore_column_t(inp, dc, d):
    """Non-diluent caved tonnes of d's tributary area from its level up, summed
    cell by cell (independent of draw_columns' array sums)."""
    bm = inp.block_model
    tonnes, mat = np.asarray(bm.cell_tonnes), np.asarray(bm.material)
    gran = np.asarray(bm.granular)
    k0 = int(dc.level[d])
    total = 0.0
    for i, j in zip(*np.nonzero(dc.owner == d), strict=True):
        for k in range(k0, tonnes.shape[2]):
            if gran[i, j, k] and mat[i, j, k] not in inp.diluent_ids:
                total += float(tonnes[i, j, k])
    return total


def test_default_tributary_radius_from_the_drawpoint_spacing():
    inp = runner.build_inputs(runner.load_scenario(runner.bundled_scenario_path()))
    r, how = default_tributary_radius(inp.drawpoints, inp.table.cell_size_m)
    # bundled drawpoints: nearest neighbours 6, 4, 6, 4 m apart -> median 5 m
    assert r == 5.0 and how.startswith("default")


def test_backend_from_the_scenario_and_the_command_line(tmp_path, monkeypatch):
    """[flow] backend is read and checked; --backend and simulate_scenario's
    backend= override it; the kernel asked for is the one jaxcave.flow.simulate
    gets."""
    from jaxcave import _cli

    d = tmp_path / "sc"
    shutil.copytree(SPARSE, d)
    toml = (d / "sparse.toml").read_text()
    (d / "sparse.toml").write_text(
        toml.replace("n = 4.0", 'n = 4.0\nbackend = "bogus"')
    )
    with pytest.raises(ValueError, match=r"'flow.backend'.*expected one of jax"):
        runner.load_scenario(d / "sparse.toml")
    (d / "sparse.toml").write_text(toml.replace("n = 4.0", 'n = 4.0\nbackend = "auto"'))
    assert runner.load_scenario(d / "sparse.toml").backend == "auto"

    class Stop(Exception):
        pass

    seen = []

    def spy(*a, backend="jax", **k):  # records the kernel asked for, runs nothing
        seen.append(backend)
        raise Stop

    monkeypatch.setattr(flow, "simulate", spy)
    args = ["run", str(d / "sparse.toml"), "-q", "--out"]
    with pytest.raises(Stop):
        _cli.main([*args, str(tmp_path / "a")])
    with pytest.raises(Stop):
        _cli.main([*args, str(tmp_path / "b"), "--backend", "jax"])
    assert seen == ["auto", "jax"]
    inp = runner.build_inputs(runner.load_scenario(d / "sparse.toml"))
    with pytest.raises(Stop):
        runner.simulate_scenario(inp, backend="native")
    assert seen[-1] == "native"


@pytest.mark.slow  # a coupled mine-scale run: about 40 s on 2 cores
def test_mine_scale_follows_the_units_contract(tmp_path):
    """mine-scale: dilution in %, periods numbered from 1, stress readings by the
    periods completed (0 before the draw), floats to 15 significant digits, and no
    probe called 'pillars' (the model's extraction level is caved)."""
    from jaxcave.scenarios import run_mine_scale

    run_mine_scale(
        scale=0.12, replicates=1, periods=3, out_dir=tmp_path, compare_uncoupled=False,
        verbose=False,
    )  # fmt: skip
    dil = _read(tmp_path / "dilution.csv")
    assert {"dilution_pct", "cum_dilution_pct"} <= set(dil[0])
    assert sorted({int(r["period"]) for r in dil}) == [1, 2, 3]
    pct = [float(r["cum_dilution_pct"]) for r in dil if r["cum_dilution_pct"]]
    assert pct and all(0.0 <= v <= 100.0 for v in pct)
    for r in dil:
        for k, v in r.items():
            if v and k not in ("drawpoint",):
                mantissa = v.lstrip("-").split("e")[0].replace(".", "").lstrip("0")
                assert len(mantissa) <= 15, (k, v)
    stress = _read(tmp_path / "extraction_level_stress.csv")
    assert {r["probe"] for r in stress} == {"drawpoints", "between_drawpoints", "level"}
    assert min(int(r["period"]) for r in stress) == 0
