"""Scenario files, runs and reports: what ``jaxcave run`` and ``jaxcave demo`` do.

A scenario is a TOML file naming the block model, drawpoints, draw schedule (and
optionally a cave surface) in the formats of :mod:`jaxcave.io`, the flow parameters,
the diluent, replicates, seed and outputs (``docs/cli.md``). The pipeline is
:func:`load_scenario` -> :func:`build_inputs` -> :func:`simulate_scenario` ->
:func:`write_outputs`; :func:`run` does all four. A ``[coupling]`` table makes the
run :func:`jaxcave.coupled.simulate_coupled` (stress during draw, fragmentation
during flow, the BCCM size report).

The modules, in the order of the pipeline (each imports only modules of its own
or an earlier stage; ``tests/test_runner_layers.py`` checks it, and
``docs/runner.md`` describes each):

- base: ``_errors`` (:class:`ScenarioError`), ``_reader`` (typed TOML fields);
- parse: ``_coupling_spec``, ``_cave_spec``, ``_draw_control_spec`` (the section
  tables), ``_scenario`` (the file);
- inputs: ``_columns``, ``_footprints``, ``_sparse``, ``_coupling``, ``_cave``,
  ``_draw_control``, ``_inputs`` (:func:`build_inputs`);
- simulate: ``_checkpoint``, ``_simulate`` (:func:`simulate_scenario`);
- report: ``_report``, ``_figures``, ``_cave_report``, ``_draw_control_report``,
  ``_outputs`` (:func:`write_outputs`);
- run: ``_run`` (:func:`run`), ``_calibrate_flow``, ``_optimize``
  (:func:`optimize_scenario`, ``jaxcave optimize``).
"""

from ._coupling_spec import (
    CouplingSpec as CouplingSpec,
    FragmentationSpec as FragmentationSpec,
    PSDSpec as PSDSpec,
    StressSpec as StressSpec,
    coupling_note as coupling_note,
    parse_coupling as parse_coupling,
)
from ._inputs import (
    CoupledModels as CoupledModels,
    FlowInputs as FlowInputs,
    build_inputs as build_inputs,
)
from ._optimize import (
    OptimizeOutput as OptimizeOutput,
    optimize_scenario as optimize_scenario,
)
from ._optimize_spec import OptimizeSpec as OptimizeSpec
from ._outputs import (
    DRAWPOINT_SUMMARY as DRAWPOINT_SUMMARY,
    REPLICATE_REPORT as REPLICATE_REPORT,
    REPORT as REPORT,
    SUMMARY as SUMMARY,
    run_fields as run_fields,
    write_outputs as write_outputs,
)
from ._report import (
    DrawpointSummary as DrawpointSummary,
    drawpoint_summary as drawpoint_summary,
    ensemble_report_columns as ensemble_report_columns,
    report_columns as report_columns,
)
from ._run import run as run
from ._scenario import (
    Scenario as Scenario,
    ScenarioError as ScenarioError,
    bundled_scenario_path as bundled_scenario_path,
    load_scenario as load_scenario,
)
from ._simulate import (
    RunResult as RunResult,
    simulate_scenario as simulate_scenario,
)

__all__ = [
    "CouplingSpec",
    "FragmentationSpec",
    "PSDSpec",
    "StressSpec",
    "parse_coupling",
    "CoupledModels",
    "FlowInputs",
    "build_inputs",
    "DrawpointSummary",
    "drawpoint_summary",
    "ensemble_report_columns",
    "report_columns",
    "DRAWPOINT_SUMMARY",
    "REPLICATE_REPORT",
    "REPORT",
    "SUMMARY",
    "RunResult",
    "coupling_note",
    "OptimizeOutput",
    "OptimizeSpec",
    "optimize_scenario",
    "run",
    "run_fields",
    "simulate_scenario",
    "write_outputs",
    "Scenario",
    "ScenarioError",
    "bundled_scenario_path",
    "load_scenario",
]
