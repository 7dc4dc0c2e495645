"""Writers for run outputs: report tables as CSV, 3D fields as VTK ImageData.

CSV: plain comma-separated text with one header line; floats are written with 15
significant digits (``%.15g``: the float64 value within a relative 5e-15, without
float noise such as ``151.20000000000002``), or exactly (``significant=None``:
``repr``, the shortest text that reads back to the same float64); NaN (nothing
drawn) is an empty cell.

VTK: the XML ImageData format (``.vti``) that ParaView opens directly, written by
`pyevtk <https://github.com/pyscience-projects/pyevtk>`_ (the small, NumPy-only
library that writes exactly this format; ``meshio`` writes unstructured meshes
only). It is the optional extra ``jaxcave[vtk]``. One block is one VTK *cell*: the
grid's VTK origin is the outer corner of block (0, 0, 0), half a cell below its
centroid. :func:`read_vti` reads back the files written here (raw appended data).
"""

from __future__ import annotations

import csv
import math
import re
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

__all__ = ["write_csv", "write_vti", "read_vti"]


# significant digits of the floats of every report CSV: the decimal digits a
# float64 always holds (DBL_DIG), so float noise such as 151.20000000000002 goes
CSV_SIGNIFICANT = 15


def _cell(v, significant: int | None = CSV_SIGNIFICANT) -> str:
    if isinstance(v, str):
        return v
    if isinstance(v, bool | np.bool_):
        return "1" if v else "0"
    if isinstance(v, int | np.integer):
        return str(int(v))
    f = float(v)
    if math.isnan(f):
        return ""
    if significant is None or not math.isfinite(f):
        return repr(f)
    return f"{f:.{significant}g}"


def write_csv(
    path: str | Path,
    columns: Mapping[str, Sequence],
    *,
    significant: int | None = CSV_SIGNIFICANT,
) -> Path:
    """Write equal-length columns as a CSV table.

    Args:
        path: the output file.
        columns: header name -> values (strings, integers, booleans as 0/1, floats;
            NaN as an empty cell).
        significant: significant digits of the floats (default 15); None writes
            them exactly (``repr``, bit for bit on reading back).

    Returns:
        The path written. Raises ``ValueError`` for columns of unequal length.
    """
    path = Path(path)
    names = list(columns)
    lengths = {n: len(columns[n]) for n in names}
    if len(set(lengths.values())) > 1:
        raise ValueError(f"write_csv: columns of unequal length {lengths}")
    n_rows = next(iter(lengths.values()), 0)
    with path.open("w", newline="", encoding="utf-8") as f:
        w = csv.writer(f, lineterminator="\n")
        w.writerow(names)
        for r in range(n_rows):
            w.writerow([_cell(columns[n][r], significant) for n in names])
    return path


def write_vti(
    path: str | Path,
    cell_data: Mapping[str, np.ndarray],
    *,
    origin_m: Sequence[float],
    cell_size_m: float,
) -> Path:
    """Write 3D block fields as VTK XML ImageData (``.vti``) for ParaView.

    Args:
        path: output file; ``.vti`` is appended when missing.
        cell_data: name -> ``(nx, ny, nz)`` array indexed ``[i, j, k]`` = ``[x, y, z]``
            (booleans are written as UInt8, other dtypes as they are).
        origin_m: centroid of block ``(0, 0, 0)``, m (as in
            :class:`jaxcave.io.BlockModelTable`).
        cell_size_m: edge of the cubic blocks, m.

    Returns:
        The path written. Raises ``ImportError`` naming the extra when ``pyevtk`` is
        not installed, ``ValueError`` for arrays of different shapes.
    """
    try:
        from pyevtk.hl import imageToVTK
    except ImportError:  # pragma: no cover - depends on the environment
        raise ImportError(
            "writing VTK fields needs pyevtk: pip install 'jaxcave[vtk]'"
        ) from None
    path = Path(path)
    stem = path.with_suffix("") if path.suffix == ".vti" else path
    arrays = {}
    shapes = set()
    for name, a in cell_data.items():
        a = np.asarray(a)
        if a.dtype == bool:
            a = a.astype(np.uint8)
        shapes.add(a.shape)
        arrays[str(name)] = np.asfortranarray(a)
    if len(shapes) != 1 or len(next(iter(shapes))) != 3:
        raise ValueError(f"write_vti: expected 3D arrays of one shape, got {shapes}")
    h = float(cell_size_m)
    corner = tuple(float(o) - h / 2 for o in origin_m)
    return Path(
        imageToVTK(str(stem), origin=corner, spacing=(h, h, h), cellData=arrays)
    )


_VTK_TYPES = {
    "Float64": "<f8",
    "Float32": "<f4",
    "Int64": "<i8",
    "Int32": "<i4",
    "Int16": "<i2",
    "Int8": "i1",
    "UInt64": "<u8",
    "UInt32": "<u4",
    "UInt16": "<u2",
    "UInt8": "u1",
}


def read_vti(path: str | Path) -> dict:
    """Read a ``.vti`` file written by :func:`write_vti` (raw appended data).

    Returns:
        ``{"origin_m": block (0, 0, 0) centroid, "cell_size_m": float,
        "shape": (nx, ny, nz), "cell_data": {name: array [i, j, k]}}``.
    """
    raw = Path(path).read_bytes()
    start = raw.index(b'<AppendedData encoding="raw">')
    head = raw[:start].decode()
    data = raw[raw.index(b"_", start) + 1 :]
    ext = [int(v) for v in re.search(r'WholeExtent="([^"]+)"', head).group(1).split()]
    shape = (ext[1] - ext[0], ext[3] - ext[2], ext[5] - ext[4])
    corner = [float(v) for v in re.search(r'Origin="([^"]+)"', head).group(1).split()]
    h = float(re.search(r'Spacing="([^"]+)"', head).group(1).split()[0])
    header = np.dtype("<u8" if 'header_type="UInt64"' in head else "<u4")
    out = {}
    for m in re.finditer(r"<DataArray ([^>]*)/?>", head):
        attrs = dict(re.findall(r'(\w+)="([^"]*)"', m.group(1)))
        off = int(attrs["offset"])
        nbytes = int(np.frombuffer(data, header, 1, off)[0])
        dt = np.dtype(_VTK_TYPES[attrs["type"]])
        a = np.frombuffer(data, dt, nbytes // dt.itemsize, off + header.itemsize)
        out[attrs["Name"]] = a.reshape(shape, order="F").copy()
    return {
        "origin_m": tuple(c + h / 2 for c in corner),
        "cell_size_m": h,
        "shape": shape,
        "cell_data": out,
    }
