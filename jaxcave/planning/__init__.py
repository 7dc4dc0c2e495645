"""Planning relations used beside the flow simulator (thesis chapter 2 and 3.3).

- draw control (:func:`draw_rule`, :func:`plan_schedule`, :func:`controlled_scan`):
  target tonnes to tonnes per drawpoint under HOD limits, a maximum rate and a
  strategy (:class:`Uniform`, :class:`Sequenced`, :class:`UniformityBand`,
  :class:`Scheduled`), the excess carried;
- uniformity of draw: UI and SUI (Eq. 2.8, :func:`uniformity_index`) and Table 1's
  tonnes-in-isolation to dilution-entry relation;
- Laubscher's dilution entry and draw control factor (Eqs. 2.5-2.6);
- Kvapil's opening (Eq. 2.1), the ellipsoid diameter (Eq. 2.2), the friction angle
  from Cu (Eq. 2.3), the interaction diameter (Eq. 2.4);
- hang-up indicators (3.3): D/d and the drawbell volume ratio as risk levels;
- schedule optimisation (:func:`optimize_schedule`, :class:`MetalValue`): projected
  stochastic gradient steps on the expected outcome of the flow
  (:func:`jaxcave.flow.schedule_grad`).

Numeric relations are pure JAX functions (jit, vmap, grad); arguments are checked
against each relation's validity range (``ValueError`` naming the argument, value
and range; ``equinox.error_if`` under ``jit``).
"""

from ._dilution_entry import (
    DAYS_PER_MONTH,
    SWELL_FACTORS,
    draw_control_factor,
    interaction_height,
    laubscher_dilution_entry,
    monthly_extraction_std,
    swell_factor,
)
from ._draw_control import (
    LIMIT_NAMES,
    AbstractStrategy,
    DrawControl,
    DrawControlState,
    DrawInfo,
    Scheduled,
    Sequenced,
    Uniform,
    UniformityBand,
    controlled_scan,
    draw_rule,
    init_draw_control,
    open_periods_from_schedule,
    plan_schedule,
    waterfill,
)
from ._ellipsoid import (
    KVAPIL_WIDTH_PER_D50,
    ellipsoid_diameter,
    friction_angle_from_cu,
    interaction_diameter,
    kvapil_opening_width,
)
from ._hangup import (
    KVAPIL_RATIO,
    ORE_PASS_RATIO,
    drawbell_volume_ratio,
    hangup_risk_level,
    largest_fragment_m,
    opening_ratio,
    risk_names,
)
from ._optimize import (
    MetalValue,
    OptimiserState,
    ScheduleOptimisation,
    evaluate_schedule,
    optimize_schedule,
    project_schedule,
)
from ._uniformity import (
    GAMMA,
    UniformityDERow,
    default_neighbour_radius,
    dilution_entry_from_isolation,
    isolated_tonnage_pct,
    load_uniformity_table,
    neighbours_within,
    table1_fit,
    uniformity_index,
    uniformity_table_provenance,
)

__all__ = [
    "DAYS_PER_MONTH",
    "GAMMA",
    "KVAPIL_RATIO",
    "KVAPIL_WIDTH_PER_D50",
    "LIMIT_NAMES",
    "MetalValue",
    "ORE_PASS_RATIO",
    "SWELL_FACTORS",
    "AbstractStrategy",
    "DrawControl",
    "DrawControlState",
    "DrawInfo",
    "ScheduleOptimisation",
    "Scheduled",
    "Sequenced",
    "Uniform",
    "UniformityBand",
    "UniformityDERow",
    "controlled_scan",
    "default_neighbour_radius",
    "dilution_entry_from_isolation",
    "draw_control_factor",
    "draw_rule",
    "drawbell_volume_ratio",
    "ellipsoid_diameter",
    "evaluate_schedule",
    "friction_angle_from_cu",
    "hangup_risk_level",
    "init_draw_control",
    "interaction_diameter",
    "interaction_height",
    "isolated_tonnage_pct",
    "kvapil_opening_width",
    "largest_fragment_m",
    "laubscher_dilution_entry",
    "load_uniformity_table",
    "monthly_extraction_std",
    "neighbours_within",
    "open_periods_from_schedule",
    "opening_ratio",
    "optimize_schedule",
    "OptimiserState",
    "plan_schedule",
    "project_schedule",
    "risk_names",
    "swell_factor",
    "table1_fit",
    "uniformity_index",
    "uniformity_table_provenance",
    "waterfill",
]
