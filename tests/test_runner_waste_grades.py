"""``[dilution] waste_grades``: missing grades of a material given a value, checked
against the same run with the grades written in the file and a hand computation."""

import numpy as np
import pytest

from jaxcave import runner
from jaxcave.runner._report import drawpoint_summary, input_notes


def _blank_waste(sc, ore_row=None):
    """The demo's waste blocks written with CU_PCT -99 (and one ore block too)."""
    path = sc / "blocks.csv"
    out, n = [], 0
    for line in path.read_text().splitlines():
        cells = line.split(",")
        if len(cells) == 7 and cells[5] == "waste":
            cells[6] = "-99"
        elif len(cells) == 7 and cells[5] == "ore":
            if n == ore_row:
                cells[6] = ""
            n += 1
        out.append(",".join(cells))
    path.write_text("\n".join(out) + "\n")


def _summary(toml):
    inp = runner.build_inputs(runner.load_scenario(toml))
    res = runner.simulate_scenario(inp, replicates=1, progress=False)
    summ = drawpoint_summary(inp, res.states, res.history, (50.0,))
    return inp, summ.columns


def _with_waste_grades(toml, text):
    toml.write_text(
        toml.read_text().replace("[dilution]\n", f"[dilution]\nwaste_grades = {text}\n")
    )


def test_waste_at_zero_equals_the_file_written_with_zero(quiet_demo):
    """Waste at -99 with ``waste_grades = {CU_PCT = 0.0}`` reports the grades of
    the demo as written (waste 0 %), and the run without it the grade of the ore
    alone: the hand computation g_known x (T - U) / T."""
    inp0, ref = _summary(quiet_demo)  # as written: waste CU_PCT = 0
    sc = quiet_demo.parent
    _blank_waste(sc)
    inp1, blank = _summary(quiet_demo)
    assert "CU_PCT" in inp1.grade_gaps
    T, U = blank["tonnes"], blank["CU_PCT_unknown_t"]
    diluted = (U > 0) & (U < T)
    assert diluted.any()
    # unknown tonnes are the waste (diluent) tonnes drawn
    np.testing.assert_allclose(U, T * blank["dilution_pct"] / 100.0, rtol=1e-12)
    np.testing.assert_allclose(
        ref["CU_PCT"][diluted],
        (blank["CU_PCT"] * (T - U) / T)[diluted],
        rtol=1e-12,
    )
    assert np.all(blank["CU_PCT"][diluted] > ref["CU_PCT"][diluted] * 1.01)
    _with_waste_grades(quiet_demo, "{CU_PCT = 0.0}")
    inp2, filled = _summary(quiet_demo)
    assert inp2.grade_gaps == ()
    np.testing.assert_allclose(filled["CU_PCT"], ref["CU_PCT"], rtol=1e-12)
    np.testing.assert_array_equal(filled["tonnes"], ref["tonnes"])
    (applied,) = inp2.sparse.counts["waste_grades"]
    n_waste = int(np.sum(np.asarray(inp2.block_model.material) == 1))
    assert (
        applied
        == {
            "material": "waste",
            "grade": "CU_PCT",
            "value": 0.0,
            "cells": 480,
        }
        and n_waste >= 480
    )
    assert any(
        "waste grades" in n and "480 cell(s) of waste" in n for n in input_notes(inp2)
    )


def test_per_material_value_and_ore_gap_kept(quiet_demo):
    """Per material, a non-zero value v: grade = (g_known (T - U) + v U) / T over the
    waste's unknown tonnes U; a blank ore block is not given the waste's value."""
    sc = quiet_demo.parent
    _blank_waste(sc)
    _, blank = _summary(quiet_demo)
    _blank_waste(sc, ore_row=0)  # the first ore block: empty CU_PCT
    _with_waste_grades(quiet_demo, "{waste = {CU_PCT = 0.05}}")
    inp, got = _summary(quiet_demo)
    assert inp.grade_gaps == ("CU_PCT",)  # the ore gap is still unknown
    cu = np.asarray(inp.table.attributes["CU_PCT"])
    mat = np.asarray(inp.block_model.material)
    assert np.isnan(cu[mat == 0]).sum() == 1 and np.all(cu[mat == 1] == 0.05)
    T, U = blank["tonnes"], blank["CU_PCT_unknown_t"]
    hand = (blank["CU_PCT"] * (T - U) + 0.05 * U) / T
    ok = got["CU_PCT_unknown_t"] == 0  # drawpoints that did not draw the ore gap
    assert ok.sum() >= 2
    np.testing.assert_allclose(got["CU_PCT"][ok], hand[ok], rtol=1e-12)


@pytest.mark.parametrize(
    "text, field",
    [
        ("{AU = 0.0}", "dilution.waste_grades.AU"),
        ("{rubble = {CU_PCT = 0.0}}", "dilution.waste_grades.rubble"),
        ('{CU_PCT = "zero"}', "dilution.waste_grades.CU_PCT"),
        ("{CU_PCT = 0.0, waste = {CU_PCT = 0.0}}", "dilution.waste_grades"),
        ("[0.0]", "dilution.waste_grades"),
    ],
)
def test_bad_waste_grades_are_one_line_errors(quiet_demo, text, field):
    _with_waste_grades(quiet_demo, text)
    with pytest.raises(runner.ScenarioError) as e:
        runner.build_inputs(runner.load_scenario(quiet_demo))
    assert field in str(e.value) and "\n" not in str(e.value)
