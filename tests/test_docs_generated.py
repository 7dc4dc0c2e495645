"""The generated-docs machinery (jaxcave._docs): quick-mode comparison against a
reference table and the docs-number check, on a throw-away repository layout."""

import json

import pytest

from jaxcave import _docs


@pytest.fixture()
def layout(tmp_path, monkeypatch):
    monkeypatch.setattr(_docs, "RESULTS", tmp_path / "results")
    monkeypatch.setattr(_docs, "GENERATED", tmp_path / "docs" / "generated")
    monkeypatch.setattr(_docs, "_failures", [])
    monkeypatch.setattr(_docs, "_checks", [])
    monkeypatch.setattr(_docs, "_unchecked", [])
    (tmp_path / "docs").mkdir()
    return tmp_path


def _reference(name, headline, rows=(("a", "6.03"),)):
    _docs.write_table(name, "T", ["k", "v"], rows, quick=False, headline=headline)
    _docs.render([name])


def test_quick_value_within_combined_se_passes_outside_fails(layout):
    _reference("t", {"n": dict(value=6.0, se=0.1)})
    # 4 combined SE = 4 * hypot(0.1, 0.1) = 0.566
    _docs.write_table("t", "T", ["k"], [], quick=True, headline={
        "n": dict(value=6.5, se=0.1)})  # fmt: skip
    assert _docs._failures == []
    _docs.write_table("t", "T", ["k"], [], quick=True, headline={
        "n": dict(value=6.6, se=0.1)})  # fmt: skip
    assert _docs._failures == ["t: n"]
    with pytest.raises(SystemExit):
        _docs.finish_quick("t")


def test_stated_tolerance_and_missing_reference(layout):
    _reference("t", {"R": dict(value=0.35, tol=0.002)})
    _docs.write_table("t", "T", ["k"], [], quick=True, headline={
        "R": dict(value=0.3515, tol=0.002)})  # fmt: skip
    assert _docs._failures == []
    _docs.write_table("u", "T", ["k"], [], quick=True, headline={"R": 1.0})
    # no reference table yet: reported as unchecked (printed), not passed silently
    assert _docs._failures == []
    assert (
        len(_docs._unchecked) == 1 and "no docs/generated/u.json" in _docs._unchecked[0]
    )


def test_unchecked_quick_run_is_printed(layout, capsys):
    _docs.write_table("u", "T", ["k"], [], quick=True, headline={"R": 1.0})
    _docs.finish_quick("u")  # no failure: returns
    assert "NO REFERENCE TABLE" in capsys.readouterr().out


def test_check_numbers_in_paragraphs_linking_a_table(layout):
    _reference("t", {}, rows=(("n", "6.03"), ("radius", "20.6 cm")))
    readme = layout / "README.md"
    readme.write_text(
        "The fit gives n 6.0 and a radius of 20.6 cm ([table](docs/generated/t.md), "
        "Eq. 2.5 of Paper 3).\n\nUnlinked 7.7 is not checked.\n"
    )
    assert _docs.check(layout) == []
    readme.write_text("The fit gives n 6.1 ([table](docs/generated/t.md)).\n")
    (p,) = _docs.check(layout)
    assert "6.1 is not in t.md" in p


def test_check_hand_edit_include_and_unmarked_table(layout):
    _reference("t", {}, rows=(("n", "6.03"),))
    md = layout / "docs" / "generated" / "t.md"
    md.write_text(md.read_text().replace("6.03", "6.04"))
    page = layout / "docs" / "flow.md"
    page.write_text(
        '--8<-- "docs/generated/missing.md"\n\n| a | b |\n|---|---|\n| 1.5 | 2 |\n\n'
        "<!-- not-generated: thesis values -->\n| a | b |\n|---|---|\n| 1.5 | 2 |\n"
    )
    problems = _docs.check(layout)
    assert any("differs from the rendering" in p for p in problems)
    assert any("missing.md does not exist" in p for p in problems)
    assert sum("neither generated" in p for p in problems) == 1


def test_bench_json_renders(layout, tmp_path):
    b = tmp_path / "b.json"
    rows = [dict(backend="native", ratio=1.3612), dict(backend="jax", ratio=0.37)]
    b.write_text(json.dumps(dict(info=dict(cpu="x"), rows=rows)))
    data = _docs.bench_table(b, "flow_bench", command_line="python benchmarks/flow.py")
    md = _docs.render_markdown(data)
    assert "| native | 1.361 |" in md and "cpu x" in md


def test_this_repository_passes_the_docs_check():
    """The README and docs pages quote only numbers of their generated tables, and
    every generated page is the rendering of its data (what CI's check runs)."""
    assert _docs.check() == []
