"""3D block fields as netCDF (classic format) for xarray, Python and GIS users.

Written with ``scipy.io.netcdf_file`` (scipy is already a dependency), so no extra
library is needed to write; ``xarray.open_dataset(path)`` reads the file with its
own scipy backend, and ParaView, Panoply and the netCDF command-line tools open it
too. Layout (CF-style): dimensions ``easting, northing, elevation``, each with a
coordinate variable of block centroids in m; every field is a variable on
``(elevation, northing, easting)`` (netCDF's usual slowest-first order, so xarray
shows ``z, y, x``). The classic format has no booleans or 64-bit integers: booleans
are stored as ``int8`` (0/1) with the attribute ``jaxcave_dtype = "bool"``, int64 as
``int32`` (values out of int32 range are an error), and NaN stays NaN in floats.

CF attributes: every variable has a ``long_name`` and, except flag variables, a
``units`` (``"1"`` for a dimensionless number); the coordinates carry ``axis`` and
``standard_name`` (``projection_x_coordinate``, ``projection_y_coordinate``,
``height`` with ``positive = "up"``); floats declare ``_FillValue = NaN`` and an
integer field with empty cells its fill value (``variables={name: {"_FillValue":
-1}}``), so xarray masks them; categorical fields take ``flag_values`` and
``flag_meanings`` (booleans get ``0 1`` and ``false true`` unless given).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["write_netcdf", "read_netcdf"]

_DIMS = ("elevation", "northing", "easting")


def _storable(name: str, a: np.ndarray) -> tuple[np.ndarray, str | None]:
    if a.dtype == bool:
        return a.astype(np.int8), "bool"
    if a.dtype.kind in "iu":
        if a.dtype.itemsize <= 4 and a.dtype != np.uint32:
            return a, None
        lo, hi = np.iinfo(np.int32).min, np.iinfo(np.int32).max
        if a.size and (a.min() < lo or a.max() > hi):
            raise ValueError(
                f"write_netcdf: field {name!r} holds integers outside int32 "
                f"({a.min()}..{a.max()}), which netCDF classic cannot store"
            )
        return a.astype(np.int32), None
    if a.dtype.kind == "f":
        return a if a.dtype.itemsize in (4, 8) else a.astype(np.float64), None
    raise ValueError(
        f"write_netcdf: field {name!r} has dtype {a.dtype}; expected booleans, "
        "integers or floats"
    )


_STANDARD_NAMES = {
    "easting": "projection_x_coordinate",
    "northing": "projection_y_coordinate",
    "elevation": "height",
}


def _cf_attributes(name, stored, tag, units, extra) -> dict:
    """The CF attributes of one variable, typed like the variable where CF asks
    (``_FillValue``, ``flag_values``)."""
    given = dict(extra.get(name, {}))
    out = {"long_name": str(given.pop("long_name", name.replace("_", " ")))}
    flags = tag == "bool" or "flag_values" in given
    if tag == "bool":
        given.setdefault("flag_values", [0, 1])
        given.setdefault("flag_meanings", "false true")
    if "flag_values" in given:
        out["flag_values"] = np.asarray(given.pop("flag_values"), stored.dtype)
        out["flag_meanings"] = str(given.pop("flag_meanings"))
    if name in units:
        out["units"] = units[name]
    elif "units" in given:
        out["units"] = str(given.pop("units"))
    elif not flags:
        out["units"] = "1"
    if stored.dtype.kind == "f":
        out["_FillValue"] = stored.dtype.type(given.pop("_FillValue", np.nan))
    elif "_FillValue" in given:
        out["_FillValue"] = stored.dtype.type(given.pop("_FillValue"))
    out.update({k: v for k, v in given.items()})
    return out


def write_netcdf(
    path: str | Path,
    cell_data: Mapping[str, np.ndarray],
    *,
    origin_m: Sequence[float],
    cell_size_m: float,
    units: Mapping[str, str] | None = None,
    attributes: Mapping[str, str | float | int] | None = None,
    variables: Mapping[str, Mapping[str, object]] | None = None,
) -> Path:
    """Write 3D block fields as a netCDF classic file (64-bit offsets).

    Args:
        path: output file (``.nc`` by convention).
        cell_data: name -> ``(nx, ny, nz)`` array indexed ``[i, j, k]`` = ``[x, y, z]``.
        origin_m: centroid of block ``(0, 0, 0)``, m.
        cell_size_m: edge of the cubic blocks, m.
        units: optional name -> units string, stored as each variable's ``units``.
        attributes: optional global attributes (title, source, ...).
        variables: optional name -> variable attributes (``long_name``,
            ``units``, ``flag_values``, ``flag_meanings``, ``_FillValue``, ...);
            ``long_name`` defaults to the name with spaces for underscores.

    Returns:
        The path written. Raises ``ValueError`` for arrays of different or non-3D
        shapes, unsupported dtypes, names that are not netCDF names, or integers
        beyond int32.
    """
    from scipy.io import netcdf_file

    path = Path(path)
    arrays = {str(k): np.asarray(v) for k, v in cell_data.items()}
    shapes = {a.shape for a in arrays.values()}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3:
        raise ValueError(f"write_netcdf: expected 3D arrays of one shape, got {shapes}")
    for name in arrays:
        if not name or not (name[0].isalpha() or name[0] == "_") or "/" in name:
            raise ValueError(
                f"write_netcdf: {name!r} is not a netCDF variable name (start with a "
                "letter or '_', no '/')"
            )
        if name in _DIMS:
            raise ValueError(
                f"write_netcdf: field name {name!r} clashes with a coordinate"
            )
    nx, ny, nz = next(iter(shapes))
    h = float(cell_size_m)
    units = dict(units or {})
    tmp = path.with_name(path.name + ".tmp")
    # version=2: 64-bit offsets, so fields beyond 2 GiB in total still fit
    f = netcdf_file(tmp, "w", version=2)
    ok = False
    try:
        f.Conventions = "CF-1.8"
        f.cell_size_m = h
        for k, v in (attributes or {}).items():
            setattr(f, str(k), v)
        for dim, n, o in zip(_DIMS[::-1], (nx, ny, nz), origin_m, strict=True):
            f.createDimension(dim, n)
            c = f.createVariable(dim, "f8", (dim,))
            c[:] = float(o) + h * np.arange(n)
            c.units = "m"
            c.long_name = f"block centroid {dim}"
            c.axis = {"easting": "X", "northing": "Y", "elevation": "Z"}[dim]
            c.standard_name = _STANDARD_NAMES[dim]
            if dim == "elevation":
                c.positive = "up"
        extra = dict(variables or {})
        for name, a in arrays.items():
            stored, tag = _storable(name, a)
            v = f.createVariable(name, stored.dtype, _DIMS)
            # [i, j, k] -> [k, j, i]
            v[:] = np.ascontiguousarray(np.transpose(stored, (2, 1, 0)))
            if tag is not None:
                v.jaxcave_dtype = tag
            for key, value in _cf_attributes(name, stored, tag, units, extra).items():
                setattr(v, key, value)
        ok = True
    finally:
        f.close()
        if not ok:
            tmp.unlink(missing_ok=True)
    tmp.replace(path)
    return path


def read_netcdf(path: str | Path) -> dict:
    """Read a file written by :func:`write_netcdf`.

    Returns:
        ``{"origin_m": block (0, 0, 0) centroid, "cell_size_m": float,
        "shape": (nx, ny, nz), "cell_data": {name: array [i, j, k]},
        "units": {name: units}}`` with booleans restored.
    """
    from scipy.io import netcdf_file

    with netcdf_file(Path(path), "r", mmap=False) as f:
        coords = [np.array(f.variables[d][:], dtype=np.float64) for d in _DIMS[::-1]]
        out, units = {}, {}
        for name, v in f.variables.items():
            if name in _DIMS:
                continue
            a = np.transpose(np.array(v[:]), (2, 1, 0)).copy()
            tag = getattr(v, "jaxcave_dtype", b"")
            if (tag.decode() if isinstance(tag, bytes) else tag) == "bool":
                a = a.astype(bool)
            out[name] = a
            u = getattr(v, "units", None)
            if u is not None:
                units[name] = u.decode() if isinstance(u, bytes) else u
        h = float(f.cell_size_m)
    return {
        "origin_m": tuple(float(c[0]) for c in coords),
        "cell_size_m": h,
        "shape": tuple(len(c) for c in coords),
        "cell_data": out,
        "units": units,
    }
