"""Scenario files: a TOML file naming the inputs, parameters and outputs of a run.

Read with the standard library (``tomllib``) and checked field by field before any
input file is opened, so a mistake is reported as one line naming the file, the
field and the value (:class:`ScenarioError`). Relative paths are relative to the
scenario file. Format: ``docs/cli.md``.
"""

from __future__ import annotations

import dataclasses
import hashlib
import math
import tomllib
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from ..flow._model import MAX_M, MAX_N
from ._cave_spec import CaveScenario, parse_cave
from ._coupling_spec import CouplingSpec, parse_coupling
from ._draw_control_spec import DrawControlSpec, parse_draw_control
from ._errors import ScenarioError
from ._optimize_spec import OptimizeSpec, parse_optimize
from ._reader import _Reader

__all__ = [
    "Scenario",
    "ScenarioError",
    "DrawControlSpec",
    "load_scenario",
    "bundled_scenario_path",
]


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
        order: ``[flow] order``, the processing order of the voids of a period
            (``"sequential"``, the default and the order of the calibrations, or
            ``"sweep"``; a model choice, :class:`jaxcave.flow.FlowParams`).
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
        tributary_radius_m: ``[drawpoints] tributary_radius_m``: the edge rule
            of the tributary areas (the draw columns of HOD and dilution entry,
            :mod:`jaxcave.runner._draw_column`), m; None: one median
            nearest-drawpoint spacing.
        cave: the validated ``[cave]`` table (:class:`CaveScenario`), or None:
            the cave is the static mask.
        decimal: ``[inputs] decimal``, the decimal separator of every input CSV:
            None (default: a point, and a comma in semicolon-separated files),
            ``"."`` or ``","`` (``docs/formats.md``).
        waste_grades: ``[dilution] waste_grades`` as ``(material, grade,
            value)``: the grade given to the cells of that material whose grade
            is missing (material None: every ``diluent`` material).
        cell_size_m: ``[block_model] cell_size_m``, the edge (m) of the cubic
            flow cells; blocks that do not fit them (non-cubic, sub-blocks across
            cells) are split into them by volume. None: the blocks' own size.
        optimize: the validated ``[optimize]`` table (:class:`OptimizeSpec`,
            read by ``jaxcave optimize`` only), or None.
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
    coupled: CouplingSpec | None = None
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
    tributary_radius_m: float | None = None
    cave: CaveScenario | None = None
    order: str = "sequential"
    decimal: str | None = None
    waste_grades: tuple[tuple[str | None, str, float], ...] = ()
    cell_size_m: float | None = None
    optimize: OptimizeSpec | None = None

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

    def input_sha256(self) -> dict[str, str]:
        """The SHA-256 of every file the run reads, by role (what ``summary.json``
        records and a checkpoint must match)."""
        return {
            role: hashlib.sha256(Path(p).read_bytes()).hexdigest()
            for role, p in self.input_files().items()
        }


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
            "decimal",
        }
    ),
    "drawpoints": frozenset({"footprint_m", "drawbells", "tributary_radius_m"}),
    "block_model": frozenset(
        {"material", "d50", "density_kg_m3", "grades"}
        # sparse models (jaxcave.runner._sparse)
        | {"absent_above", "absent_below", "missing_values", "bearing_deg"}
        # blocks that are not cubic: the flow cell (jaxcave.io, resampled)
        | {"cell_size_m"}
    ),
    "flow": frozenset({"n", "m", "threshold", "backend", "order"}),
    "dilution": frozenset({"diluent", "column_width_m", "waste_grades"}),
    "run": frozenset({"replicates", "seed", "percentiles"}),
    "outputs": frozenset({"figures", "fields"}),
    # the section tables are checked by their own parsers
    "coupling": frozenset(),  # _coupling_spec.parse_coupling
    "draw_control": frozenset(),  # _draw_control_spec.parse_draw_control
    "cave": frozenset(),  # _cave_spec.parse_cave
    "optimize": frozenset(),  # _optimize_spec.parse_optimize
}
_SECTIONS = ("coupling", "draw_control", "cave", "optimize")
_REQUIRED = ("inputs", "block_model", "flow", "dilution")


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
        if table in _SECTIONS:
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
    coupled = parse_coupling(path, data.get("coupling"))
    cave = parse_cave(path, data.get("cave"))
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
    if r.get("dilution", "column_width_m", None) is not None:
        raise r.error(
            "dilution.column_width_m",
            "no longer used: the draw column is each drawpoint's tributary area "
            "(docs/planning.md); [drawpoints] tributary_radius_m sets its edge rule",
            r.get("dilution", "column_width_m"),
        )
    sparse = _sparse_keys(r)
    decimal = r.get("inputs", "decimal", None)
    if decimal not in (None, ".", ","):
        raise r.error(
            "inputs.decimal",
            'expected "." or "," (the decimal separator of the input CSVs)',
            decimal,
        )
    backend = r.string("flow", "backend", "jax")
    if backend not in _BACKENDS:
        raise r.error(
            "flow.backend", f"expected one of {', '.join(_BACKENDS)}", backend
        )
    # the default is FlowParams' own: the order the calibrations were fitted in
    order = r.string("flow", "order", "sequential")
    if order not in _ORDERS:
        raise r.error(
            "flow.order",
            f"expected one of {', '.join(_ORDERS)} (the processing order of "
            "the voids, docs/flow.md)",
            order,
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
        n=r.number("flow", "n", lo=0.0, hi=MAX_N),
        m=r.number("flow", "m", 0.0, lo=0.0, hi=MAX_M),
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
        draw_control=parse_draw_control(path, data.get("draw_control")),
        backend=backend,
        order=order,
        tributary_radius_m=r.number("drawpoints", "tributary_radius_m", None, gt=0.0),
        decimal=decimal,
        waste_grades=_waste_grades(r),
        cell_size_m=r.number("block_model", "cell_size_m", None, gt=0.0),
        **sparse,
        cave=cave,
        optimize=parse_optimize(path, data.get("optimize")),
    )


_BACKENDS = ("jax", "native", "auto")  # jaxcave.flow.simulate(backend=)
_ORDERS = ("sweep", "sequential")  # jaxcave.flow.FlowParams(order=)


def _waste_grades(r: _Reader) -> tuple[tuple[str | None, str, float], ...]:
    """``[dilution] waste_grades``: ``{GRADE = value, ...}`` for the diluent
    materials, or ``{MATERIAL = {GRADE = value, ...}, ...}`` per material."""
    v = r.get("dilution", "waste_grades", None)
    if v is None:
        return ()
    field = "dilution.waste_grades"
    expected = (
        "expected a table of grade values for the diluent materials "
        "({CU_PCT = 0.0, ...}) or of such tables per material "
        "({waste = {CU_PCT = 0.0}, ...})"
    )
    if not isinstance(v, dict) or not v:
        raise r.error(field, expected, v)

    def number(key, x, where):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise r.error(where, f"expected a grade value (a number) for {key}", x)
        if not math.isfinite(x):
            raise r.error(where, "expected a finite grade value", x)
        return float(x)

    if all(not isinstance(x, dict) for x in v.values()):
        return tuple((None, str(g), number(g, x, f"{field}.{g}")) for g, x in v.items())
    if not all(isinstance(x, dict) and x for x in v.values()):
        raise r.error(field, expected + "; not both", v)
    return tuple(
        (str(mat), str(g), number(g, x, f"{field}.{mat}.{g}"))
        for mat, table in v.items()
        for g, x in table.items()
    )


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
