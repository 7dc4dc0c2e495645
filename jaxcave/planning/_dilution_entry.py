"""Laubscher's dilution entry and the draw control factor, thesis Eqs. 2.5-2.6.

``DE = 100 (H_dc sf - H_iz) / (H_dc sf) DCF`` (Eq. 2.5) is the percentage of the
ore draw column (height ``H_dc``, from the drawpoint to the ore/waste contact)
extracted when dilution first reports at a drawpoint, the definition the runner's
``dilution_entry_pct`` and Table 1 share (``docs/planning.md``, "Which dilution
entry to use");
``DCF = 1 - 0.055 d_e / 100`` (Eq. 2.6) with ``d_e`` the monthly standard deviation
of drawpoint extraction in tonnes. Eq. 2.6 is transcribed as printed in the thesis
(its table layout is garbled around the fraction; the printed form is the one
used). The helpers compute ``d_e`` from a draw schedule and the height of
interaction from a simulated movement zone, so the formula can be set beside the
simulator on the same layout.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from .._validate import check, check_nonnegative, check_positive

__all__ = [
    "SWELL_FACTORS",
    "swell_factor",
    "draw_control_factor",
    "laubscher_dilution_entry",
    "monthly_extraction_std",
    "interaction_height",
    "DAYS_PER_MONTH",
]

#: Swell factors of thesis section 2.3 (after Eq. 2.5), by fragmentation.
SWELL_FACTORS = {"fine": 1.16, "medium": 1.12, "coarse": 1.08}
#: The thesis's range of the swell factor (coarse to fine).
SWELL_RANGE = (1.08, 1.16)
#: Mean days per month (365.25 / 12), to turn period tonnes into monthly tonnes.
DAYS_PER_MONTH = 365.25 / 12.0
#: Eq. 2.6 gives DCF > 0 only for d_e < 100 / 0.055 t.
DE_STD_MAX_T = 100.0 / 0.055


def swell_factor(fragmentation: str) -> float:
    """The swell factor sf of Eq. 2.5 for ``"fine"`` (1.16), ``"medium"`` (1.12)
    or ``"coarse"`` (1.08) fragmentation (thesis section 2.3)."""
    if fragmentation not in SWELL_FACTORS:
        raise ValueError(
            f"fragmentation: expected one of {', '.join(SWELL_FACTORS)}, got "
            f"{fragmentation!r}"
        )
    return SWELL_FACTORS[fragmentation]


def draw_control_factor(std_t: ArrayLike) -> Array:
    """Laubscher's draw control factor, thesis Eq. 2.6: ``DCF = 1 - 0.055 d_e/100``.

    Args:
        std_t: ``d_e``, the monthly standard deviation of drawpoint extraction,
            tonnes, in [0, 1818.18) (where the printed Eq. 2.6 stays > 0).

    Returns:
        DCF (dimensionless, in (0, 1]).
    """
    de = jnp.asarray(
        check(
            std_t,
            lambda v: ~((v >= 0) & (v < DE_STD_MAX_T)),
            "std_t",
            f"monthly standard deviation in [0, {DE_STD_MAX_T:.2f}) t (Eq. 2.6 "
            "gives DCF > 0 only there)",
        )
    )
    return 1.0 - 0.055 * de / 100.0


def laubscher_dilution_entry(
    column_height_m: ArrayLike,
    swell: ArrayLike,
    interaction_height_m: ArrayLike,
    dcf: ArrayLike = 1.0,
) -> Array:
    """Laubscher's dilution entry, thesis Eq. 2.5:
    ``DE = 100 (H_dc sf - H_iz) / (H_dc sf) DCF``.

    Args:
        column_height_m: height of the ore draw column ``H_dc`` (drawpoint to
            the ore/waste contact; the runner's ``ore_height_m``), m (> 0).
        swell: swell factor ``sf`` in [1.08, 1.16] (the thesis's values for
            coarse to fine fragmentation; :func:`swell_factor`).
        interaction_height_m: height of interaction ``H_iz``, m, in
            [0, H_dc sf) (at ``H_dc sf`` the column is all interaction zone).
        dcf: draw control factor in (0, 1] (:func:`draw_control_factor`).

    Returns:
        DE, % of the ore column extracted when dilution first reports.
    """
    h = jnp.asarray(check_positive(column_height_m, "column_height_m"))
    lo, hi = SWELL_RANGE
    sf = jnp.asarray(
        check(
            swell,
            lambda v: ~((v >= lo - 1e-12) & (v <= hi + 1e-12)),
            "swell",
            f"in [{lo}, {hi}] (thesis: coarse 1.08, medium 1.12, fine 1.16)",
        )
    )
    hiz = jnp.asarray(check_nonnegative(interaction_height_m, "interaction_height_m"))
    hiz = check(
        hiz,
        lambda v: ~(v < h * sf),
        "interaction_height_m",
        "< column_height_m * swell (H_iz < H_dc sf)",
    )
    f = jnp.asarray(check(dcf, lambda v: ~((v > 0) & (v <= 1)), "dcf", "in (0, 1]"))
    return 100.0 * (h * sf - hiz) / (h * sf) * f


def monthly_extraction_std(tonnes, period_days) -> float:
    """``d_e`` of Eq. 2.6 from a schedule: the standard deviation over the active
    drawpoints of their monthly tonnes, averaged over periods.

    A period's tonnes are spread evenly over its days (monthly tonnes = period
    tonnes x 30.44 / days); a drawpoint is active in a period when it draws
    (> 0 t); periods with fewer than two active drawpoints are skipped. This is
    our reading of "the monthly standard deviation of drawpoint extraction": the
    thesis does not say over what the deviation is taken.

    Args:
        tonnes: tonnes ``(P, D)`` per period and drawpoint.
        period_days: days per period (scalar or ``(P,)``, > 0).

    Returns:
        ``d_e`` in tonnes (NaN if no period has two active drawpoints).
    """
    t = np.asarray(tonnes, float)
    if t.ndim != 2:
        raise ValueError(f"tonnes: expected (periods, drawpoints), got {t.shape}")
    days = np.broadcast_to(np.asarray(period_days, float), (t.shape[0],))
    if not np.all(days > 0):
        raise ValueError(f"period_days: expected > 0, got {days[~(days > 0)][:3]}")
    monthly = t * (DAYS_PER_MONTH / days)[:, None]
    stds = []
    for p in range(t.shape[0]):
        act = monthly[p][t[p] > 0]
        if act.size >= 2:
            stds.append(float(np.std(act)))
    return float(np.mean(stds)) if stds else float("nan")


def interaction_height(
    movement_zone, drawpoint_cells, cell_size: float, coverage: float = 0.95
) -> float:
    """Height of interaction ``H_iz`` of a simulated layout, m: from the
    drawpoint level to the lowest level at which the movement zone covers at
    least ``coverage`` of the plan between the drawpoints (the bounding box of
    their cells), where the flow zones of the drawpoints have merged (thesis
    2.2.1). The coverage threshold is our choice (the thesis defines H_iz in
    words only).

    Args:
        movement_zone: ``(nx, ny, nz)`` mask of cells that moved
            (:func:`jaxcave.flow.movement_zone`).
        drawpoint_cells: the drawpoints' cells, ``[[(i, j, k), ...], ...]``.
        cell_size: m.
        coverage: fraction in (0, 1].

    Returns:
        H_iz in m, or NaN if no level is covered.
    """
    if not 0 < coverage <= 1:
        raise ValueError(f"coverage: expected a fraction in (0, 1], got {coverage!r}")
    mz = np.asarray(movement_zone, bool)
    cells = np.asarray([c for fp in drawpoint_cells for c in fp])
    i0, j0, k0 = cells.min(axis=0)
    i1, j1, _ = cells.max(axis=0)
    box = mz[i0 : i1 + 1, j0 : j1 + 1, :]
    frac = box.mean(axis=(0, 1))
    ks = np.nonzero(frac[k0:] >= coverage)[0]
    return float(ks[0] * cell_size) if ks.size else float("nan")
