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
    assert back["units"] == {"d50_m": "m"}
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
