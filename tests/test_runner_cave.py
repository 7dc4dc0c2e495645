"""`jaxcave run` with a growing cave: three cave-back periods, the air gap report,
figures and fields per period, every parcel conserved; malformed [cave] input."""

import csv
import json
import shutil

import numpy as np
import pytest
from conftest import coupling_section

from jaxcave import io, runner
from jaxcave.runner._scenario import ScenarioError

BACKS = (513.0, 517.0, 521.0)  # cave-back elevation of periods 1, 2, 3 (m)


def _surface(path, elev, header="Easting,Northing,Cave_Back", period=None):
    rows = []
    for j in range(6):
        for i in range(10):
            e, n = 1001.0 + 2 * i, 2001.0 + 2 * j
            rows.append(
                (f"{period}," if period is not None else "") + f"{e},{n},{elev}"
            )
    path.write_text(header + "\n" + "\n".join(rows) + "\n")
    return path


def _scenario(tmp_path, cave_table, *, figures=True, fields=True, replicates=1):
    sc = tmp_path / "sc"
    shutil.copytree(runner.bundled_scenario_path().parent, sc)
    for p, b in enumerate(BACKS):
        _surface(sc / f"cave_p{p + 1}.csv", b)
    text = (sc / "demo.toml").read_text()
    text = text.replace('cave_surface = "cave_back.csv"', "")
    text = text.replace("replicates = 4", f"replicates = {replicates}")
    if not figures:
        text = text.replace("figures = true", "figures = false")
    if not fields:
        text = text.replace("fields = true", "fields = false")
    toml = sc / "cave.toml"
    toml.write_text(text + "\n[cave]\n" + cave_table)
    return toml


_THREE = """shapes = ["cave_p1.csv", "cave_p2.csv", "cave_p3.csv"]
swell = 1.15
repose_deg = 35.0
air_gap_warning_m = 3.0
"""


def test_three_cave_back_periods_grow_report_the_air_gap_and_conserve_parcels(tmp_path):
    out = runner.run(_scenario(tmp_path, _THREE), tmp_path / "out", progress=False)
    summary = json.loads((out / "summary.json").read_text())
    cave = summary["cave"]
    assert cave["parcels_conserved"] is True
    bal = cave["parcel_balance_replicate_0"]
    assert bal["ok"] and bal["duplicated"] == bal["missing"] == 0
    assert bal["tonnes_accounted"] == bal["tonnes_expected"]
    # 60 columns x 2 cells caved before periods 2 and 3
    assert cave["caved_cells_per_period"][:3] == [0.0, 120.0, 120.0]
    for f in (
        "cave_report.csv",
        "figures/cave_back.png",
        "figures/air_gap.png",
        "fields/cave.nc",
        "fields/cave_p001.vti",
        "fields/cave_p003.vti",
        "fields/cave_p006.vti",
    ):
        assert (out / f).is_file(), f
        assert f in summary["files"]
    with open(out / "cave_report.csv") as fh:
        rows = list(csv.DictReader(fh))
    assert len(rows) == 6 * 4
    back = {
        r["period"]: float(r["cave_back_elevation_m"])
        for r in rows
        if r["drawpoint"] == "DP2"
    }
    # the cave back face above the last caved centroid (501 + 2k < elevation)
    assert [back[p] for p in ("1", "2", "3", "6")] == [512.0, 516.0, 520.0, 520.0]
    gaps = np.array([float(r["air_gap_max_m"]) for r in rows])
    assert np.all(gaps >= 0)
    warned = {r["period"] for r in rows if r["air_blast_warning"] == "yes"}
    assert set(cave["periods_with_warning"]) == warned
    # the fields show the cave growing: caved_period 0, 1, 2 in the column
    blocks = io.read_netcdf(out / "fields" / "blocks.nc")["cell_data"]
    cp = np.asarray(blocks["caved_period"])[4, 2]
    np.testing.assert_array_equal(cp, [0] * 6 + [1] * 2 + [2] * 2 + [-1] * 4)
    per = io.read_netcdf(out / "fields" / "cave.nc")["cell_data"]
    n_caved = [int(np.asarray(per[f"caved_p{p:03d}"]).sum()) for p in (1, 2, 3)]
    assert n_caved == [360, 480, 600]


def test_propagation_rule_from_a_scenario(tmp_path):
    toml = _scenario(
        tmp_path,
        'shapes = ["cave_p1.csv"]\nswell = 1.1\npropagation_limit_m = 2.0\n'
        "propagation_rate_m = 2.0\n",
        figures=False,
        fields=False,
        replicates=2,
    )
    out = runner.run(toml, tmp_path / "out", progress=False)
    cave = json.loads((out / "summary.json").read_text())["cave"]
    assert cave["parcels_conserved"] is True
    assert cave["propagation"] == {"limit_m": 2.0, "rate_m_per_period": 2.0}
    # at most one 2 m cell per column and period (60 columns)
    assert all(0 <= c <= 60 for c in cave["caved_cells_per_period"])
    assert sum(cave["caved_cells_per_period"]) > 0
    with open(out / "cave_report.csv") as fh:
        rows = list(csv.DictReader(fh))
    for dp in ("DP1", "DP2", "DP3", "DP4"):
        back = [float(r["cave_back_elevation_m"]) for r in rows if r["drawpoint"] == dp]
        # replicate mean of one column: each replicate rises 0 or 2 m a period
        steps = np.diff([512.0, *back])
        assert np.all((steps >= 0) & (steps <= 2.0)), (dp, back)


@pytest.mark.parametrize(
    "table, field, msg",
    [
        ("shapes = []\n", "cave.shapes", "expected a list of file names"),
        ('shapes = ["nope.csv"]\n', "cave.shapes", "file not found"),
        ('shapes = ["cave_p1.csv"]\nswell = 0.8\n', "cave.swell", ">= 1"),
        ('shapes = ["cave_p1.csv"]\nrepose_deg = 95\n', "cave.repose_deg", "(0, 90)"),
        ('shapes = ["cave_p1.csv"]\nbogus = 1\n', "cave.bogus", "unknown key"),
        (
            'shapes = ["cave_p1.csv"]\npropagation_limit_m = 1.0\n',
            "cave.propagation_rate_m",
            "needed with",
        ),
        ("swell = 1.1\n", "cave", "expected cave.shapes"),
        (
            'shapes = ["cave_p1.csv"]\nsurfaces = "cave_p2.csv"\n',
            "cave.surfaces",
            "not both",
        ),
        (
            'shapes = ["cave_p1.csv"]\ndxf_layers = ["A"]\n',
            "cave.dxf_layers",
            "needs DXF",
        ),
    ],
)
def test_malformed_cave_table_is_a_one_line_error(tmp_path, table, field, msg):
    with pytest.raises(ScenarioError) as e:
        runner.load_scenario(_scenario(tmp_path, table))
    assert e.value.field == field and msg in str(e.value)
    assert "\n" not in str(e.value)


def test_too_many_shapes_and_a_bad_period_label_are_one_line_errors(tmp_path):
    toml = _scenario(tmp_path, _THREE)
    sc = toml.parent
    many = ", ".join(f'"cave_p{1 + p % 3}.csv"' for p in range(7))
    toml.write_text(toml.read_text().replace(
        '["cave_p1.csv", "cave_p2.csv", "cave_p3.csv"]', f"[{many}]"
    ))  # fmt: skip
    with pytest.raises(ScenarioError, match="7 cave shapes for 6 schedule periods"):
        runner.build_inputs(runner.load_scenario(toml))
    table = sc / "by_period.csv"
    _surface(table, 515.0, header="Period,Easting,Northing,Cave_Back", period=9)
    toml.write_text(
        toml.read_text().split("[cave]")[0] + '[cave]\nsurfaces = "by_period.csv"\n'
    )
    with pytest.raises(io.InputError) as e:
        runner.build_inputs(runner.load_scenario(toml))
    assert "by_period.csv:2" in str(e.value)
    assert "not a period of the draw schedule" in str(e.value)
    assert "\n" not in str(e.value)


def _csvs(out):
    return {p.name: p.read_text() for p in out.iterdir() if p.suffix == ".csv"}


def test_cave_run_interrupted_resumes_bit_for_bit(tmp_path, monkeypatch):
    """A [cave] run in chunks of 2 periods, interrupted in its second chunk and
    resumed, writes byte for byte the reports of the uninterrupted run (cave
    report included)."""
    from jaxcave import _cli
    from jaxcave.flow import _cave as C
    from jaxcave.runner._checkpoint import Checkpoint, checkpoint_dir

    toml = _scenario(tmp_path, _THREE, figures=False, fields=False, replicates=2)
    base = ["run", str(toml), "--no-progress"]
    whole = tmp_path / "whole"
    assert _cli.main([*base, "--out", str(whole)]) == 0
    out = tmp_path / "out"
    real = C.simulate_cave_ensemble
    calls = []

    def flaky(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(C, "simulate_cave_ensemble", flaky)
    assert _cli.main([*base, "--out", str(out), "--checkpoint-every", "2"]) == 130
    head = Checkpoint(out, 1, {}).header()
    assert head["periods_done"] == 2 and head["identity"]["run"] == "flow+cave"
    calls.clear()
    monkeypatch.setattr(C, "simulate_cave_ensemble", real)
    rc = _cli.main([*base, "--out", str(out), "--resume", "--checkpoint-every", "2"])
    assert rc == 0
    assert _csvs(out) == _csvs(whole)  # byte for byte, cave_report.csv included
    assert not checkpoint_dir(out).exists()


_COUPLING = coupling_section({"ore": (0.3, "MeanDia"), "waste": (0.1, "MeanDia")})


def test_cave_with_coupling_grows_the_cave_under_stress_and_fragmentation(tmp_path):
    """[cave] with [coupling]: the surveyed cave grows as in the flow-only cave run
    (shapes do not depend on the draw), the stress after the draw is read on the
    blocks caved during the run, fragmentation reports every period, and a
    checkpointed coupled cave run writes the uninterrupted one's reports."""
    toml = _scenario(tmp_path, _THREE, figures=False, fields=False)
    toml.write_text(toml.read_text().replace("[cave]", _COUPLING + "[cave]"))
    inputs = runner.build_inputs(runner.load_scenario(toml))
    res = runner.simulate_scenario(inputs, progress=False)
    out = runner.write_outputs(res, tmp_path / "out")
    s = json.loads((out / "summary.json").read_text())
    assert s["cave"]["parcels_conserved"] is True
    assert s["cave"]["caved_cells_per_period"][:3] == [0.0, 120.0, 120.0]
    with open(out / "cave_report.csv") as fh:
        back = [float(r["cave_back_elevation_m"]) for r in csv.DictReader(fh)
                if r["drawpoint"] == "DP2"]  # fmt: skip
    assert back[:3] == [512.0, 516.0, 520.0]
    # stress on the grown cave: the cells caved before periods 2 and 3 that hold
    # a parcel after the draw carry a finite sigma_v (before the draw they were
    # solid rock: NaN)
    from jaxcave import flow

    cp = res.cave["caved_period"]
    grid = np.asarray(flow.cell_markers(flow.replicate(res.states, 0)))
    home = (cp > 0) & (grid >= 0)
    assert home.any()
    assert np.all(np.isnan(res.stress["sigma_v0_Pa"][cp > 0]))
    assert np.all(np.isfinite(res.stress["sigma_v_Pa"][home]))
    assert res.frag_report["d50_m"].shape[1] == len(inputs.periods)
    chunked = runner.run(toml, tmp_path / "chunked", progress=False, checkpoint_every=2)
    assert _csvs(chunked) == _csvs(out)


def test_bundled_growing_cave_scenario_loads():
    sc = runner.load_scenario(runner.bundled_scenario_path("demo_cave"))
    inp = runner.build_inputs(sc)
    assert len(sc.cave.shapes) == 3 and inp.cave.spec.rilling
    assert [m is not None for m in inp.cave.shapes] == [True] * 3 + [False] * 3
    # the cave at the start is the first period's shape: 6 caved levels of 14
    assert int(np.asarray(inp.block_model.cave).sum()) == 60 * 6
