"""Non-cubic blocks and sub-blocks across cells, split into cubic flow cells of a
stated size by volume: tonnes and metal in = tonnes and metal on the grid (hand-built
cases), and a 4 x 4 x 6 m model runs as its hand-expanded 2 m cubic copy."""

import shutil

import numpy as np
import pytest

from jaxcave import io, runner

RHO = {(0, 0, 0): 2.5, (1, 0, 0): 2.6, (0, 1, 0): 2.7, (1, 1, 0): 2.8,
       (0, 0, 1): 3.0, (1, 0, 1): 2.4, (0, 1, 1): 2.2, (1, 1, 1): 2.9}  # fmt: skip
CU = {k: 0.1 + 0.2 * (k[0] + 2 * k[1] + 4 * k[2]) for k in RHO}


def _write_10x10x15(path, missing=None):
    lines = ["XC,YC,ZC,Density,Cu,Rock"]
    for (i, j, k), rho in RHO.items():
        cu = "-99" if (i, j, k) == missing else repr(CU[(i, j, k)])
        rock = "waste" if k == 1 else "ore"
        lines.append(f"{5 + 10 * i},{5 + 10 * j},{107.5 + 15 * k},{rho},{cu},{rock}")
    path.write_text("\n".join(lines) + "\n")
    return path


def _totals(bm):
    t = np.asarray(bm.attributes["density_kg_m3"]) * bm.cell_size_m**3 / 1000.0
    cu = np.asarray(bm.attributes["Cu"])
    ok = np.isfinite(cu)
    return np.nansum(t), np.sum(np.where(ok, t * np.where(ok, cu, 0.0), 0.0))


def test_non_cubic_blocks_need_a_stated_cell_size(tmp_path):
    p = _write_10x10x15(tmp_path / "bm.csv")
    with pytest.raises(io.InputError, match="unequal spacing.*cell_size"):
        io.read_block_model_csv(p)


def test_10x10x15_onto_5m_cells_keeps_every_block(tmp_path):
    """5 m divides every side: each block is exactly 2 x 2 x 3 cells of its own
    density, grade and material."""
    bm = io.read_block_model_csv(_write_10x10x15(tmp_path / "bm.csv"), cell_size=5.0)
    assert bm.resampled and bm.shape == (4, 4, 6) and bm.cell_size_m == 5.0
    assert bm.origin_m == (2.5, 2.5, 102.5)
    rho = np.asarray(bm.attributes["density_kg_m3"])
    cu = np.asarray(bm.attributes["Cu"])
    rock = np.asarray(bm.attributes["Rock"])
    for (i, j, k), r in RHO.items():
        sl = np.s_[2 * i : 2 * i + 2, 2 * j : 2 * j + 2, 3 * k : 3 * k + 3]
        np.testing.assert_allclose(rho[sl], 1000 * r, rtol=1e-14)
        np.testing.assert_allclose(cu[sl], CU[(i, j, k)], rtol=1e-14)
        assert np.all(rock[sl] == bm.codes["Rock"]["waste" if k else "ore"])
    tonnes = sum(r * 1500 for r in RHO.values())
    metal = sum(r * 1500 * CU[k] for k, r in RHO.items())
    t, m = _totals(bm)
    assert t == pytest.approx(tonnes, rel=1e-14) and m == pytest.approx(
        metal, rel=1e-14
    )


def test_10x10x15_onto_10m_cells_mixes_by_volume(tmp_path):
    """10 m cells: the middle cell of each column holds half of each block (5 m of
    15): density (r0 + r1) / 2, grade tonnage-weighted, material of most tonnes;
    one block at -99 leaves out only its tonnes from the grade."""
    p = _write_10x10x15(tmp_path / "bm.csv", missing=(1, 1, 0))
    bm = io.read_block_model_csv(p, cell_size=10.0)
    assert bm.shape == (2, 2, 3) and bm.missing == {"Cu": 1}
    rho = np.asarray(bm.attributes["density_kg_m3"])
    cu = np.asarray(bm.attributes["Cu"])
    rock = np.asarray(bm.attributes["Rock"])
    for i in range(2):
        for j in range(2):
            r0, r1 = RHO[(i, j, 0)], RHO[(i, j, 1)]
            c0, c1 = CU[(i, j, 0)], CU[(i, j, 1)]
            assert rho[i, j, 0] == pytest.approx(1000 * r0, rel=1e-14)
            assert rho[i, j, 1] == pytest.approx(1000 * (r0 + r1) / 2, rel=1e-14)
            assert rho[i, j, 2] == pytest.approx(1000 * r1, rel=1e-14)
            want = (r0 * c0 + r1 * c1) / (r0 + r1) if (i, j) != (1, 1) else c1
            assert cu[i, j, 1] == pytest.approx(want, rel=1e-14)
            more = "ore" if r0 >= r1 else "waste"
            assert rock[i, j, 1] == bm.codes["Rock"][more]
    assert np.isnan(cu[1, 1, 0])
    tonnes = sum(r * 1500 for r in RHO.values())
    metal = sum(r * 1500 * CU[k] for k, r in RHO.items() if k != (1, 1, 0))
    t, m = _totals(bm)
    assert t == pytest.approx(tonnes, rel=1e-14)
    # metal on the grid: the tonnes of each cell's parts with a grade x its grade
    m_grid = 0.0
    for i in range(2):
        for j in range(2):
            for k in range(3):
                if np.isfinite(cu[i, j, k]):
                    # tonnes of the parts with a grade x their grade
                    parts = [(0, 10 if k == 0 else 5 if k == 1 else 0),
                             (1, 0 if k == 0 else 5 if k == 1 else 10)]  # fmt: skip
                    w = sum(
                        RHO[(i, j, b)] * 100 * dz
                        for b, dz in parts
                        if (i, j, b) != (1, 1, 0)
                    )
                    m_grid += w * cu[i, j, k]
    assert m_grid == pytest.approx(metal, rel=1e-14)


def test_sub_blocks_across_cells(tmp_path):
    """A 10 x 10 x 15 parent split in two 7.5 m sub-blocks, onto 5 m cells: the
    5-10 m cell holds half of each; tonnes and metal kept."""
    p = tmp_path / "bm.csv"
    p.write_text(
        "X,Y,Z,XINC,YINC,ZINC,Density,Cu\n"
        "5,5,3.75,10,10,7.5,2.5,1.0\n"
        "5,5,11.25,10,10,7.5,3.0,2.0\n"
        "15,5,7.5,10,10,15,2.0,0.5\n"
    )
    with pytest.raises(io.InputError, match="not cubic"):
        io.read_block_model_csv(p)
    bm = io.read_block_model_csv(p, cell_size=5.0)
    assert bm.resampled and bm.shape == (4, 2, 3)
    rho = np.asarray(bm.attributes["density_kg_m3"])
    cu = np.asarray(bm.attributes["Cu"])
    np.testing.assert_allclose(rho[:2, :, 0], 2500.0, rtol=1e-14)
    np.testing.assert_allclose(rho[:2, :, 1], 2750.0, rtol=1e-14)
    np.testing.assert_allclose(rho[:2, :, 2], 3000.0, rtol=1e-14)
    np.testing.assert_allclose(cu[:2, :, 1], (2.5 + 3.0 * 2) / 5.5, rtol=1e-14)
    np.testing.assert_allclose(rho[2:], 2000.0, rtol=1e-14)
    t, m = _totals(bm)
    assert t == pytest.approx(2.5 * 750 + 3.0 * 750 + 2.0 * 1500, rel=1e-14)
    assert m == pytest.approx(2.5 * 750 + 3.0 * 750 * 2 + 2.0 * 1500 * 0.5, rel=1e-14)


def test_random_blocks_conserve_tonnes_and_metal(tmp_path):
    """Blocks of 3 x 5 x 7 m on cells of 2 m (no side divides): every block
    spread over up to 3 x 4 x 5 cells; totals kept to round-off."""
    rng = np.random.default_rng(3)
    lines = ["X,Y,Z,Density,Cu"]
    tonnes = metal = 0.0
    for i in range(5):
        for j in range(3):
            for k in range(4):
                r, c = rng.uniform(2.0, 3.0), rng.uniform(0.0, 2.0)
                lines.append(f"{1.5 + 3 * i},{2.5 + 5 * j},{3.5 + 7 * k},{r!r},{c!r}")
                tonnes += r * 105
                metal += r * 105 * c
    p = tmp_path / "bm.csv"
    p.write_text("\n".join(lines) + "\n")
    bm = io.read_block_model_csv(p, cell_size=2.0)
    assert bm.shape == (8, 8, 14)
    t, m = _totals(bm)
    assert t == pytest.approx(tonnes, rel=1e-13)
    assert m == pytest.approx(metal, rel=1e-13)


def _demo_like(folder, expanded: bool):
    """A 4 x 4 x 6 m model (5 x 3 x 7 blocks, ore under waste) and its copy written
    as 2 m cubic blocks by hand; drawpoints and schedule shared."""
    lines = ["Easting,Northing,Elevation,SolidsDen,MeanDia,Rock,CU_PCT"]
    for i in range(5):
        for j in range(3):
            for k in range(7):
                rock = "waste" if k >= 4 else "ore"
                cu = 0.0 if k >= 4 else 1.0 + 0.05 * i + 0.01 * k
                rho = 2.7 if k < 4 else 2.6
                if not expanded:
                    x, y, z = 1002 + 4 * i, 2002 + 4 * j, 503 + 6 * k
                    lines.append(f"{x},{y},{z},{rho},0.6,{rock},{cu!r}")
                    continue
                for a in range(2):
                    for b in range(2):
                        for c in range(3):
                            x = 1001 + 4 * i + 2 * a
                            y, z = 2001 + 4 * j + 2 * b, 501 + 6 * k + 2 * c
                            lines.append(f"{x},{y},{z},{rho},0.6,{rock},{cu!r}")
    (folder / "blocks.csv").write_text("\n".join(lines) + "\n")


def test_non_cubic_model_runs_as_its_cubic_copy(tmp_path):
    """End to end: the 4 x 4 x 6 m model with cell_size_m = 2 runs to the same
    tonnes, dilution and grades as the model expanded to 2 m blocks by hand."""
    out = {}
    for expanded in (False, True):
        d = tmp_path / ("cubic" if expanded else "blocks")
        shutil.copytree(runner.bundled_scenario_path().parent, d)
        _demo_like(d, expanded)
        (d / "drawpoints.csv").write_text(
            "DPName,Easting,Northing,Elevation\nDP1,1005,2005,501\nDP2,1013,2005,501\n"
        )
        (d / "schedule.csv").write_text(
            "period,drawpoint,tonnes\n"
            + "".join(f"{p},DP{q},300\n" for p in (1, 2, 3) for q in (1, 2))
        )
        toml = d / "demo.toml"
        text = toml.read_text().replace('cave_surface = "cave_back.csv"', "")
        text = text.replace("figures = true", "figures = false")
        text = text.replace("fields = true", "fields = false")
        if not expanded:
            text = text.replace("[block_model]\n", "[block_model]\ncell_size_m = 2.0\n")
        toml.write_text(text)
        inp = runner.build_inputs(runner.load_scenario(toml))
        res = runner.simulate_scenario(inp, replicates=1, progress=False)
        out[expanded] = (inp, res)
    (a, ra), (b, rb) = out[False], out[True]
    assert a.table.resampled and not b.table.resampled
    assert a.block_model.shape == b.block_model.shape == (10, 6, 21)
    assert a.table.origin_m == b.table.origin_m
    np.testing.assert_allclose(
        a.table.attributes["density_kg_m3"], b.table.attributes["density_kg_m3"],
        rtol=1e-14,
    )  # fmt: skip
    np.testing.assert_allclose(
        a.table.attributes["CU_PCT"], b.table.attributes["CU_PCT"], rtol=1e-14
    )
    ta, tb = np.asarray(ra.history.tonnes), np.asarray(rb.history.tonnes)
    assert ta.sum() > 0
    np.testing.assert_allclose(ta, tb, rtol=1e-12)
    np.testing.assert_allclose(
        ra.history.tonnes_by_material, rb.history.tonnes_by_material, rtol=1e-12
    )
    g = tuple(a.block_model.attributes).index("CU_PCT")
    np.testing.assert_allclose(
        np.asarray(ra.history.attributes)[..., g],
        np.asarray(rb.history.attributes)[..., g],
        rtol=1e-12,
    )
    notes = runner._report.input_notes(a)
    assert any("split into the cells they overlap" in n for n in notes)
