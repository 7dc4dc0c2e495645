"""The void-diffusion gravity-flow cellular automaton (thesis 2.5, Paper 5 Eqs. 1-4).

Public API: inputs (:class:`BlockModel`, :class:`Drawpoints`, :class:`FlowParams`,
:func:`make_schedule`), the state (:class:`FlowState`, :func:`init_state`), the rule
(:func:`run_period`, :class:`PeriodRecord`; ``backend="jax"`` the reference kernel,
``"native"`` a compiled sequential CPU kernel, see :func:`native_available`),
drivers (:func:`simulate`, :func:`simulate_ensemble`, :func:`simulate_scan`,
checkpoints) and derived outputs.
"""

from ._cave import (
    CaveRecord,
    CaveRun,
    CaveSpec,
    CaveState,
    cave_period,
    cave_profile,
    drawpoint_air_gap,
    parcel_balance,
    simulate_cave,
    simulate_cave_ensemble,
)
from ._grad import expected_grad, score_function_estimate
from ._kernel import PathwiseGradientError, PeriodRecord, run_period
from ._markers import marker_recovery, recovery_metrics, synthetic_recoveries
from ._model import BlockModel, Drawpoints, FlowParams, make_schedule
from ._native import NativeBackendError, native_available
from ._outputs import (
    cell_markers,
    cumulative_dilution,
    dilution,
    dilution_entry,
    displaced_zone,
    displacement,
    draw_column_tonnes,
    ensemble_bands,
    extraction_log,
    extraction_zone,
    imz_size,
    movement_zone,
    zone_height,
    zone_width,
)
from ._scaling import lateral_variance, scale_n
from ._simulate import (
    load_checkpoint,
    log_capacity_for,
    save_checkpoint,
    simulate,
    simulate_ensemble,
    simulate_scan,
)
from ._state import (
    AIR,
    GAP,
    ROCK,
    VOID,
    FlowState,
    batch_states,
    init_state,
    replicate,
)

__all__ = [
    "AIR",
    "GAP",
    "ROCK",
    "VOID",
    "BlockModel",
    "CaveRecord",
    "CaveRun",
    "CaveSpec",
    "CaveState",
    "Drawpoints",
    "FlowParams",
    "FlowState",
    "NativeBackendError",
    "PathwiseGradientError",
    "PeriodRecord",
    "cave_period",
    "cave_profile",
    "batch_states",
    "cell_markers",
    "cumulative_dilution",
    "dilution",
    "dilution_entry",
    "displaced_zone",
    "displacement",
    "drawpoint_air_gap",
    "draw_column_tonnes",
    "ensemble_bands",
    "expected_grad",
    "extraction_log",
    "extraction_zone",
    "imz_size",
    "init_state",
    "lateral_variance",
    "load_checkpoint",
    "log_capacity_for",
    "make_schedule",
    "marker_recovery",
    "replicate",
    "movement_zone",
    "native_available",
    "parcel_balance",
    "recovery_metrics",
    "run_period",
    "save_checkpoint",
    "scale_n",
    "score_function_estimate",
    "simulate",
    "simulate_cave",
    "simulate_cave_ensemble",
    "simulate_ensemble",
    "simulate_scan",
    "synthetic_recoveries",
    "zone_height",
    "zone_width",
]
