"""Builders for the thesis's scenarios (block models, drawpoints, schedules)."""

# _stress_physical_model: induced stress during draw, Papers 3-4 (Engineer S);
# _fines_physical_model, _el_salvador: Paper 5 fines model and the El Salvador-like
# mine scenario (Engineer F).
from ._calibrated import (
    calibration_path as calibration_path,
    load_calibration as load_calibration,
    write_calibration as write_calibration,
)
from ._el_salvador import (
    EL_SALVADOR as EL_SALVADOR,
    MineScenario as MineScenario,
    el_salvador_scenario as el_salvador_scenario,
    mine_coupling as mine_coupling,
    run_mine_scale as run_mine_scale,
)
from ._fines_physical_model import (
    FINES_MODEL as FINES_MODEL,
    M_VS_CU_MODELS as M_VS_CU_MODELS,
    fines_model as fines_model,
    fines_schedule as fines_schedule,
    fit_m_vs_cu as fit_m_vs_cu,
    predict_m as predict_m,
)
from ._flow_calibration import (
    CALIBRATED_FLOW as CALIBRATED_FLOW,
    CALIBRATED_FLOW_RECORD as CALIBRATED_FLOW_RECORD,
    CALIBRATED_STRESS as CALIBRATED_STRESS,
    CALIBRATED_STRESS_RECORD as CALIBRATED_STRESS_RECORD,
    FIT_KG as FIT_KG,
    IMZ_OBSERVED as IMZ_OBSERVED,
    PREDICT_KG as PREDICT_KG,
    calibrated_flow_params as calibrated_flow_params,
    fit_isolated_draw as fit_isolated_draw,
    isolated_draw_readings as isolated_draw_readings,
    kinematic_width as kinematic_width,
)
from ._stress_physical_model import (
    OBSERVED as OBSERVED,
    PHYSICAL_MODEL as PHYSICAL_MODEL,
    STRATEGIES as STRATEGIES,
    Phase as Phase,
    physical_model_block_model as physical_model_block_model,
    physical_model_coupling as physical_model_coupling,
    physical_model_drawpoints as physical_model_drawpoints,
    physical_model_load_cells as physical_model_load_cells,
    physical_model_schedule as physical_model_schedule,
    physical_model_state as physical_model_state,
)
