"""Coupled flow: stress during draw and fragmentation during flow."""

# --- stress during draw and the driver (Engineer S) ---
from ._calibrate import (
    calibrate_flow_condition as calibrate_flow_condition,
    calibration_residuals as calibration_residuals,
    probe_ratios as probe_ratios,
)

# --- fragmentation during flow (Engineer F) ---
from ._ensemble import simulate_coupled_ensemble as simulate_coupled_ensemble
from ._fragmentation import (
    AbstractFragmentation as AbstractFragmentation,
    BCCMReport as BCCMReport,
    FragState as FragState,
    TravelDistanceFragmentation as TravelDistanceFragmentation,
    field_at_parcels as field_at_parcels,
    psd_from_percentiles as psd_from_percentiles,
    report_rows as report_rows,
    sieve_series as sieve_series,
    stack_reports as stack_reports,
)
from ._probes import (
    LoadCellProbe as LoadCellProbe,
    ProbeSeries as ProbeSeries,
    probe_stress as probe_stress,
)
from ._simulate import (
    CoupledResult as CoupledResult,
    simulate_coupled as simulate_coupled,
    stress_key_for as stress_key_for,
)
from ._stress import (
    StressCoupling as StressCoupling,
    coupled_stress as coupled_stress,
    lithostatic_stress as lithostatic_stress,
    movement_zone_height as movement_zone_height,
    s_field_normals as s_field_normals,
    stress_grid as stress_grid,
    vertical_stress as vertical_stress,
)
