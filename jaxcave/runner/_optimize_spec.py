"""The ``[optimize]`` table: the objective and settings of ``jaxcave optimize``.

Parsed field by field when the scenario is loaded (:func:`parse_optimize`,
one-line :class:`ScenarioError`); used by :mod:`._optimize`. Without the table
``jaxcave optimize`` maximises the tonnes of metal of every reported grade
(price 1 per tonne of metal, no discount, no penalty). Format: ``docs/planning.md``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from ._reader import _Reader

__all__ = ["OptimizeSpec", "parse_optimize"]

_KEYS = frozenset(
    {
        "prices",
        "grade_unit",
        "discount_rate",
        "dilution_penalty",
        "steps",
        "replicates",
        "learning_rate_t",
    }
)


@dataclasses.dataclass(frozen=True)
class OptimizeSpec:
    """The ``[optimize]`` table.

    Attributes:
        prices: ``(grade column, value per tonne of metal)`` pairs; None: every
            reported grade at 1 (the objective is then tonnes of metal).
        grade_unit: tonnes of metal per tonne of rock per unit of grade (0.01:
            grades in %).
        discount_rate: per period, >= 0 (period p's value is divided by
            ``(1 + rate)^p``).
        dilution_penalty: cost per tonne of diluent drawn, >= 0.
        steps: projected gradient steps.
        replicates: ensemble size of each step's gradient estimate (>= 2).
        learning_rate_t: adam's step size in tonnes; None: a tenth of the
            lightest granular cell.
    """

    prices: tuple[tuple[str, float], ...] | None = None
    grade_unit: float = 0.01
    discount_rate: float = 0.0
    dilution_penalty: float = 0.0
    steps: int = 30
    replicates: int = 48
    learning_rate_t: float | None = None

    def as_dict(self) -> dict:
        """JSON-ready (the report's ``optimize`` entry)."""
        d = dataclasses.asdict(self)
        d["prices"] = None if self.prices is None else dict(self.prices)
        return d


def parse_optimize(path: Path, raw: Any) -> OptimizeSpec | None:
    """Validate an ``[optimize]`` table (``None``: absent). Raises
    :class:`ScenarioError` (one line) for an unknown key or a bad value."""
    if raw is None:
        return None
    t = "optimize"
    r = _Reader(path, {t: raw})
    if not isinstance(raw, dict):
        raise r.error(t, "expected a table ([optimize])", raw)
    for key in raw:
        if key not in _KEYS:
            raise r.error(
                f"{t}.{key}",
                f"unknown key (expected one of {', '.join(sorted(_KEYS))})",
            )
    prices = raw.get("prices")
    if prices is not None:
        if not isinstance(prices, dict) or not prices:
            raise r.error(
                f"{t}.prices",
                "expected a table of grade column = value per tonne of metal "
                "({CU_PCT = 9000.0})",
                prices,
            )
        out = []
        for g, v in prices.items():
            f = f"{t}.prices.{g}"
            if isinstance(v, bool) or not isinstance(v, int | float):
                raise r.error(f, "expected a number (value per tonne of metal)", v)
            if not (math.isfinite(v) and v >= 0):
                raise r.error(f, "expected a finite number >= 0", v)
            out.append((str(g), float(v)))
        prices = tuple(out)
    return OptimizeSpec(
        prices=prices,
        grade_unit=r.number(t, "grade_unit", 0.01, gt=0.0),
        discount_rate=r.number(t, "discount_rate", 0.0, lo=0.0),
        dilution_penalty=r.number(t, "dilution_penalty", 0.0, lo=0.0),
        steps=r.integer(t, "steps", 30, lo=1, hi=100_000),
        replicates=r.integer(t, "replicates", 48, lo=2, hi=100_000),
        learning_rate_t=r.number(t, "learning_rate_t", None, gt=0.0),
    )
