"""The runner is a pipeline: parse the scenario, build the inputs, simulate, report.

Each module of ``jaxcave/runner/`` belongs to one stage and imports (anywhere in
the file, imports inside functions included) only modules of its own stage or an
earlier one, and no two modules import each other in a circle. Within a stage the
modules are listed in reading order: each imports only those listed before it.
Read from the source with ``ast``: nothing is imported or run.
"""

import ast
from pathlib import Path

import pytest

RUNNER = Path(__file__).resolve().parents[1] / "jaxcave" / "runner"

# the stages in pipeline order, each with its modules (docs/runner.md)
LAYERS = (
    ("base", ("_errors", "_reader")),
    (
        "parse",
        (
            "_coupling_spec",
            "_cave_spec",
            "_draw_control_spec",
            "_optimize_spec",
            "_scenario",
        ),
    ),
    (
        "inputs",
        (
            "_columns",
            "_footprints",
            "_sparse",
            "_coupling",
            "_cave",
            "_waste_grades",
            "_draw_column",
            "_draw_control",
            "_inputs",
        ),
    ),  # fmt: skip
    ("simulate", ("_checkpoint", "_simulate")),
    (
        "report",
        (
            "_recovery",
            "_report",
            "_figures",
            "_cave_report",
            "_draw_control_report",
            "_grade_tonnage",
            "_outputs",
        ),
    ),
    (
        "run",
        ("_run", "_calibrate_flow", "_calibrate_flow_history", "_optimize", "__init__"),
    ),
)
STAGE = {m: i for i, (_, mods) in enumerate(LAYERS) for m in mods}
# the reading order: within a stage, a module imports only those listed before it
ORDER = {m: i for i, m in enumerate(m for _, mods in LAYERS for m in mods)}


def runner_imports(source: str, package: str = "jaxcave.runner") -> set[str]:
    """The runner modules a module's source imports, at any depth of the file."""
    out = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.ImportFrom):
            if node.level == 1:  # from .X import ..., from . import X
                mod = node.module
            elif node.level == 0 and (node.module or "").startswith(package):
                mod = node.module[len(package) + 1 :] or None
            else:
                continue  # another package (from .. import flow, numpy, ...)
            if mod is None:
                out.update(a.name for a in node.names)
            else:
                out.add(mod.split(".")[0])
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith(package + "."):
                    out.add(a.name[len(package) + 1 :].split(".")[0])
    return out


def violations(sources: dict[str, str]) -> list[str]:
    """Every import of a later stage, of an unknown module, and every cycle."""
    graph = {m: runner_imports(src) for m, src in sources.items()}
    bad = []
    for m, deps in sorted(graph.items()):
        if m not in STAGE:
            bad.append(f"{m}: not in LAYERS (give it a stage)")
            continue
        for d in sorted(deps):
            if d not in STAGE:
                bad.append(f"{m} imports {d}, which is not in LAYERS")
            elif STAGE[d] > STAGE[m]:
                bad.append(
                    f"{m} ({LAYERS[STAGE[m]][0]}) imports {d} of the later stage "
                    f"{LAYERS[STAGE[d]][0]}"
                )
            elif ORDER[d] >= ORDER[m]:
                bad.append(f"{m} imports {d}, listed after it in its stage")
    # cycles (within a stage too): depth-first search for a back edge
    state: dict[str, int] = {}

    def visit(m, path):
        state[m] = 1
        for d in sorted(graph.get(m, ())):
            if d == m or state.get(d) == 1:
                bad.append("import cycle: " + " -> ".join([*path, d]))
            elif d in graph and d not in state:
                visit(d, [*path, d])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return bad


def _sources() -> dict[str, str]:
    return {p.stem: p.read_text() for p in sorted(RUNNER.glob("*.py"))}


def test_every_runner_module_imports_only_earlier_stages():
    sources = _sources()
    assert set(sources) == set(STAGE), "LAYERS and jaxcave/runner/*.py differ"
    assert violations(sources) == []


# the shapes of import the check must see: top level, inside a function, the
# module form, the absolute form
@pytest.mark.parametrize(
    "line",
    [
        "from ._run import RunResult",
        "def f():\n    from ._outputs import write_outputs",
        "def f():\n    if x:\n        from . import _figures",
        "import jaxcave.runner._simulate",
        "from jaxcave.runner._report import input_notes",
    ],
)
def test_a_later_stage_import_fails(line):
    sources = _sources()
    sources["_scenario"] += "\n" + line + "\n"
    assert any(v.startswith("_scenario (parse) imports") for v in violations(sources))


def test_a_cycle_within_a_stage_fails():
    sources = _sources()
    sources["_coupling_spec"] += "\nfrom ._scenario import Scenario\n"
    bad = violations(sources)
    assert "_coupling_spec imports _scenario, listed after it in its stage" in bad
    assert any("cycle" in v for v in bad)


def test_the_old_layout_fails():
    """The runner before it was layered (four modules in a circle, ``_run``
    simulating and writing): the check names the cycle and the later-stage
    imports."""
    old = {
        "_scenario": "def f():\n    from ._coupling import parse_coupling\n"
        "    from ._cave import parse_cave\n",
        "_coupling": "from ._scenario import ScenarioError\n"
        "def g():\n    from ._inputs import _column\n",
        "_inputs": "from ._footprints import drawpoint_footprints\n"
        "from ._scenario import Scenario\n"
        "def h():\n    from ._coupling import build_coupling\n",
        "_footprints": "from ._scenario import Scenario\n",
        "_cave": "def k():\n    from ._run import RunResult\n",
        "_run": "from ._inputs import build_inputs\n",
    }
    bad = violations(old)
    assert any("cycle" in v and "_coupling" in v for v in bad)
    assert any(v.startswith("_scenario (parse) imports _coupling") for v in bad)
    assert any(v.startswith("_cave (inputs) imports _run") for v in bad)
