"""Cave shape from the triangulated faces of a DXF (read with ezdxf).

One rule gives the mask: a cell is caved when the vertical ray going up from its
centroid crosses the DXF's faces an odd number of times. For an open cave-back
surface that is "strictly below the surface" (as :func:`read_cave_surface_csv`); for
a closed shell (a cave envelope exported as a mesh) it is "inside".

Ties are broken by a symbolic offset of each ray, ``(x + eps, y + eps**2)`` with
``eps`` infinitely small (simulation of simplicity): a ray through an edge or a
vertex shared by several triangles of a surface lies strictly inside exactly one of
them, and every edge is evaluated from its lexicographically smaller end so the two
triangles sharing it see exactly opposite signs. Faces of zero plan area (vertical)
cross no ray; a centroid exactly on a face is not below it.
"""

from __future__ import annotations

import collections
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ._block_model import BlockModelTable
from ._table import InputError

FACE_TYPES = ("3DFACE", "MESH", "POLYFACE", "POLYMESH")
# Candidate (triangle, column) pairs handled at once: about 25 float64 temporaries
# of this length, so ~100 MB at most.
_CHUNK_PAIRS = 500_000


def read_cave_dxf(
    path: str | Path,
    block_model: BlockModelTable,
    *,
    layers: Sequence[str] | None = None,
) -> np.ndarray:
    """Boolean (nx, ny, nz) cave mask from the triangulated faces of a DXF.

    A cell is caved when the vertical ray going up from its centroid crosses the
    faces an odd number of times: below an open cave-back surface, inside a closed
    cave shell. Faces come from the modelspace's ``3DFACE``, ``MESH``, polyface
    ``POLYLINE`` and polygon-mesh ``POLYLINE`` entities (quads split into two
    triangles, larger polygons ear-clipped in plan). DXF x, y, z are Easting,
    Northing, Elevation in the block model's units (m). See ``docs/formats.md``.

    Args:
        path: the DXF file (ASCII or binary).
        block_model: gives the grid (origin, cell size, shape).
        layers: read only entities on these layers (case-insensitive, as in CAD);
            default: every layer.

    Returns:
        Boolean ``(nx, ny, nz)`` array, ``True`` where the cell is caved.

    Raises:
        InputError: not a readable DXF, unknown layer names, no face entities,
            non-finite coordinates, or no caved cell at all (with the DXF's and
            the block model's extents).
    """
    try:
        import ezdxf  # lazy: only DXF users need it
    except ImportError:
        raise ImportError(
            "read_cave_dxf needs ezdxf: pip install ezdxf (or jaxcave[dxf])"
        ) from None

    path = Path(path)
    try:
        doc = ezdxf.readfile(path)
    except OSError as e:
        if e.errno is not None:  # missing file, a folder, no permission
            raise InputError(path, f"cannot read the cave DXF ({e.strerror})") from None
        raise InputError(path, "not a DXF file (expected DXF text or binary)") from None
    except Exception as e:  # ezdxf on a broken file raises many kinds
        detail = f"{type(e).__name__}: {e}" if str(e) else type(e).__name__
        raise InputError(
            path, f"not a valid DXF file (truncated or corrupt? ezdxf: {detail})"
        ) from None
    msp = doc.modelspace()
    entities = list(msp)
    if layers is not None:
        if isinstance(layers, str):
            layers = [layers]
        present = {e.dxf.layer.lower(): e.dxf.layer for e in entities}
        present.update({layer.dxf.name.lower(): layer.dxf.name for layer in doc.layers})
        unknown = [name for name in layers if name.lower() not in present]
        if unknown:
            raise InputError(
                path,
                f"unknown layer(s) {', '.join(map(repr, unknown))}; the DXF has "
                f"layers {', '.join(map(repr, sorted(present.values())))}",
            )
        wanted = {name.lower() for name in layers}
        entities = [e for e in entities if e.dxf.layer.lower() in wanted]
    # block references (INSERT) are expanded into their transformed faces; the
    # layer filter above applies to the reference, as CAD layers do
    entities = _expand_inserts(entities)
    triangles, owners = _triangles(entities)
    if not owners:
        found = collections.Counter(_kind(e) for e in entities)
        listed = ", ".join(f"{n} {t}" for t, n in sorted(found.items())) or "none"
        where = f" on layer(s) {', '.join(layers)}" if layers is not None else ""
        hint = ""
        raise InputError(
            path,
            f"no face entities ({', '.join(FACE_TYPES)}) in modelspace{where}; "
            f"found: {listed}{hint}",
        )
    bad = np.flatnonzero(~np.all(np.isfinite(triangles), axis=(1, 2)))
    if bad.size:
        entity = owners[int(bad[0])]
        raise InputError(
            path,
            f"non-finite coordinate in {_kind(entity)} entity (handle "
            f"{entity.dxf.handle}, layer {entity.dxf.layer!r})",
        )
    mask = cave_mask(triangles, block_model)
    if not mask.any():
        lo, hi = triangles.min(axis=(0, 1)), triangles.max(axis=(0, 1))
        h = block_model.cell_size_m
        c = block_model.centroids()
        ext = ", ".join(
            f"{a} {float(v[0]) - h / 2:g} to {float(v[-1]) + h / 2:g}"
            for a, v in zip("ENZ", c, strict=True)
        )
        dxf = ", ".join(
            f"{a} {float(lo[i]):g} to {float(hi[i]):g}" for i, a in enumerate("ENZ")
        )
        raise InputError(
            path,
            f"no cell of the block model is caved: the faces span {dxf} m, the "
            f"block model {ext} m (a different coordinate system?)",
        )
    return mask


_MAX_NESTING = 16


def _expand_inserts(entities, depth: int = 0) -> list:
    """Entities with every INSERT replaced by its block's entities, transformed
    into world coordinates (ezdxf ``virtual_entities``), recursively."""
    out = []
    for e in entities:
        if e.dxftype() != "INSERT":
            out.append(e)
        elif depth < _MAX_NESTING:
            out.extend(_expand_inserts(list(e.virtual_entities()), depth + 1))
    return out


def _kind(entity) -> str:
    kind = entity.dxftype()
    if kind == "POLYLINE":
        if entity.is_poly_face_mesh:
            return "POLYFACE"
        if entity.is_polygon_mesh:
            return "POLYMESH"
    return kind


def _triangles(entities) -> tuple[np.ndarray, list]:
    """All faces as ``(T, 3, 3)`` triangles, and the entity each one came from."""
    from ezdxf.render import MeshBuilder

    polygons: dict[int, list[np.ndarray]] = collections.defaultdict(list)
    owners: dict[int, list] = collections.defaultdict(list)
    corners: dict[int, list] = collections.defaultdict(list)
    for e in entities:
        if e.dxftype() == "3DFACE":
            v = [tuple(c) for c in e.wcs_vertices()]
            corners[len(v)].append(v)
            owners[len(v)].append(e)
    for n, faces in corners.items():
        polygons[n].append(np.asarray(faces, np.float64).reshape(-1, n, 3))
    for e in entities:
        kind = _kind(e)
        if kind == "MESH":
            mesh = MeshBuilder.from_mesh(e)
        elif kind in ("POLYFACE", "POLYMESH"):
            mesh = MeshBuilder.from_polyface(e)
        else:
            continue
        vertices = np.asarray([tuple(v) for v in mesh.vertices], np.float64)
        by_size = collections.defaultdict(list)
        for face in mesh.faces:
            by_size[len(face)].append(face)
        for n, faces in by_size.items():
            if n < 3 or vertices.size == 0:
                continue
            polygons[n].append(vertices[np.asarray(faces, np.int64)])
            owners[n].extend([e] * len(faces))
    out, who = [], []
    for n, parts in polygons.items():
        p = np.concatenate(parts, axis=0)
        if n == 3:
            out.append(p)
            who.extend(owners[n])
        elif n == 4:
            out.append(_split_quads(p))
            who.extend(owners[n] * 2)
        else:
            tri, owner_index = _earcut(p)
            out.append(tri)
            who.extend(owners[n][i] for i in owner_index)
    if not out:
        return np.zeros((0, 3, 3)), []
    return np.concatenate(out, axis=0), who


def _split_quads(q: np.ndarray) -> np.ndarray:
    """Quads ``(k, 4, 3)`` to triangles ``(2k, 3, 3)``: first halves, then seconds.

    Split along the 0-2 diagonal unless it lies outside the quad (a concave quad
    whose reflex corner is 1 or 3: corners 1 and 3 are then on the same side of
    0-2 and the two halves' normals point opposite ways), then along 1-3; a
    repeated corner leaves one triangle of zero area.
    """
    n_a = np.cross(q[:, 1] - q[:, 0], q[:, 2] - q[:, 0])
    n_b = np.cross(q[:, 2] - q[:, 0], q[:, 3] - q[:, 0])
    diag02 = (np.sum(n_a * n_b, axis=-1) > 0)[:, None, None]
    first = np.where(diag02, q[:, [0, 1, 2]], q[:, [0, 1, 3]])
    second = np.where(diag02, q[:, [0, 2, 3]], q[:, [1, 2, 3]])
    return np.concatenate([first, second], axis=0)


def _earcut(p: np.ndarray) -> tuple[np.ndarray, list[int]]:
    """Polygons ``(k, n, 3)`` ear-clipped in plan (ezdxf's mapbox earcut)."""
    from ezdxf.math import Vec3
    from ezdxf.math.triangulation import earcut

    tris, owner = [], []
    for i, poly in enumerate(p):
        points = [Vec3(v) for v in poly]
        for t in earcut(points, []):  # returns the given points, z kept
            tris.append([tuple(v) for v in t])
            owner.append(i)
    return np.asarray(tris, np.float64).reshape(-1, 3, 3), owner


def _edge_sign(ax, ay, bx, by, px, py) -> tuple[np.ndarray, np.ndarray]:
    """Side (+1 left, -1 right) of point p + (eps, eps^2) from the edge a -> b.

    Evaluated from the lexicographically smaller end, so that the edge b -> a gives
    exactly the opposite sign; the symbolic offset decides points on the line.
    """
    swap = (ax > bx) | ((ax == bx) & (ay > by))
    lx, ly = np.where(swap, bx, ax), np.where(swap, by, ay)
    hx, hy = np.where(swap, ax, bx), np.where(swap, ay, by)
    dx, dy = hx - lx, hy - ly
    e = dx * (py - ly) - dy * (px - lx)
    # d/d(px) of e is -dy, d/d(py) is dx: the first non-zero term of the offset.
    tie = np.where(dy != 0, -np.sign(dy), np.sign(dx))
    s = np.where(e != 0, np.sign(e), tie)
    return np.where(swap, -s, s), np.where(swap, -e, e)


def cave_mask(triangles: np.ndarray, block_model: BlockModelTable) -> np.ndarray:
    """Odd-crossings mask of ``(T, 3, 3)`` triangles (x, y, z in m) on the grid."""
    xs, ys, zs = block_model.centroids()
    nx, ny, nz = block_model.shape
    h = block_model.cell_size_m
    tri = np.asarray(triangles, np.float64).reshape(-1, 3, 3)
    x, y, z = tri[..., 0], tri[..., 1], tri[..., 2]
    area2 = (x[:, 1] - x[:, 0]) * (y[:, 2] - y[:, 0]) - (x[:, 2] - x[:, 0]) * (
        y[:, 1] - y[:, 0]
    )
    tri, x, y, z = tri[area2 != 0], x[area2 != 0], y[area2 != 0], z[area2 != 0]
    # Plan columns whose centre may lie in each triangle (one cell of slack, the
    # exact test below decides).
    ox, oy = xs[0], ys[0]
    i_lo = np.clip(np.floor((x.min(1) - ox) / h), 0, nx).astype(np.int64)
    i_hi = np.clip(np.ceil((x.max(1) - ox) / h), -1, nx - 1).astype(np.int64)
    j_lo = np.clip(np.floor((y.min(1) - oy) / h), 0, ny).astype(np.int64)
    j_hi = np.clip(np.ceil((y.max(1) - oy) / h), -1, ny - 1).astype(np.int64)
    ni = np.maximum(i_hi - i_lo + 1, 0)
    nj = np.maximum(j_hi - j_lo + 1, 0)
    count = ni * nj
    # Each crossing keyed by its column and how many centroids lie below it.
    keys = []
    ends = np.cumsum(count)
    start = 0
    while start < tri.shape[0]:
        base = ends[start - 1] if start else 0
        stop = int(np.searchsorted(ends, base + _CHUNK_PAIRS, side="right"))
        stop = max(stop, start + 1)
        sel = np.arange(start, stop)
        t = np.repeat(sel, count[sel])
        local = np.arange(t.size) - np.repeat(ends[sel] - count[sel] - base, count[sel])
        ii = i_lo[t] + local // nj[t]
        jj = j_lo[t] + local % nj[t]
        px, py = xs[ii], ys[jj]
        tx, ty, tz = x[t], y[t], z[t]
        s0, w0 = _edge_sign(tx[:, 1], ty[:, 1], tx[:, 2], ty[:, 2], px, py)
        s1, w1 = _edge_sign(tx[:, 2], ty[:, 2], tx[:, 0], ty[:, 0], px, py)
        s2, w2 = _edge_sign(tx[:, 0], ty[:, 0], tx[:, 1], ty[:, 1], px, py)
        inside = (s0 == s1) & (s1 == s2)
        w0, w1, w2 = w0[inside], w1[inside], w2[inside]
        tz = tz[inside]
        # Barycentric elevation; exact on horizontal faces and at vertex 0.
        zc = tz[:, 0] + (w1 * (tz[:, 1] - tz[:, 0]) + w2 * (tz[:, 2] - tz[:, 0])) / (
            w0 + w1 + w2
        )
        zc = np.clip(zc, tz.min(1), tz.max(1))
        below = np.searchsorted(zs, zc, side="left")  # centroids strictly below
        column = ii[inside] * ny + jj[inside]
        keys.append(column * (nz + 1) + below)
        start = stop
    keys, counts = np.unique(
        np.concatenate(keys) if keys else np.zeros(0, np.int64), return_counts=True
    )
    odd = np.zeros(nx * ny * (nz + 1), np.uint8)  # one byte per cell in memory
    odd[keys[counts % 2 == 1]] = 1
    odd = odd.reshape(nx, ny, nz + 1)
    # A cell k is crossed above by the crossings with more than k centroids below.
    above = np.bitwise_xor.accumulate(odd[:, :, ::-1], axis=-1)[:, :, ::-1]
    return above[:, :, 1:].astype(bool)
