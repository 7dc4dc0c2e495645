"""Stress in the caved column: Janssen closed forms and the CA stress model."""

from ._ca import (
    CAStressParams as CAStressParams,
    CAStressResult as CAStressResult,
    StressGrid as StressGrid,
    base_stress_statistics as base_stress_statistics,
    ca_stress as ca_stress,
    ca_stress_ensemble as ca_stress_ensemble,
)
from ._ca_boundary import (
    AbstractBoundary as AbstractBoundary,
    DropAtWalls as DropAtWalls,
    Periodic as Periodic,
    RenormaliseAtWalls as RenormaliseAtWalls,
)
from ._ca_calibration import (
    StaticCalibration as StaticCalibration,
    calibrate_static_model as calibrate_static_model,
    calibrate_static_models as calibrate_static_models,
    calibration_table as calibration_table,
    eq5_buoyancy as eq5_buoyancy,
    static_model_grid as static_model_grid,
    write_calibration_csv as write_calibration_csv,
)
from ._ca_flow import (
    FlowCondition as FlowCondition,
    PiecewiseLinear as PiecewiseLinear,
)
from ._janssen import (
    GRAVITY as GRAVITY,
    AbstractKCoefficient as AbstractKCoefficient,
    Jaky as Jaky,
    RankineActive as RankineActive,
    RankinePassive as RankinePassive,
    Walker as Walker,
    hydraulic_radius_circle as hydraulic_radius_circle,
    hydraulic_radius_polygon as hydraulic_radius_polygon,
    hydraulic_radius_rectangle as hydraulic_radius_rectangle,
    janssen_vertical_stress as janssen_vertical_stress,
    tributary_stagnant_stress as tributary_stagnant_stress,
    walker_distribution_factor as walker_distribution_factor,
    wall_friction_coefficient as wall_friction_coefficient,
)
from ._scaling import (
    scale_coupling as scale_coupling,
    scale_E as scale_E,
    scale_R as scale_R,
    transmission_length as transmission_length,
)
