"""Bundled datasets: every table loads, matches its source, bad files fail clearly."""

import shutil

import pytest

import jaxcave.data as data


@pytest.mark.parametrize("name", sorted(data.datasets()))
def test_every_bundled_table_loads_with_provenance(name):
    records = data.load(name)
    assert records
    assert any("Source: thesis" in line for line in data.provenance(name))


def test_bundled_copies_match_shared_originals():
    # The vendored files must be byte-identical to the transcriptions in shared/.
    import pathlib

    shared = pathlib.Path(__file__).resolve().parents[2] / "shared" / "data"
    if not shared.exists():
        pytest.skip("shared/data not beside the checkout")
    for name in data.datasets():
        bundled = data.dataset_path(name)
        assert bundled.read_bytes() == (shared / bundled.name).read_bytes(), name


def test_row_counts_and_spot_values_follow_the_thesis_tables():
    assert len(data.load_stress_static_models()) == 9
    assert len(data.load_bccm_parameters()) == 8
    assert len(data.load_fines_synthetic_tests()) == 18
    assert len(data.load_travel_distance_psd()) == 15
    castro = data.load_stress_static_models()[0]
    assert castro.particle_size_mm == (4.0, 14.0)
    assert castro.wall_friction_deg is None
    a = data.load_bccm_rock_types()[0]
    assert a.test_pressures_MPa == (0.8, 1.5, 3.0, 5.0)
    doz = data.load_bccm_mine_cases()[0]
    assert doz.draw_height_primary_fragmentation_m is None
    esm = data.load_bccm_mine_cases()[1]
    assert esm.intact_rock_strength_MPa == (100.0, 130.0)
    single = data.load_fines_synthetic_tests()[0]
    assert single.fine_top_m is None and single.d50_fine_m is None


def _copy(tmp_path, name):
    path = tmp_path / data.dataset_path(name).name
    shutil.copy(data.dataset_path(name), path)
    return path


def _edit(path, old, new):
    text = path.read_text()
    assert old in text
    path.write_text(text.replace(old, new, 1))


def test_text_in_numeric_field_names_file_line_and_column(tmp_path):
    path = _copy(tmp_path, "travel_distance_psd")
    _edit(path, "clay,1,3.31,2.4", "clay,1,3.31,abc")
    with pytest.raises(data.DataFormatError) as err:
        data.load_travel_distance_psd(path)
    msg = str(err.value)
    assert path.name in msg and ":5:" in msg and "'d10_mm'" in msg and "'abc'" in msg


def test_missing_column_is_named(tmp_path):
    path = _copy(tmp_path, "travel_distance_psd")
    _edit(path, "material,travel_distance_m,Cu,", "material,distance,Cu,")
    with pytest.raises(data.DataFormatError, match="missing column.*travel_distance_m"):
        data.load_travel_distance_psd(path)


@pytest.mark.parametrize(
    "old, new, match",
    [
        ("clay,1,3.31,2.4", "clay,1,3.31,-2.4", "must be positive"),
        ("clay,1,3.31,2.4", "clay,1,3.31,nan", "not a finite number"),
        ("clay,1,3.31,2.4", "clay,1,3.31,", "missing"),
        ("clay,1,3.31,2.4,6.8,10.0", "clay,1,3.31,2.4,6.8", "5 fields, expected 6"),
    ],
)
def test_bad_values_are_rejected(tmp_path, old, new, match):
    path = _copy(tmp_path, "travel_distance_psd")
    _edit(path, old, new)
    with pytest.raises(data.DataFormatError, match=match):
        data.load_travel_distance_psd(path)


def test_reversed_range_and_unknown_dataset(tmp_path):
    path = _copy(tmp_path, "bccm_mine_cases")
    _edit(path, "100-130", "130-100")
    with pytest.raises(data.DataFormatError, match="lower bound above upper"):
        data.load_bccm_mine_cases(path)
    with pytest.raises(ValueError, match="unknown dataset 'nope'"):
        data.load("nope")
    with pytest.raises(data.DataFormatError, match="cannot read"):
        data.load_bccm_ftest(tmp_path / "absent.csv")


def test_every_third_party_import_is_a_declared_dependency():
    """Each package the library imports is in pyproject.toml's dependencies
    (jaxtyping was imported in many modules but not declared)."""
    import ast
    import sys
    import tomllib
    from pathlib import Path

    root = Path(__file__).parents[1]
    deps = tomllib.loads((root / "pyproject.toml").read_text())["project"]
    declared = {
        d.split(">")[0].split("=")[0].split("[")[0].strip().lower().replace("-", "_")
        for d in deps["dependencies"]
    }
    # optional extras: imported lazily, inside try/except ImportError
    optional = {"pyevtk", "ezdxf"}
    imported = set()
    for path in (root / "jaxcave").rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                imported.add(node.module.split(".")[0])
    third = {
        m
        for m in imported
        if m not in sys.stdlib_module_names and m != "jaxcave" and m not in optional
    }
    assert third <= declared, sorted(third - declared)
