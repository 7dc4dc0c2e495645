"""Secondary fragmentation: size distributions, the Block Caving Comminution Model
(Paper 1) and travel-distance breakage (Paper 2)."""

from ._breakage import (
    AbstractBreakage as AbstractBreakage,
    NonNormalizedBreakage as NonNormalizedBreakage,
    NormalizedBreakage as NormalizedBreakage,
    max_delta as max_delta,
)
from ._fit import (
    BCCMFit as BCCMFit,
    BCCMTestData as BCCMTestData,
    FTest as FTest,
    bccm_predictions as bccm_predictions,
    bccm_residuals as bccm_residuals,
    f_test as f_test,
    fit_bccm as fit_bccm,
    implied_denominator_dof as implied_denominator_dof,
    mse_percent2 as mse_percent2,
)
from ._lab_tests import (
    BCCMComparison as BCCMComparison,
    BCCMLabTests as BCCMLabTests,
    compare_bccm_models as compare_bccm_models,
    read_bccm_tests_csv as read_bccm_tests_csv,
    write_bccm_comparison as write_bccm_comparison,
)
from ._model import (
    BCCM as BCCM,
    check_residence_time as check_residence_time,
    product_grid as product_grid,
)
from ._plug_flow import (
    AbstractPlugFlowSolver as AbstractPlugFlowSolver,
    Expm as Expm,
    Reid as Reid,
    pan_as_sink as pan_as_sink,
    rate_matrix as rate_matrix,
    reid_coefficients as reid_coefficients,
    reid_solution as reid_solution,
)
from ._presets import (
    bccm_preset as bccm_preset,
    bccm_preset_residence_time as bccm_preset_residence_time,
    bccm_test_pressures as bccm_test_pressures,
    paper1_feed as paper1_feed,
    paper1_sieves as paper1_sieves,
)
from ._psd import (
    FRACTION_TOL as FRACTION_TOL,
    HARDIN_CUTOFF_MM as HARDIN_CUTOFF_MM,
    PSD as PSD,
    fractions_to_passing as fractions_to_passing,
    hardin_relative_breakage as hardin_relative_breakage,
    marsal_breakage as marsal_breakage,
    passing_to_fractions as passing_to_fractions,
    percentile as percentile,
)
from ._reconstruct import (
    AbstractSizeCurve as AbstractSizeCurve,
    GaudinSchuhmann as GaudinSchuhmann,
    RosinRammler as RosinRammler,
    Swebrec as Swebrec,
    fit_gaudin_schuhmann as fit_gaudin_schuhmann,
    fit_rosin_rammler as fit_rosin_rammler,
    fit_swebrec as fit_swebrec,
)
from ._residence import (
    residence_time as residence_time,
    scaled_rates as scaled_rates,
    travel_residence_time as travel_residence_time,
)
from ._selection import SelectionFunction as SelectionFunction
from ._travel import (
    R50Model as R50Model,
    TravelData as TravelData,
    bccm_travel_percentiles as bccm_travel_percentiles,
    default_travel_start as default_travel_start,
    fit_bccm_travel as fit_bccm_travel,
    fit_r50 as fit_r50,
    reconstruct_feed as reconstruct_feed,
    travel_data as travel_data,
    travel_sieves as travel_sieves,
    tube_vertical_stress as tube_vertical_stress,
)
