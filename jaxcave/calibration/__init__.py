"""Fitting parameter pytrees to data by gradients, with constraint transforms."""

from ._fit import (
    PENALTY_FACTOR as PENALTY_FACTOR,
    ConvergenceWarning as ConvergenceWarning,
    FitResult as FitResult,
    InvalidFitError as InvalidFitError,
    common_random_normals as common_random_normals,
    least_squares as least_squares,
    minimise as minimise,
)
from ._transforms import (
    AbstractTransform as AbstractTransform,
    Fixed as Fixed,
    Identity as Identity,
    Interval as Interval,
    Positive as Positive,
    constrain as constrain,
    transforms_like as transforms_like,
    unconstrain as unconstrain,
)
