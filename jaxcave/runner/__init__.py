"""Scenario files, runs and reports: what ``jaxcave run`` and ``jaxcave demo`` do.

A scenario is a TOML file naming the block model, drawpoints, draw schedule (and
optionally a cave surface) in the formats of :mod:`jaxcave.io`, the flow parameters,
the diluent, replicates, seed and outputs (``docs/cli.md``). The pipeline is
:func:`load_scenario` -> :func:`build_inputs` -> :func:`simulate_scenario` ->
:func:`write_outputs`; :func:`run` does all four. A ``[coupling]`` table makes the
run :func:`jaxcave.coupled.simulate_coupled` (stress during draw, fragmentation
during flow, the BCCM size report).
"""

from ._coupling import (
    CouplingSpec as CouplingSpec,
    FragmentationSpec as FragmentationSpec,
    PSDSpec as PSDSpec,
    StressSpec as StressSpec,
    parse_coupling as parse_coupling,
)
from ._inputs import (
    CoupledModels as CoupledModels,
    FlowInputs as FlowInputs,
    build_inputs as build_inputs,
)
from ._report import (
    DrawpointSummary as DrawpointSummary,
    drawpoint_summary as drawpoint_summary,
    ensemble_report_columns as ensemble_report_columns,
    report_columns as report_columns,
)
from ._run import (
    DRAWPOINT_SUMMARY as DRAWPOINT_SUMMARY,
    REPLICATE_REPORT as REPLICATE_REPORT,
    REPORT as REPORT,
    SUMMARY as SUMMARY,
    RunResult as RunResult,
    coupling_note as coupling_note,
    run as run,
    run_fields as run_fields,
    simulate_scenario as simulate_scenario,
    write_outputs as write_outputs,
)
from ._scenario import (
    Scenario as Scenario,
    ScenarioError as ScenarioError,
    bundled_scenario_path as bundled_scenario_path,
    load_scenario as load_scenario,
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
    "run",
    "run_fields",
    "simulate_scenario",
    "write_outputs",
    "Scenario",
    "ScenarioError",
    "bundled_scenario_path",
    "load_scenario",
]
