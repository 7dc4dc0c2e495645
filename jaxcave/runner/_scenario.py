"""Scenario files: a TOML file naming the inputs, parameters and outputs of a run.

Read with the standard library (``tomllib``) and checked field by field before any
input file is opened, so a mistake is reported as one line naming the file, the
field and the value (:class:`ScenarioError`). Relative paths are relative to the
scenario file. Format: ``docs/cli.md``.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

__all__ = [
    "Scenario",
    "ScenarioError",
    "DrawControlSpec",
    "load_scenario",
    "bundled_scenario_path",
]


class ScenarioError(ValueError):
    """A scenario file (or an input it names) is wrong.

    The message is one line, ``FILE: field 'F': value V: what is wrong``, the same
    shape as :class:`jaxcave.io.InputError` so the CLI prints either as it is.

    Attributes:
        path: the scenario (or input) file.
        field: the dotted field name (``flow.n``), or None.
        value: the offending value, or None.
        problem: what is wrong and what was expected.
    """

    def __init__(self, path, problem: str, *, field: str | None = None, value=None):
        self.path = str(path)
        self.field = field
        self.value = value
        self.problem = problem
        parts = [self.path]
        if field is not None:
            parts.append(f"field {field!r}")
        if value is not None:
            shown = repr(value)
            parts.append(f"value {shown if len(shown) <= 60 else shown[:57] + '...'}")
        super().__init__(" ".join((": ".join(parts) + ": " + problem).split()))


@dataclasses.dataclass(frozen=True)
class Scenario:
    """A validated scenario (paths absolute, every default filled in).

    Attributes:
        path: the scenario file.
        name: a label for reports.
        block_model, drawpoints, schedule: input CSVs (``jaxcave.io`` formats).
        cave_surface: optional cave-back surface CSV (default: everything caved).
        material_column: block-model column of material codes (text or integers).
        d50_column: block-model column of the mean fragment size d50 in m, or None
            when ``d50_m`` gives one value for every block.
        d50_m: the uniform d50 in m when ``d50_column`` is None.
        density_kg_m3: uniform density when the block model has no density column.
        grades: attribute columns reported as tonnage-weighted grades; None means
            every numeric column not used otherwise.
        diluent: material labels (as written in the material column) counted as
            dilution.
        n, m, threshold: flow parameters (Paper 5, Eqs. 2-4).
        replicates, seed: ensemble size and the integer seed of ``jax.random.key``.
        percentiles: ensemble percentiles reported when replicates > 1.
        figures, fields: write the PNG figures / VTK fields.
        coupling: the ``[coupling]`` table as written, or None.
        coupled: the validated ``[coupling]`` table
            (:class:`jaxcave.runner.CouplingSpec`), or None: flow only.
        footprint_m: ``[drawpoints] footprint_m``: the (wx, wy) rectangle, m,
            each drawpoint draws from; None: the cell containing it.
        drawbells: ``[drawpoints] drawbells``: drawpoints sharing a drawbell id
            share the bell's footprint (split by nearest drawpoint).
        cave_dxf: optional cave-shape DXF (exclusive with ``cave_surface``).
        cave_dxf_layers: the DXF layers to read (None: all).
        draw_control: the validated ``[draw_control]`` table
            (:class:`DrawControlSpec`), or None: the schedule is drawn as written.
        absent_above, absent_below: what the absent blocks of a sparse block
            model become above / below the highest block of their plan column:
            ``"air"``, ``"rock"`` or a material label (default air / rock).
        missing_values: numbers meaning "no value" in block-model attribute
            columns (default -99, -999; empty cells and NaN always are).
        bearing_deg: bearing of the block model's y axis (deg clockwise from
            north; 0: axes along Easting and Northing).
        backend: the flow kernel: ``"jax"`` (reference), ``"native"`` (compiled
            CPU kernel) or ``"auto"`` (:func:`jaxcave.flow.simulate`).
        column_width_m: ``[dilution] column_width_m``: width (m) of the draw
            column of a one-cell drawpoint for HOD and dilution entry, rounded to
            an odd number of cells; None: from the drawpoint spacing.
    """

    path: Path
    name: str
    block_model: Path
    drawpoints: Path
    schedule: Path
    cave_surface: Path | None
    material_column: str
    d50_column: str | None
    d50_m: float | None
    density_kg_m3: float | None
    grades: tuple[str, ...] | None
    diluent: tuple[str, ...]
    n: float
    m: float
    threshold: int
    replicates: int
    seed: int
    percentiles: tuple[float, ...]
    figures: bool
    fields: bool
    coupling: Mapping[str, Any] | None
    coupled: Any = None
    footprint_m: tuple[float, float] | None = None
    drawbells: bool = False
    cave_dxf: Path | None = None
    cave_dxf_layers: tuple[str, ...] | None = None
    draw_control: DrawControlSpec | None = None
    absent_above: str = "air"
    absent_below: str = "rock"
    missing_values: tuple[float, ...] = (-99.0, -999.0)
    bearing_deg: float = 0.0
    backend: str = "jax"
    column_width_m: float | None = None
    cave: Any = None  # [cave]: jaxcave.runner._cave.CaveScenario, or None

    def input_files(self) -> dict[str, Path]:
        """The files the run reads, by role (the scenario file included)."""
        files = {
            "scenario": self.path,
            "block_model": self.block_model,
            "drawpoints": self.drawpoints,
            "schedule": self.schedule,
        }
        if self.cave_surface is not None:
            files["cave_surface"] = self.cave_surface
        if self.cave_dxf is not None:
            files["cave_dxf"] = self.cave_dxf
        if self.cave is not None:
            files.update(self.cave.files())
        return files


# table -> allowed keys; a key not listed is a typo until proven otherwise
_SCHEMA: dict[str, frozenset[str]] = {
    "scenario": frozenset({"name", "description"}),
    "inputs": frozenset(
        {
            "block_model",
            "drawpoints",
            "schedule",
            "cave_surface",
            "cave_dxf",
            "cave_dxf_layers",
        }
    ),
    "drawpoints": frozenset({"footprint_m", "drawbells"}),
    "block_model": frozenset(
        {"material", "d50", "density_kg_m3", "grades"}
        # sparse models (jaxcave.runner._sparse)
        | {"absent_above", "absent_below", "missing_values", "bearing_deg"}
    ),
    "flow": frozenset({"n", "m", "threshold", "backend"}),
    "dilution": frozenset({"diluent", "column_width_m"}),
    "run": frozenset({"replicates", "seed", "percentiles"}),
    "outputs": frozenset({"figures", "fields"}),
    "coupling": frozenset(),  # nested tables: checked by _coupling.parse_coupling
    "draw_control": frozenset(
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
    ),
    "cave": frozenset(),  # checked by _cave.parse_cave
}
_REQUIRED = ("inputs", "block_model", "flow", "dilution")


class _Reader:
    def __init__(self, path: Path, data: dict):
        self.path, self.data = path, data

    def error(self, field, problem, value=None):
        return ScenarioError(self.path, problem, field=field, value=value)

    def get(self, table, key, default=dataclasses.MISSING):
        t = self.data.get(table, {})
        if key in t:
            return t[key]
        if default is dataclasses.MISSING:
            raise self.error(f"{table}.{key}", "missing (required)")
        return default

    def number(self, table, key, default=dataclasses.MISSING, *, lo=None, gt=None):
        v = self.get(table, key, default)
        if v is None:
            return None
        f = f"{table}.{key}"
        if isinstance(v, bool) or not isinstance(v, int | float):
            raise self.error(f, "expected a number", v)
        if not math.isfinite(v):
            raise self.error(f, "expected a finite number", v)
        if lo is not None and v < lo:
            raise self.error(f, f"expected a number >= {lo}", v)
        if gt is not None and not v > gt:
            raise self.error(f, f"expected a number > {gt}", v)
        return float(v)

    def integer(self, table, key, default=dataclasses.MISSING, *, lo=None, hi=None):
        v = self.get(table, key, default)
        f = f"{table}.{key}"
        if isinstance(v, bool) or not isinstance(v, int):
            raise self.error(f, "expected an integer", v)
        if (lo is not None and v < lo) or (hi is not None and v > hi):
            raise self.error(f, f"expected an integer in {lo}..{hi or 'inf'}", v)
        return v

    def string(self, table, key, default=dataclasses.MISSING):
        v = self.get(table, key, default)
        if v is not None and (not isinstance(v, str) or not v.strip()):
            raise self.error(f"{table}.{key}", "expected a non-empty string", v)
        return v

    def boolean(self, table, key, default):
        v = self.get(table, key, default)
        if not isinstance(v, bool):
            raise self.error(f"{table}.{key}", "expected true or false", v)
        return v

    def strings(self, table, key, default=dataclasses.MISSING):
        v = self.get(table, key, default)
        if v is None:
            return None
        if isinstance(v, str):
            v = [v]
        if not isinstance(v, list) or not all(
            isinstance(s, str | int) and not isinstance(s, bool) for s in v
        ):
            raise self.error(f"{table}.{key}", "expected a list of names", v)
        return tuple(str(s) for s in v)

    def file(self, table, key, required=True):
        v = self.string(table, key, dataclasses.MISSING if required else None)
        if v is None:
            return None
        p = Path(v).expanduser()
        p = p if p.is_absolute() else self.path.parent / p
        if not p.is_file():
            what = "a directory, expected a file" if p.is_dir() else "file not found"
            raise self.error(f"{table}.{key}", f"{what} ({p})", v)
        return p.resolve()


def load_scenario(path: str | Path) -> Scenario:
    """Read and validate a scenario TOML file.

    Args:
        path: the ``.toml`` file.

    Returns:
        A :class:`Scenario`. Raises :class:`ScenarioError` (a ``ValueError``) for an
        unreadable file, a TOML syntax error, an unknown table or key, a missing
        required key, a value of the wrong type or range, or an input path that
        does not name a file. The input files themselves are checked when they are
        read (:func:`jaxcave.runner.build_inputs`).
    """
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8-sig")  # a BOM, as in the CSVs
    except OSError as e:
        raise ScenarioError(
            path, f"cannot read the scenario file ({e.strerror})"
        ) from None
    except UnicodeDecodeError:
        raise ScenarioError(path, "the scenario file is not UTF-8 text") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise ScenarioError(path, f"TOML syntax error: {e}") from None
    path = path.resolve()
    r = _Reader(path, data)
    for table, value in data.items():
        if table not in _SCHEMA:
            raise r.error(
                table, f"unknown table (expected one of {', '.join(_SCHEMA)})"
            )
        if not isinstance(value, dict):
            raise r.error(table, "expected a table ([name])", value)
        if table in ("coupling", "cave"):
            continue
        for key in value:
            if key not in _SCHEMA[table]:
                known = ", ".join(sorted(_SCHEMA[table]))
                raise r.error(
                    f"{table}.{key}", f"unknown key (expected one of {known})"
                )
    for table in _REQUIRED:
        if table not in data:
            raise r.error(table, "missing table (required)")

    d50 = r.get("block_model", "d50")
    if isinstance(d50, str):
        d50_column, d50_m = r.string("block_model", "d50"), None
    else:
        d50_column, d50_m = None, r.number("block_model", "d50", gt=0.0)
    diluent = r.strings("dilution", "diluent")
    if not diluent:
        raise r.error("dilution.diluent", "expected at least one material", [])
    qs = r.get("run", "percentiles", [10.0, 50.0, 90.0])
    if (
        not isinstance(qs, list)
        or not qs
        or not all(isinstance(q, int | float) and not isinstance(q, bool) for q in qs)
        or not all(0 <= q <= 100 for q in qs)
    ):
        raise r.error("run.percentiles", "expected a list of numbers in 0..100", qs)
    percentiles = tuple(float(q) for q in qs)
    from ._coupling import parse_coupling

    coupled = parse_coupling(path, data.get("coupling"))
    from ._cave import parse_cave

    cave = parse_cave(path, data.get("cave"))
    if cave is not None and coupled is not None:
        raise r.error("cave", "a [cave] table cannot be combined with [coupling] yet")
    fp = r.get("drawpoints", "footprint_m", None)
    if fp is not None:
        if (
            not isinstance(fp, list)
            or len(fp) != 2
            or not all(
                isinstance(v, int | float) and not isinstance(v, bool) for v in fp
            )
            or not all(math.isfinite(v) and v >= 0 for v in fp)
        ):
            raise r.error(
                "drawpoints.footprint_m",
                "expected [wx, wy]: two numbers >= 0 (m, Easting and Northing)",
                fp,
            )
        fp = (float(fp[0]), float(fp[1]))
    cave_surface = r.file("inputs", "cave_surface", required=False)
    cave_dxf = r.file("inputs", "cave_dxf", required=False)
    if cave_surface is not None and cave_dxf is not None:
        raise r.error(
            "inputs.cave_dxf",
            "give either inputs.cave_surface or inputs.cave_dxf, not both",
            r.get("inputs", "cave_dxf"),
        )
    layers = r.strings("inputs", "cave_dxf_layers", None)
    if layers is not None:
        if cave_dxf is None:
            raise r.error(
                "inputs.cave_dxf_layers", "needs inputs.cave_dxf", list(layers)
            )
        if not layers:
            raise r.error(
                "inputs.cave_dxf_layers", "expected at least one layer name", []
            )
    sparse = _sparse_keys(r)
    backend = r.string("flow", "backend", "jax")
    if backend not in _BACKENDS:
        raise r.error(
            "flow.backend", f"expected one of {', '.join(_BACKENDS)}", backend
        )
    return Scenario(
        path=path,
        name=r.string("scenario", "name", path.stem),
        block_model=r.file("inputs", "block_model"),
        drawpoints=r.file("inputs", "drawpoints"),
        schedule=r.file("inputs", "schedule"),
        cave_surface=cave_surface,
        material_column=r.string("block_model", "material"),
        d50_column=d50_column,
        d50_m=d50_m,
        density_kg_m3=r.number("block_model", "density_kg_m3", None, gt=0.0),
        grades=r.strings("block_model", "grades", None),
        diluent=diluent,
        n=r.number("flow", "n", lo=0.0),
        m=r.number("flow", "m", 0.0, lo=0.0),
        threshold=r.integer("flow", "threshold", 1, lo=1, hi=18),
        replicates=r.integer("run", "replicates", 1, lo=1, hi=100_000),
        seed=r.integer("run", "seed", 0, lo=0, hi=2**63 - 1),
        percentiles=percentiles,
        figures=r.boolean("outputs", "figures", True),
        fields=r.boolean("outputs", "fields", True),
        coupling=data.get("coupling"),
        coupled=coupled,
        footprint_m=fp,
        drawbells=r.boolean("drawpoints", "drawbells", False),
        cave_dxf=cave_dxf,
        cave_dxf_layers=layers,
        draw_control=_draw_control(r) if "draw_control" in data else None,
        backend=backend,
        column_width_m=r.number("dilution", "column_width_m", None, gt=0.0),
        **sparse,
        cave=cave,
    )


# --- [draw_control] ------------------------------------------------------------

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


def _draw_control(r: _Reader) -> DrawControlSpec:
    t = "draw_control"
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


_BACKENDS = ("jax", "native", "auto")  # jaxcave.flow.simulate(backend=)


def _sparse_keys(r: _Reader) -> dict:
    """``[block_model]`` keys of sparse and turned block models."""
    out = {}
    for key, default in (("absent_above", "air"), ("absent_below", "rock")):
        v = r.get("block_model", key, default)
        if isinstance(v, bool) or not isinstance(v, str | int) or not str(v).strip():
            raise r.error(
                f"block_model.{key}",
                "expected 'air', 'rock' or a material label (text or integer id)",
                v,
            )
        out[key] = str(v).strip()
    mv = r.get("block_model", "missing_values", [-99, -999])
    if not isinstance(mv, list) or not all(
        isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)
        for v in mv
    ):
        raise r.error(
            "block_model.missing_values",
            "expected a list of finite numbers (e.g. [-99, -999]; [] for none)",
            mv,
        )
    out["missing_values"] = tuple(float(v) for v in mv)
    out["bearing_deg"] = r.number("block_model", "bearing_deg", 0.0)
    return out


def bundled_scenario_path(name: str = "demo") -> Path:
    """A bundled example scenario: ``jaxcave/runner/bundled/NAME.toml`` (``"demo"``:
    flow only; ``"demo_coupled"``: the same inputs with stress and fragmentation)."""
    return Path(__file__).parent / "bundled" / f"{name}.toml"
