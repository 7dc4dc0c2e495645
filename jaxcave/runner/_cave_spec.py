"""The ``[cave]`` table: a cave that grows between periods.

Parsed field by field when the scenario is loaded (:func:`parse_cave`, one-line
:class:`ScenarioError`); the shapes are read when the inputs are built
(:mod:`._cave`), the cave run is :func:`jaxcave.runner._simulate.
simulate_cave_scenario` and its outputs are written by :mod:`._cave_report`.
Format: ``docs/cave.md``, ``docs/cli.md``.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

from ._errors import ScenarioError
from ._reader import _Reader

__all__ = ["CaveScenario", "parse_cave"]

_KEYS = frozenset(
    {
        "shapes",
        "surfaces",
        "dxf_layers",
        "missing_uncaved",
        "swell",
        "repose_deg",
        "rill_radius",
        "propagation_limit_m",
        "propagation_rate_m",
        "air_gap_warning_m",
    }
)


@dataclasses.dataclass(frozen=True)
class CaveScenario:
    """The validated ``[cave]`` table (paths absolute).

    Attributes:
        shapes: one cave-shape file per period from the first (surface CSV or DXF),
            or None.
        surfaces: one CSV of cave-back surfaces with a period column, or None.
        dxf_layers: layers of the DXF shapes (None: all).
        missing_uncaved: plan cells a surface leaves out are not caved (default:
            an error).
        swell, repose_deg, rill_radius, propagation_limit_m, propagation_rate_m:
            :class:`jaxcave.flow.CaveSpec`.
        air_gap_warning_m: air gap above which the report warns (air blast risk).
    """

    shapes: tuple[Path, ...] | None
    surfaces: Path | None
    dxf_layers: tuple[str, ...] | None
    missing_uncaved: bool
    swell: float
    repose_deg: float | None
    rill_radius: int
    propagation_limit_m: float | None
    propagation_rate_m: float | None
    air_gap_warning_m: float

    def files(self) -> dict[str, Path]:
        out = {}
        for i, p in enumerate(self.shapes or ()):
            out[f"cave_shape_{i + 1}"] = p
        if self.surfaces is not None:
            out["cave_surfaces"] = self.surfaces
        return out


def parse_cave(path: Path, raw: Any) -> CaveScenario | None:
    """Validate a ``[cave]`` table (None: the cave is the static mask). Raises
    :class:`ScenarioError` (one line) for an unknown key or a bad value."""
    if raw is None:
        return None
    if not isinstance(raw, dict):
        raise ScenarioError(path, "expected a table ([cave])", field="cave", value=raw)
    r = _Reader(path, {"cave": raw})
    for key in raw:
        if key not in _KEYS:
            raise r.error(
                f"cave.{key}",
                f"unknown key (expected one of {', '.join(sorted(_KEYS))})",
            )
    shapes = raw.get("shapes")
    if shapes is not None:
        if isinstance(shapes, str):
            shapes = [shapes]
        if not isinstance(shapes, list) or not shapes:
            raise r.error("cave.shapes", "expected a list of file names", shapes)
        files = []
        for i, s in enumerate(shapes):
            if not isinstance(s, str) or not s.strip():
                raise r.error("cave.shapes", f"entry {i + 1}: expected a file name", s)
            files.append(r.resolve("cave.shapes", s))
        shapes = tuple(files)
    surfaces = r.file("cave", "surfaces", required=False)
    if shapes is not None and surfaces is not None:
        raise r.error(
            "cave.surfaces", "give either cave.shapes or cave.surfaces, not both"
        )
    layers = r.strings("cave", "dxf_layers", None)
    if layers is not None and not any(
        p.suffix.lower() == ".dxf" for p in (shapes or ())
    ):
        raise r.error("cave.dxf_layers", "needs DXF files in cave.shapes", list(layers))
    swell = r.number("cave", "swell", 1.12)
    if swell < 1:
        raise r.error(
            "cave.swell", "expected a factor >= 1 (broken over in-situ volume)", swell
        )
    repose = r.number("cave", "repose_deg", None)
    if repose is not None and not 0 < repose < 90:
        raise r.error(
            "cave.repose_deg", "expected an angle in degrees in (0, 90)", repose
        )
    limit = r.number("cave", "propagation_limit_m", None, lo=0.0)
    rate = r.number("cave", "propagation_rate_m", None, gt=0.0)
    if (limit is None) != (rate is None):
        given = "propagation_limit_m" if limit is not None else "propagation_rate_m"
        other = "propagation_rate_m" if limit is not None else "propagation_limit_m"
        raise r.error(
            f"cave.{other}", f"needed with cave.{given} (the propagation rule)"
        )
    if shapes is None and surfaces is None and limit is None:
        raise r.error(
            "cave",
            "expected cave.shapes, cave.surfaces or the propagation rule "
            "(propagation_limit_m and propagation_rate_m)",
        )
    return CaveScenario(
        shapes=shapes,
        surfaces=surfaces,
        dxf_layers=layers,
        missing_uncaved=r.boolean("cave", "missing_uncaved", False),
        swell=swell,
        repose_deg=repose,
        rill_radius=r.integer("cave", "rill_radius", 4, lo=1, hi=64),
        propagation_limit_m=limit,
        propagation_rate_m=rate,
        air_gap_warning_m=r.number("cave", "air_gap_warning_m", 10.0, lo=0.0),
    )
