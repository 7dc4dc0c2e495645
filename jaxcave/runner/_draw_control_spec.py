"""The ``[draw_control]`` table: the draw-control rule and what its report uses.

Parsed field by field when the scenario is loaded (:func:`parse_draw_control`,
one-line :class:`ScenarioError`); the rule is applied to the schedule when the
inputs are built (:mod:`._draw_control`) and reported after the simulation
(:mod:`._draw_control_report`). Format: ``docs/cli.md``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ._reader import _Reader

__all__ = ["DRAW_STRATEGIES", "DrawControlSpec", "parse_draw_control"]

_KEYS = frozenset(
    {
        "strategy",
        "hod_limit_m",
        "max_rate_t",
        "band_m",
        "neighbour_radius_m",
        "opening_width_m",
        "drawbell_volume_m3",
        "volume_ratio_thresholds",
        "isolated_ui",
        "swell_factor",
    }
)

#: ``[draw_control] strategy`` values (see :mod:`jaxcave.planning`).
DRAW_STRATEGIES = ("schedule", "uniform", "sequenced", "band")


@dataclasses.dataclass(frozen=True)
class DrawControlSpec:
    """The ``[draw_control]`` table: the draw-control rule applied to the
    schedule (:mod:`jaxcave.planning`) and what the draw-control report uses.

    Attributes:
        strategy: ``"schedule"`` (the schedule's split, limits applied),
            ``"uniform"``, ``"sequenced"`` (drawpoints open when the schedule
            first draws them) or ``"band"`` (sequenced, neighbours within
            ``band_m`` of HOD).
        hod_limit_m: height-of-draw limit, m: one number for every drawpoint, a
            mapping drawpoint name -> m (``"default"`` for the drawpoints not
            named; without it those have no limit), or None (none).
        max_rate_t: most tonnes per drawpoint and period, or None (none).
        band_m: the uniformity band (strategy ``"band"``), m.
        neighbour_radius_m: drawpoints closer than this are neighbours (Eq. 2.8's
            UI and the band); None: 1.65 x the median nearest-drawpoint distance.
        opening_width_m: drawpoint opening width D for the hang-up ratios, m, or
            None (no hang-up risk reported).
        drawbell_volume_m3: drawbell volume for the volume ratio, or None.
        volume_ratio_thresholds: increasing thresholds of the volume ratio (the
            thesis gives none; its Figure 3.10 is not tabulated), or None.
        isolated_ui: UI from which a period's tonnes count as drawn in isolation
            (for Table 1's relation; the thesis does not give it; default 1.0).
        swell_factor: sf of Laubscher's Eq. 2.5 in [1.08, 1.16] (default 1.12,
            the thesis's "medium" fragmentation).
    """

    strategy: str = "schedule"
    hod_limit_m: float | Mapping[str, float] | None = None
    max_rate_t: float | None = None
    band_m: float | None = None
    neighbour_radius_m: float | None = None
    opening_width_m: float | None = None
    drawbell_volume_m3: float | None = None
    volume_ratio_thresholds: tuple[float, ...] | None = None
    isolated_ui: float = 1.0
    swell_factor: float = 1.12


def parse_draw_control(path: Path, raw: Any) -> DrawControlSpec | None:
    """Validate a ``[draw_control]`` table (``None``: the schedule is drawn as
    written). Raises :class:`ScenarioError` (one line) for an unknown key or a bad
    value."""
    if raw is None:
        return None
    t = "draw_control"
    r = _Reader(path, {t: raw})
    if not isinstance(raw, dict):
        raise r.error(t, "expected a table ([draw_control])", raw)
    for key in raw:
        if key not in _KEYS:
            raise r.error(
                f"{t}.{key}",
                f"unknown key (expected one of {', '.join(sorted(_KEYS))})",
            )
    strategy = r.string(t, "strategy", "schedule")
    if strategy not in DRAW_STRATEGIES:
        raise r.error(
            f"{t}.strategy", f"expected one of {', '.join(DRAW_STRATEGIES)}", strategy
        )
    band = r.number(t, "band_m", None, gt=0.0)
    if strategy == "band" and band is None:
        raise r.error(f"{t}.band_m", 'missing (required with strategy = "band")')
    if strategy != "band" and band is not None:
        raise r.error(
            f"{t}.band_m", f'only used with strategy = "band" (got {strategy!r})', band
        )
    th = r.get(t, "volume_ratio_thresholds", None)
    if th is not None:
        ok = (
            isinstance(th, list)
            and th
            and all(isinstance(v, int | float) and not isinstance(v, bool) for v in th)
            and all(math.isfinite(v) and v > 0 for v in th)
            and all(b > a for a, b in zip(th, th[1:], strict=False))
        )
        if not ok:
            raise r.error(
                f"{t}.volume_ratio_thresholds", "expected increasing numbers > 0", th
            )
        th = tuple(float(v) for v in th)
    vol = r.number(t, "drawbell_volume_m3", None, gt=0.0)
    if th is not None and vol is None:
        raise r.error(
            f"{t}.volume_ratio_thresholds", "needs draw_control.drawbell_volume_m3"
        )
    return DrawControlSpec(
        strategy=strategy,
        hod_limit_m=_hod_limits(r, t),
        max_rate_t=r.number(t, "max_rate_t", None, gt=0.0),
        band_m=band,
        neighbour_radius_m=r.number(t, "neighbour_radius_m", None, gt=0.0),
        opening_width_m=r.number(t, "opening_width_m", None, gt=0.0),
        drawbell_volume_m3=vol,
        volume_ratio_thresholds=th,
        isolated_ui=r.number(t, "isolated_ui", 1.0, gt=0.0),
        swell_factor=_swell(r, t),
    )


def _hod_limits(r: _Reader, t: str):
    v = r.get(t, "hod_limit_m", None)
    if not isinstance(v, dict):
        return r.number(t, "hod_limit_m", None, gt=0.0)
    if not v:
        raise r.error(f"{t}.hod_limit_m", "expected a number or drawpoint = m", v)
    out = {}
    for name, lim in v.items():
        f = f"{t}.hod_limit_m.{name}"
        if isinstance(lim, bool) or not isinstance(lim, int | float):
            raise r.error(f, "expected a number (m)", lim)
        if not (math.isfinite(lim) and lim > 0):
            raise r.error(f, "expected a number > 0 (m)", lim)
        out[str(name)] = float(lim)
    return out


def _swell(r: _Reader, t: str) -> float:
    sf = r.number(t, "swell_factor", 1.12)
    if not 1.08 <= sf <= 1.16:
        raise r.error(
            f"{t}.swell_factor",
            "expected a swell factor in [1.08, 1.16] (thesis Eq. 2.5: coarse 1.08, "
            "medium 1.12, fine 1.16)",
            sf,
        )
    return sf
