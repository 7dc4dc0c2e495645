"""Ore and metal recovery (jaxcave.runner._recovery) against a hand computation.

In-situ ore and metal of each draw column are summed here from the block model's
arrays (cell tonnes, materials, grades) and the tributary areas, and what was
drawn from the extraction log's parcels (their tonnes, material and original
cell), by plain numpy: none of it calls the recovery code. Checked: the bundled
demo as a 3-replicate ensemble (per drawpoint, per period, over the footprint,
percentiles over replicates, recovery never falling without [cave]), the sparse
fixture whose AU_GT has missing assays (metal over the tonnes of known grade),
and the sparse fixture with a growing [cave] (each period's column).

Tolerances: the reports are CSV floats of 15 significant digits (relative
rounding <= 5e-15) of sums of a few hundred terms, so 1e-12 relative.
"""

import csv
import dataclasses
import json
import types

import numpy as np
import pytest
from test_runner_sparse_cave import sparse_cave_scenario

from jaxcave import flow, runner

RTOL = 1e-12  # CSV rounding (5e-15) and summation order of <= 1e3 terms


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _col(rows, key):
    return np.array([float(r[key]) if r[key] != "" else np.nan for r in rows])


def _hand_owner(inp, radius_m):
    """Tributary areas by hand: each plan cell to the nearest drawpoint cell in
    plan (ties to the first), none beyond ``radius_m`` (no footprints)."""
    nx, ny, _ = inp.block_model.shape
    h = float(inp.block_model.cell_size)
    own = np.full((nx, ny), -1)
    centres = [fp[0] for fp in inp.drawpoints.cells]
    for i in range(nx):
        for j in range(ny):
            d = [np.hypot(i - c[0], j - c[1]) * h for c in centres]
            best = int(np.argmin(d))
            if d[best] <= radius_m:
                own[i, j] = best
    return own


def _hand(inp, log, owner, caved, p, diluent, grades, src=None):
    """In-situ ore and metal per column (cells of ``caved``), and the ore and
    metal drawn by each drawpoint by the end of period ``p``, and the footprint's
    (drawn from the union of the columns), by plain numpy. ``src``: the grades
    per cell (NaN: unknown), default the block model as read."""
    bm = inp.block_model
    t = np.asarray(bm.cell_tonnes, float)
    mat = np.asarray(bm.material)
    if src is None:
        src = inp.table if inp.sparse is None else inp.sparse.source
    D = len(inp.drawpoints)
    levels = [fp[0][2] for fp in inp.drawpoints.cells]
    out = {"col_ore": np.zeros(D), "drawn_ore": np.zeros(D)}
    for g in grades:
        out[f"col_{g}"] = np.zeros(D)
        out[f"drawn_{g}"] = np.zeros(D)
        out[f"unknown_{g}"] = np.zeros(D)
    in_col = np.zeros(t.shape, bool)
    for d in range(D):
        m = np.zeros(t.shape, bool)
        m[owner == d, levels[d] :] = True
        m &= caved
        in_col |= m
        out["col_ore"][d] = t[m & ~np.isin(mat, diluent)].sum()
        for g in grades:
            a = np.asarray(src.attributes[g], float)
            known = m & np.isfinite(a)
            out[f"col_{g}"][d] = (t[known] * a[known]).sum()
            out[f"unknown_{g}"][d] = t[m & ~np.isfinite(a)].sum()
    sel = log["period"] <= p
    ore = ~np.isin(log["material"], diluent)
    i, j, k = log["i"], log["j"], log["k"]
    inside = in_col[i, j, k]
    for d in range(D):
        s = sel & (log["drawpoint"] == d)
        out["drawn_ore"][d] = log["tonnes"][s & ore].sum()
        for g in grades:
            a = np.asarray(src.attributes[g], float)[i, j, k]
            ok = s & np.isfinite(a)
            out[f"drawn_{g}"][d] = (log["tonnes"][ok] * a[ok]).sum()
    out["foot_ore"] = log["tonnes"][sel & ore & inside].sum()
    out["foot_col_ore"] = out["col_ore"].sum()
    out["outside_ore"] = log["tonnes"][sel & ore & ~inside].sum()
    for g in grades:
        a = np.asarray(src.attributes[g], float)[i, j, k]
        ok = sel & inside & np.isfinite(a)
        out[f"foot_{g}"] = (log["tonnes"][ok] * a[ok]).sum()
    return out


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from conftest import copy_quiet_demo

    tmp = tmp_path_factory.mktemp("recovery_demo")
    sc = dataclasses.replace(runner.load_scenario(copy_quiet_demo(tmp)), replicates=3)
    res = runner.simulate_scenario(runner.build_inputs(sc), progress=False)
    return res, runner.write_outputs(res, tmp / "out")


def test_demo_recovery_by_hand(demo):
    """Per drawpoint and period, over the run and over the footprint, each
    replicate against the hand sums; the summary's percentiles are numpy's over
    the hand values; nothing falls from one period to the next (fixed column)."""
    res, out = demo
    inp = res.inputs
    R, (P, D) = 3, inp.schedule.shape
    dil = list(inp.diluent_ids)
    owner = _hand_owner(inp, 5.0)  # the bundled layout's median spacing (5 m)
    caved = np.asarray(inp.block_model.cave) & ~np.asarray(inp.block_model.air)
    rep = _rows(out / "drawpoint_report_replicates.csv")
    ore_pct = _col(rep, "ore_recovery_pct").reshape(R, P, D)
    cu_pct = _col(rep, "CU_PCT_metal_recovery_pct").reshape(R, P, D)
    hand_ore = np.zeros((R, P, D))
    hand_cu = np.zeros((R, P, D))
    foot = np.zeros((R, P))
    js = json.loads((out / "summary.json").read_text())["recovery"]
    assert js["metal_units"] == {"CU_PCT": "t"}
    for r in range(R):
        log = flow.extraction_log(flow.replicate(res.states, r))
        for p in range(P):
            h = _hand(inp, log, owner, caved, p, dil, ["CU_PCT"])
            hand_ore[r, p] = 100 * h["drawn_ore"] / h["col_ore"]
            hand_cu[r, p] = 100 * h["drawn_CU_PCT"] / h["col_CU_PCT"]
            foot[r, p] = 100 * h["foot_ore"] / h["foot_col_ore"]
            assert h["outside_ore"] == 0.0  # radius 5 m covers this small model
    np.testing.assert_allclose(ore_pct, hand_ore, rtol=RTOL)
    np.testing.assert_allclose(cu_pct, hand_cu, rtol=RTOL)
    assert np.all(np.diff(ore_pct, axis=1) >= 0) and np.all(
        np.diff(cu_pct, axis=1) >= 0
    )
    assert np.all((foot >= 0) & (foot <= 100))
    fp = js["footprint_by_period"]["ore_recovery_pct"]
    np.testing.assert_allclose(fp["mean"], foot.mean(axis=0), rtol=RTOL)
    for q in (10, 50, 90):
        np.testing.assert_allclose(
            fp[f"p{q}"], np.percentile(foot, q, axis=0), rtol=RTOL
        )
    assert js["footprint"]["ore_recovery_pct"]["p50"] == pytest.approx(
        np.percentile(foot[:, -1], 50), rel=RTOL
    )
    # the summary: over the run = the last period's, percentiles over replicates
    summ = _rows(out / "drawpoint_summary.csv")
    for q in (10, 50, 90):
        np.testing.assert_allclose(
            _col(summ, f"ore_recovery_pct_p{q}"),
            np.percentile(hand_ore[:, -1], q, axis=0),
            rtol=RTOL,
        )
        np.testing.assert_allclose(
            _col(summ, f"CU_PCT_metal_recovery_pct_p{q}"),
            np.percentile(hand_cu[:, -1], q, axis=0),
            rtol=RTOL,
        )
    # the ensemble report: percentiles per period
    ens = _rows(out / "drawpoint_report.csv")
    np.testing.assert_allclose(
        _col(ens, "ore_recovery_pct_p50").reshape(P, D),
        np.percentile(hand_ore, 50, axis=0),
        rtol=RTOL,
    )
    # the column's in-situ ore: the draw column's non-diluent tonnes
    np.testing.assert_allclose(
        _col(summ, "column_ore_t"),
        runner._draw_column.run_draw_columns(inp).ore_t,
        rtol=RTOL,
    )
    defn = json.loads((out / "summary.json").read_text())["drawpoint_summary"]
    for key in ("ore_recovery_pct", "metal_recovery_pct", "footprint_recovery"):
        assert key in defn


@pytest.fixture(scope="module")
def sparse(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("recovery_sparse")
    out = {}
    for cave in (False, True):
        sc = runner.load_scenario(sparse_cave_scenario(tmp, cave))
        res = runner.simulate_scenario(runner.build_inputs(sc), progress=False)
        out[cave] = (res, runner.write_outputs(res, tmp / f"out_{cave}"))
    return out


def _check_sparse(res, out, caved_of):
    inp = res.inputs
    assert set(inp.grade_gaps) == {"CU_PCT", "AU_GT"}  # -99 and empty assays
    P, D = inp.schedule.shape
    dil = list(inp.diluent_ids)
    owner = runner._draw_column.run_draw_columns(inp).owner  # drawbell areas
    log = flow.extraction_log(flow.replicate(res.states, 0))
    rep = _rows(out / "drawpoint_report.csv")
    keys = ("ore_recovery_pct", "CU_PCT_metal_recovery_pct", "AU_GT_metal_recovery_pct")
    got = {k: _col(rep, k).reshape(P, D) for k in keys}
    js = json.loads((out / "summary.json").read_text())["recovery"]
    assert js["metal_units"] == {"CU_PCT": "t", "AU_GT": "g"}
    col_ore = []
    for p in range(P):
        h = _hand(inp, log, owner, caved_of(p), p, dil, ["CU_PCT", "AU_GT"])
        col_ore.append(h["col_ore"])
        assert h["unknown_AU_GT"].sum() > 0  # the columns hold unknown assays
        assert h["unknown_CU_PCT"].sum() > 0
        np.testing.assert_allclose(
            got["ore_recovery_pct"][p], 100 * h["drawn_ore"] / h["col_ore"], rtol=RTOL
        )
        for g in ("CU_PCT", "AU_GT"):  # metal of known grade only
            np.testing.assert_allclose(
                got[f"{g}_metal_recovery_pct"][p],
                100 * h[f"drawn_{g}"] / h[f"col_{g}"],
                rtol=RTOL,
            )
        foot = js["footprint_by_period"]
        want = 100 * h["foot_ore"] / h["foot_col_ore"]
        assert foot["ore_recovery_pct"][p] == pytest.approx(want, rel=RTOL)
        assert 0 <= foot["ore_recovery_pct"][p] <= 100
        assert 0 <= foot["AU_GT_metal_recovery_pct"][p] <= 100
        assert foot["ore_drawn_outside_columns_t"][p] == pytest.approx(
            h["outside_ore"], abs=1e-9
        )
    summ = _rows(out / "drawpoint_summary.csv")
    for g in ("CU_PCT", "AU_GT"):
        np.testing.assert_allclose(
            _col(summ, f"{g}_column_unknown_t"), h[f"unknown_{g}"], rtol=RTOL
        )
    np.testing.assert_allclose(_col(summ, "AU_GT_metal_drawn"), h["drawn_AU_GT"] * 1.0,
                               rtol=RTOL)  # fmt: skip  # g/t x t = g
    np.testing.assert_allclose(_col(summ, "CU_PCT_metal_drawn"),
                               h["drawn_CU_PCT"] / 100, rtol=RTOL)  # fmt: skip  # t
    return np.array(col_ore), got


def test_sparse_missing_grades(sparse):
    """Missing AU_GT assays: the metal recovery is over the tonnes of known grade;
    without [cave] the column is fixed and recovery never falls."""
    res, out = sparse[False]
    bm = res.inputs.block_model
    caved = np.asarray(bm.cave) & ~np.asarray(bm.air)
    col_ore, got = _check_sparse(res, out, lambda p: caved)
    assert np.all(np.diff(col_ore, axis=0) == 0)
    for v in got.values():
        assert np.all(np.diff(v, axis=0) >= 0)


def test_waste_grades_fill_the_unknown(sparse, tmp_path):
    """``[dilution] waste_grades = {CU_PCT = 0.5}``: the CAP cell at -99 gets 0.5 %,
    so it counts as known in situ (its tonnes leave CU_PCT_column_unknown_t and
    0.5 % of them join the column's metal); the metal recovery is the hand sum
    over the filled grades (the waste-grades input: the table after the fill)."""
    toml = sparse_cave_scenario(tmp_path, False)
    toml.write_text(
        toml.read_text().replace(
            "[dilution]\n", "[dilution]\nwaste_grades = {CU_PCT = 0.5}\n"
        )  # fmt: skip
    )
    res = runner.simulate_scenario(
        runner.build_inputs(runner.load_scenario(toml)), progress=False
    )
    out = runner.write_outputs(res, tmp_path / "out")
    inp = res.inputs
    bm = inp.block_model
    caved = np.asarray(bm.cave) & ~np.asarray(bm.air)
    owner = runner._draw_column.run_draw_columns(inp).owner
    cap = inp.material_labels.index("CAP")
    filled = {}  # the grades the flow carries, NaN where still unknown
    for g in ("CU_PCT", "AU_GT"):
        a = np.asarray(bm.attributes[g], float)
        if g in inp.grade_gaps:
            a = np.where(np.asarray(bm.attributes[f"{g}__known"]) > 0, a, np.nan)
        filled[g] = a
    src = types.SimpleNamespace(attributes=filled)
    read = np.asarray(inp.sparse.source.attributes["CU_PCT"], float)
    given = (np.asarray(bm.material) == cap) & ~np.isfinite(read) & caved
    assert given.sum() == 1 and np.all(filled["CU_PCT"][given] == 0.5)
    log = flow.extraction_log(flow.replicate(res.states, 0))
    P = inp.schedule.shape[0]
    h = _hand(inp, log, owner, caved, P - 1, list(inp.diluent_ids),
              ["CU_PCT", "AU_GT"], src=src)  # fmt: skip
    summ = _rows(out / "drawpoint_summary.csv")
    np.testing.assert_allclose(_col(summ, "CU_PCT_column_unknown_t"),
                               h["unknown_CU_PCT"], rtol=RTOL)  # fmt: skip
    np.testing.assert_allclose(
        _col(summ, "CU_PCT_metal_recovery_pct"),
        100 * h["drawn_CU_PCT"] / h["col_CU_PCT"],
        rtol=RTOL,
    )
    # against the run without waste grades: one cell of unknown grade fewer
    base = {
        r["drawpoint"]: r for r in _rows(sparse[False][1] / "drawpoint_summary.csv")
    }
    d = int(owner[tuple(np.argwhere(given)[0][:2])])
    name = inp.drawpoints.names[d]
    cell_t = float(np.asarray(bm.cell_tonnes)[given][0])
    row = {r["drawpoint"]: r for r in summ}[name]
    assert float(base[name]["CU_PCT_column_unknown_t"]) - float(
        row["CU_PCT_column_unknown_t"]
    ) == pytest.approx(cell_t, rel=RTOL)
    assert float(row["CU_PCT_column_metal"]) - float(
        base[name]["CU_PCT_column_metal"]
    ) == pytest.approx(0.005 * cell_t, rel=1e-9)


def test_cave_column_grows(sparse):
    """[cave]: each period's recovery is over that period's column, which grows
    with the surveyed cave backs."""
    res, out = sparse[True]
    cp = np.asarray(res.cave["caved_periods"])[0]
    air = np.asarray(res.inputs.block_model.air)
    col_ore, _ = _check_sparse(res, out, lambda p: (cp >= 0) & (cp <= p) & ~air)
    assert np.all(np.diff(col_ore, axis=0) >= 0)
    assert np.any(np.diff(col_ore, axis=0) > 0)
