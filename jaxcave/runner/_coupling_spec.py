"""The ``[coupling]`` table: stress during draw and fragmentation during flow.

Parsed field by field when the scenario is loaded (:func:`parse_coupling`, one-line
:class:`ScenarioError` naming the file, field, value and what was expected); the
models are built from it once the block model is read (:mod:`._coupling`).
Format and units: ``docs/cli.md``.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from ._reader import _Reader

__all__ = [
    "CouplingSpec",
    "StressSpec",
    "FragmentationSpec",
    "PSDSpec",
    "parse_coupling",
    "coupling_parameters",
    "coupling_note",
]

# Paper 4 Table 5 / section 2.2 values; the E_min(h) knots are the physical model's
# scaled to mine heights in jaxcave.scenarios.mine_coupling (a reconstruction: the
# thesis gives E_min(h) only as a figure).
_STRESS_DEFAULTS = dict(E=0.9895, mu_s=4.0, sigma_s=3.0, R=0.29)
_E_MIN_DEFAULT = ((0.0, 100.0, 250.0, 500.0), (0.95, 0.9, 0.85, 0.8))
_BCCM_TYPES = ("A", "B", "C", "D")
_BCCM_MODELS = ("normalized", "non_normalized")
UCS_ATTRIBUTE = "ucs_MPa"  # attribute name used when UCS is one number

_KEYS = {
    "coupling": frozenset({"stress", "fragmentation", "period_days"}),
    "coupling.stress": frozenset(
        {
            "E",
            "mu_s",
            "sigma_s",
            "R",
            "E_min_height_m",
            "E_min",
            "window",
            "interval",
        }
    ),
    "coupling.fragmentation": frozenset(
        {
            "alpha",
            "beta",
            "d50_floor_m",
            "ucs",
            "bccm",
            "bccm_model",
            "time_scale",
            "sieves",
            "psd",
        }
    ),
    "psd": frozenset({"d10", "d50", "cu"}),
}


@dataclasses.dataclass(frozen=True)
class StressSpec:
    """``[coupling.stress]`` (Paper 4 Eqs. 1-4, 7 and section 2.2).

    Attributes:
        E: buoyancy of stagnant cells in [0, 1].
        mu_s, sigma_s: the distance exponent s ~ N(mu_s, sigma_s).
        R: relaxation on weights aimed at moving cells, in [0, 1].
        E_min_height_m, E_min: knots of E_min(h), h the movement-zone height in m.
        window: parcels displaced in the last ``window`` periods are moving.
        interval: recompute stress every ``interval`` periods.
    """

    E: float
    mu_s: float
    sigma_s: float
    R: float
    E_min_height_m: tuple[float, ...]
    E_min: tuple[float, ...]
    window: int
    interval: int


@dataclasses.dataclass(frozen=True)
class PSDSpec:
    """Initial PSD of one material: d10, d50 in m and Cu = d60/d10, each a number
    or a block-model column name (``cu`` may be None: Rosin-Rammler)."""

    d10: float | str
    d50: float | str
    cu: float | str | None


@dataclasses.dataclass(frozen=True)
class FragmentationSpec:
    """``[coupling.fragmentation]`` (thesis General conclusions; Paper 1 Eqs. 1-4).

    Attributes:
        alpha: d50 lost per m travelled at sigma_v = UCS, m/m.
        beta: stress exponent of R50 = alpha (sigma_v / UCS)^beta.
        d50_floor_m: smallest d50 the reduction reaches, m.
        ucs: UCS in MPa (one number) or the block-model column holding it in MPa.
        bccm, bccm_model: BCCM preset (Paper 1 Table 3 rock type, model).
        time_scale: factor on the accumulated stress-time of the BCCM report.
        sieves: number of sieves of the report's geometric sqrt(2) series.
        psd: initial PSD per material label.
    """

    alpha: float
    beta: float
    d50_floor_m: float
    ucs: float | str
    bccm: str
    bccm_model: str
    time_scale: float
    sieves: int
    psd: dict[str, PSDSpec]


@dataclasses.dataclass(frozen=True)
class CouplingSpec:
    """A validated ``[coupling]`` table (``None`` parts are switched off)."""

    stress: StressSpec | None
    fragmentation: FragmentationSpec | None
    period_days: float | None


def _check_keys(r: _Reader, table: str, data: dict, allowed: frozenset, label=None):
    for key in data:
        if key not in allowed:
            raise r.error(
                f"{label or table}.{key}",
                f"unknown key (expected one of {', '.join(sorted(allowed))})",
            )


def _numbers(r: _Reader, field: str, v, lo=None, hi=None) -> tuple[float, ...]:
    if (
        not isinstance(v, list)
        or not v
        or not all(isinstance(x, int | float) and not isinstance(x, bool) for x in v)
        or not all(math.isfinite(x) for x in v)
    ):
        raise r.error(field, "expected a non-empty list of finite numbers", v)
    if (lo is not None and min(v) < lo) or (hi is not None and max(v) > hi):
        raise r.error(field, f"expected numbers in {lo}..{hi if hi else 'inf'}", v)
    return tuple(float(x) for x in v)


def _number_or_column(r: _Reader, table: str, key: str, default=dataclasses.MISSING):
    v = r.get(table, key, default)
    if v is None or isinstance(v, str):
        return r.string(table, key, default)
    return r.number(table, key, default, gt=0.0)


def _stress(r: _Reader, raw) -> StressSpec | None:
    if isinstance(raw, bool):
        raw = {} if raw else None
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise r.error(
            "coupling.stress", "expected a table ([coupling.stress]) or true/false", raw
        )
    t = "coupling.stress"
    _check_keys(r, t, raw, _KEYS[t])
    s = _Reader(r.path, {t: raw})
    d = _STRESS_DEFAULTS

    def unit(key):
        v = s.number(t, key, d[key], lo=0.0)
        if v > 1.0:
            raise s.error(f"{t}.{key}", "expected a number in 0..1", v)
        return v

    h = _numbers(s, f"{t}.E_min_height_m", raw.get("E_min_height_m", list(
        _E_MIN_DEFAULT[0])), lo=0.0)  # fmt: skip
    e = _numbers(s, f"{t}.E_min", raw.get("E_min", list(_E_MIN_DEFAULT[1])), 0.0, 1.0)
    if len(h) != len(e):
        raise s.error(
            f"{t}.E_min",
            f"{len(e)} values for {len(h)} heights in E_min_height_m; expected one "
            "value per height",
            list(e),
        )
    if any(b <= a for a, b in zip(h, h[1:], strict=False)):
        raise s.error(f"{t}.E_min_height_m", "expected increasing heights", list(h))
    return StressSpec(
        E=unit("E"),
        mu_s=s.number(t, "mu_s", d["mu_s"]),
        sigma_s=s.number(t, "sigma_s", d["sigma_s"], lo=0.0),
        R=unit("R"),
        E_min_height_m=h,
        E_min=e,
        window=s.integer(t, "window", 1, lo=1, hi=10_000),
        interval=s.integer(t, "interval", 1, lo=1, hi=10_000),
    )


def _fragmentation(r: _Reader, raw) -> FragmentationSpec | None:
    t = "coupling.fragmentation"
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise r.error(t, "expected a table ([coupling.fragmentation])", raw)
    _check_keys(r, t, raw, _KEYS[t])
    f = _Reader(r.path, {t: raw})
    bccm = f.string(t, "bccm", "A")
    if bccm not in _BCCM_TYPES:
        raise f.error(
            f"{t}.bccm",
            f"expected a rock type of Paper 1: {', '.join(_BCCM_TYPES)}",
            bccm,
        )
    model = f.string(t, "bccm_model", "normalized")
    if model not in _BCCM_MODELS:
        raise f.error(f"{t}.bccm_model", f"expected one of {', '.join(_BCCM_MODELS)}",
                      model)  # fmt: skip
    psd_raw = f.get(t, "psd")
    if not isinstance(psd_raw, dict) or not psd_raw:
        raise f.error(
            f"{t}.psd",
            "expected one table per material ([coupling.fragmentation.psd.NAME] "
            "with d10, d50 and optional cu)",
            psd_raw,
        )
    psd = {}
    for name, spec in psd_raw.items():
        pt = f"{t}.psd.{name}"
        if not isinstance(spec, dict):
            raise f.error(pt, "expected a table with d10, d50 and optional cu", spec)
        _check_keys(f, pt, spec, _KEYS["psd"])
        p = _Reader(r.path, {pt: spec})
        d10 = _number_or_column(p, pt, "d10")
        d50 = _number_or_column(p, pt, "d50")
        cu = _number_or_column(p, pt, "cu", None)
        if isinstance(d10, float) and isinstance(d50, float) and not d10 < d50:
            raise p.error(f"{pt}.d10", f"expected d10 < d50 = {d50:g} m", d10)
        if isinstance(cu, float) and isinstance(d10, float) and isinstance(d50, float):
            if not cu * d10 > d50:
                raise p.error(
                    f"{pt}.cu", f"gives d60 = Cu d10 <= d50 = {d50:g} m; expected "
                    "Cu > d50/d10", cu)  # fmt: skip
        psd[str(name)] = PSDSpec(d10, d50, cu)
    return FragmentationSpec(
        alpha=f.number(t, "alpha", lo=0.0),
        beta=f.number(t, "beta", lo=0.0),
        d50_floor_m=f.number(t, "d50_floor_m", 0.05, gt=0.0),
        ucs=_number_or_column(f, t, "ucs"),
        bccm=bccm,
        bccm_model=model,
        time_scale=f.number(t, "time_scale", 1.0, lo=0.0),
        sieves=f.integer(t, "sieves", 16, lo=4, hi=64),
        psd=psd,
    )


def parse_coupling(path: Path, raw: Any) -> CouplingSpec | None:
    """Validate a ``[coupling]`` table (``None``: no coupling).

    ``stress = true`` is short for ``[coupling.stress]`` with every default;
    ``stress = false`` or no ``stress`` switches stress off. Raises
    :class:`ScenarioError` (one line) for an unknown key or a bad value.
    """
    if raw is None:
        return None
    r = _Reader(path, {"coupling": raw})
    _check_keys(r, "coupling", raw, _KEYS["coupling"])
    return CouplingSpec(
        stress=_stress(r, raw.get("stress")),
        fragmentation=_fragmentation(r, raw.get("fragmentation")),
        period_days=r.number("coupling", "period_days", None, gt=0.0),
    )


def coupling_parameters(spec: CouplingSpec, psd_values: dict | None = None) -> dict:
    """The resolved coupling parameters as JSON-ready data (for ``summary.json``)."""
    out = dataclasses.asdict(spec)
    if spec.fragmentation is not None and psd_values is not None:
        out["fragmentation"]["psd_values_m"] = psd_values
    return out


def coupling_note(scenario=None) -> str:
    """What a scenario's ``[coupling]`` table does: the run is driven by
    ``jaxcave.coupled.simulate_coupled`` with the parts it switches on."""
    parts = []
    spec = None if scenario is None else scenario.coupled
    if spec is not None:
        if spec.stress is not None:
            parts.append("CA stress during draw")
        if spec.fragmentation is not None:
            parts.append("fragmentation during flow with the BCCM size report")
        what = " and ".join(parts) or "no stress or fragmentation (flow only)"
    else:
        what = "stress and fragmentation as configured"
    return f"[coupling] coupled run (jaxcave.coupled.simulate_coupled): {what}"
