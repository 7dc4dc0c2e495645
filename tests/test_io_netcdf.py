"""netCDF field writer: round trip, coordinates, and xarray's independent reader."""

import numpy as np
import pytest

from jaxcave.io._netcdf import read_netcdf, write_netcdf


def _fields(rng, shape=(4, 3, 5)):
    return {
        "material": rng.integers(0, 3, shape).astype(np.int32),
        "d50_m": np.where(rng.random(shape) < 0.2, np.nan, rng.random(shape)),
        "cave": rng.random(shape) < 0.5,
        "zone32": rng.random(shape).astype(np.float32),
        "marker": rng.integers(0, 2**31 - 1, shape, dtype=np.int64),
    }


def test_round_trip_exact(tmp_path):
    rng = np.random.default_rng(0)
    fields = _fields(rng)
    p = write_netcdf(
        tmp_path / "f.nc",
        fields,
        origin_m=(1000.0, 2000.0, 500.0),
        cell_size_m=2.5,
        units={"d50_m": "m"},
    )
    back = read_netcdf(p)
    assert back["shape"] == (4, 3, 5)
    assert back["origin_m"] == (1000.0, 2000.0, 500.0)
    assert back["cell_size_m"] == 2.5
    # CF: units on every variable but the flags (booleans); "1": dimensionless
    assert back["units"] == {"d50_m": "m", "material": "1", "zone32": "1",
                             "marker": "1"}  # fmt: skip
    for name, a in fields.items():
        b = back["cell_data"][name]
        assert b.shape == a.shape
        if a.dtype == bool:
            assert b.dtype == bool
        # exact: every stored type holds these values without rounding
        np.testing.assert_array_equal(b, a)
    assert not list(tmp_path.glob("*.tmp"))


def test_xarray_reads_coordinates_and_values(tmp_path):
    xr = pytest.importorskip("xarray")
    rng = np.random.default_rng(1)
    fields = _fields(rng, (3, 4, 2))
    p = write_netcdf(
        tmp_path / "f.nc", fields, origin_m=(10.0, 20.0, 30.0), cell_size_m=4.0
    )
    with xr.open_dataset(p, engine="scipy") as ds:
        assert ds["d50_m"].dims == ("elevation", "northing", "easting")
        np.testing.assert_array_equal(ds["easting"].values, [10.0, 14.0, 18.0])
        np.testing.assert_array_equal(ds["northing"].values, 20.0 + 4 * np.arange(4))
        np.testing.assert_array_equal(ds["elevation"].values, [30.0, 34.0])
        # block (i, j, k) is at easting[i], northing[j], elevation[k]
        i, j, k = 2, 1, 1
        v = ds["d50_m"].sel(easting=18.0, northing=24.0, elevation=34.0).values
        np.testing.assert_equal(float(v), fields["d50_m"][i, j, k])
        np.testing.assert_array_equal(
            ds["material"].transpose("easting", "northing", "elevation").values,
            fields["material"],
        )


@pytest.mark.parametrize(
    "fields, match",
    [
        ({"a": np.zeros((2, 2))}, "3D arrays"),
        ({"a": np.zeros((2, 2, 2)), "b": np.zeros((2, 2, 3))}, "one shape"),
        ({"1a": np.zeros((2, 2, 2))}, "netCDF variable name"),
        ({"easting": np.zeros((2, 2, 2))}, "clashes"),
        ({"a": np.full((2, 2, 2), 2**40)}, "outside int32"),
        ({"a": np.zeros((2, 2, 2), complex)}, "dtype complex"),
    ],
)
def test_bad_fields(tmp_path, fields, match):
    with pytest.raises(ValueError, match=match):
        write_netcdf(tmp_path / "f.nc", fields, origin_m=(0, 0, 0), cell_size_m=1.0)
    assert not list(tmp_path.iterdir())


def test_cf_attributes_read_by_xarray(tmp_path):
    """long_name on every variable, units on all but flag variables, materials as
    flag_values/flag_meanings, -1 declared as the fill value of an integer field
    (xarray masks it), NaN as the float fill value."""
    xr = pytest.importorskip("xarray")
    mat = np.array([0, 1, 2, -1] * 6, np.int32).reshape(2, 3, 4)
    p = write_netcdf(
        tmp_path / "f.nc",
        {"material": mat, "cave": mat >= 0, "cu": np.where(mat == 1, np.nan, 0.5)},
        origin_m=(0.0, 0.0, 0.0),
        cell_size_m=1.0,
        units={"cu": "percent"},
        variables={
            "material": {
                "long_name": "material id",
                "flag_values": [0, 1, 2],
                "flag_meanings": "ore waste cap",
                "_FillValue": -1,
            }
        },
    )
    with xr.open_dataset(p, engine="scipy", mask_and_scale=False) as ds:
        for name in ("material", "cave", "cu", "easting", "northing", "elevation"):
            assert ds[name].attrs.get("long_name"), name
        assert ds["cu"].attrs["units"] == "percent" and "units" not in ds["cave"].attrs
        np.testing.assert_array_equal(ds["material"].attrs["flag_values"], [0, 1, 2])
        assert ds["material"].attrs["flag_meanings"] == "ore waste cap"
        assert ds["material"].attrs["_FillValue"] == -1
        assert ds["elevation"].attrs["positive"] == "up"
        assert ds["easting"].attrs["standard_name"] == "projection_x_coordinate"
    with xr.open_dataset(p, engine="scipy") as ds:
        m = ds["material"].transpose("easting", "northing", "elevation").values
        np.testing.assert_array_equal(np.isnan(m), mat < 0)  # -1 masked as NaN
        np.testing.assert_array_equal(m[mat >= 0], mat[mat >= 0])


def cf_check_errors(path, tmp_path) -> dict:
    """FATAL and ERROR messages of the CF conventions checker (cfchecker) on a file,
    per variable ("global" for the file); skips the test where the checker or its
    UDUNITS-2 library is not installed."""
    try:
        from cfchecker import cfchecks
    except (ImportError, OSError) as e:  # not installed, or no UDUNITS-2 library
        pytest.skip(f"cfchecker unavailable: {e}")
    # The checker fetches the CF tables from cfconventions.org; offline, it gets
    # the three standard names the writer uses, with their canonical units as in
    # the CF standard-name table (a reconstruction of those entries only).
    names = tmp_path / "names.xml"
    names.write_text(
        "<?xml version='1.0'?><standard_name_table><version_number>84"
        "</version_number><last_modified>2024-01-19T15:55:10Z</last_modified>"
        + "".join(
            f'<entry id="{n}"><canonical_units>m</canonical_units></entry>'
            for n in ("projection_x_coordinate", "projection_y_coordinate", "height")
        )
        + "</standard_name_table>"
    )
    areas = tmp_path / "areas.xml"
    areas.write_text(
        "<?xml version='1.0'?><area_type_table><version_number>1</version_number>"
        '<date>2024-01-01</date><entry id="land"></entry></area_type_table>'
    )
    regions = tmp_path / "regions.xml"
    regions.write_text(
        "<?xml version='1.0'?><standardized_region_list><version_number>1"
        "</version_number><date>2024-01-01</date>"
        '<entry id="global"></entry></standardized_region_list>'
    )
    checker = cfchecks.CFChecker(
        version=cfchecks.CFVersion((1, 8)),
        silent=True,
        cfStandardNamesXML=str(names),
        cfAreaTypesXML=str(areas),
        cfRegionNamesXML=str(regions),
    )
    result = checker.checker(str(path))
    out = {}
    for name, res in [("global", result["global"]), *result["variables"].items()]:
        if res["FATAL"] or res["ERROR"]:
            out[name] = res["FATAL"] + res["ERROR"]
    return out


def test_cf_checker_finds_no_errors(tmp_path):
    """The CF conventions checker (cfchecker, optional: skipped where absent)
    reports no error on the writer's layout, and does report a bad unit."""
    mat = np.array([0, 1, 2, -1] * 6, np.int32).reshape(2, 3, 4)
    fields = {
        "material": mat,
        "cave": mat >= 0,
        "d50_m": np.where(mat == 1, np.nan, 0.5),
    }
    variables = {
        "material": {
            "flag_values": [0, 1, 2],
            "flag_meanings": "ore waste cap",
            "_FillValue": -1,
        }
    }
    p = write_netcdf(
        tmp_path / "f.nc", fields, origin_m=(0.0, 0.0, 0.0), cell_size_m=1.0,
        units={"d50_m": "m"}, variables=variables,
    )  # fmt: skip
    assert cf_check_errors(p, tmp_path) == {}
    bad = write_netcdf(
        tmp_path / "bad.nc", fields, origin_m=(0.0, 0.0, 0.0), cell_size_m=1.0,
        units={"d50_m": "furlongs_per_fortnight_x"}, variables=variables,
    )  # fmt: skip
    assert list(cf_check_errors(bad, tmp_path)) == ["d50_m"]
