"""The void-diffusion gravity-flow cellular automaton (thesis 2.5, Paper 5 Eqs. 1-4).

Public API: inputs (:class:`BlockModel`, :class:`Drawpoints`, :class:`FlowParams`,
:func:`make_schedule`), the state (:class:`FlowState`, :func:`init_state`), the rule
(:func:`run_period`, :class:`PeriodRecord`; ``backend="jax"`` the reference kernel,
``"native"`` a compiled sequential CPU kernel, see :func:`native_available`),
drivers (:func:`simulate`, :func:`simulate_ensemble`, :func:`simulate_scan`,
checkpoints) and derived outputs.
"""

from ._kernel import PeriodRecord, run_period
from ._model import BlockModel, Drawpoints, FlowParams, make_schedule
from ._native import NativeBackendError, native_available
from ._outputs import (
    cell_markers,
    cumulative_dilution,
    dilution,
    dilution_entry,
    draw_column_tonnes,
    ensemble_bands,
    extraction_log,
    extraction_zone,
    movement_zone,
    zone_height,
    zone_width,
)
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
    replicate_axes,
)

__all__ = [
    "AIR",
    "GAP",
    "ROCK",
    "VOID",
    "BlockModel",
    "Drawpoints",
    "FlowParams",
    "FlowState",
    "NativeBackendError",
    "PeriodRecord",
    "batch_states",
    "cell_markers",
    "cumulative_dilution",
    "dilution",
    "dilution_entry",
    "draw_column_tonnes",
    "ensemble_bands",
    "extraction_log",
    "extraction_zone",
    "init_state",
    "load_checkpoint",
    "log_capacity_for",
    "make_schedule",
    "replicate",
    "replicate_axes",
    "movement_zone",
    "native_available",
    "run_period",
    "save_checkpoint",
    "simulate",
    "simulate_ensemble",
    "simulate_scan",
    "zone_height",
    "zone_width",
]
