"""Cave mask from DXF faces: analytic planes and solids, agreement with the CSV
surface reader, tie cases on shared edges and vertices, layers, broken files."""

import types
from pathlib import Path

import ezdxf
import numpy as np
import pytest
from scipy.spatial import ConvexHull

from jaxcave.io import (
    BlockModelTable,
    InputError,
    read_block_model_csv,
    read_cave_dxf,
    read_cave_surface_csv,
)

DATA = Path(__file__).parent / "data" / "io"


def _grid(shape=(12, 9, 15), origin=(1000.5, 2000.25, 300.0), h=2.0):
    empty = types.MappingProxyType({})
    return BlockModelTable(
        origin_m=origin, cell_size_m=h, shape=shape, attributes=empty, codes=empty
    )


def _lattice(bm, plane, step, pad=2.0, shift=(0.0, 0.0)):
    """Vertices ``(a, b, 3)`` of a lattice over the grid (+pad cells), on ``plane``."""
    xs, ys, _ = bm.centroids()
    h = bm.cell_size_m
    gx = np.arange(xs[0] - pad * h, xs[-1] + pad * h + step / 2, step) + shift[0]
    gy = np.arange(ys[0] - pad * h, ys[-1] + pad * h + step / 2, step) + shift[1]
    x, y = np.meshgrid(gx, gy, indexing="ij")
    return np.stack([x, y, plane(x, y)], axis=-1)


def _quads(p):
    """Lattice cells as ``(k, 4, 3)`` quads, counter-clockwise."""
    q = np.stack([p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]], axis=2)
    return q.reshape(-1, 4, 3)


def _save(doc, path):
    doc.saveas(path)
    return path


def _dxf_3dfaces(path, polygons, layer="CAVE"):
    doc = ezdxf.new("R2000")
    msp = doc.modelspace()
    for poly in polygons:
        msp.add_3dface(
            [tuple(map(float, v)) for v in poly], dxfattribs={"layer": layer}
        )
    return _save(doc, path)


def _indexed(polygons):
    vertices, index = {}, []
    for poly in polygons:
        face = []
        for v in poly:
            key = tuple(map(float, v))
            face.append(vertices.setdefault(key, len(vertices)))
        index.append(tuple(face))
    return list(vertices), index


def _dxf_mesh(path, polygons):
    doc = ezdxf.new("R2000")
    mesh = doc.modelspace().add_mesh()
    vertices, faces = _indexed(polygons)
    with mesh.edit_data() as data:
        data.vertices = vertices
        data.faces = faces
    return _save(doc, path)


def _dxf_polyface(path, polygons):
    doc = ezdxf.new("R2000")
    pf = doc.modelspace().add_polyface()
    pf.append_faces([[tuple(map(float, v)) for v in poly] for poly in polygons])
    pf.optimize()
    return _save(doc, path)


def _dxf_polymesh(path, lattice):
    doc = ezdxf.new("R2000")
    m, n = lattice.shape[:2]
    pm = doc.modelspace().add_polymesh(size=(m, n))
    for a in range(m):
        for b in range(n):
            pm.set_mesh_vertex((a, b), tuple(map(float, lattice[a, b])))
    return _save(doc, path)


def _below_plane(bm, plane, min_gap=1e-6):
    xs, ys, zs = bm.centroids()
    x, y, z = np.meshgrid(xs, ys, zs, indexing="ij")
    gap = plane(x, y) - z
    assert np.min(np.abs(gap)) > min_gap  # no centroid on the plane: no tie in z
    return gap > 0


def _plane(x, y):
    # Centroid elevations 300 + 2k; the plane crosses the grid obliquely.
    return 310.3 + 0.37 * (x - 1000.0) - 0.21 * (y - 2000.0)


def test_tilted_plane_all_entity_types(tmp_path):
    """3DFACE quads, MESH, POLYFACE and POLYMESH: the analytic half-space mask."""
    bm = _grid()
    expected = _below_plane(bm, _plane)
    assert 0.2 < expected.mean() < 0.8  # the plane cuts the model
    # Lattice of 1.7 m (not the 2 m cell), offset: arbitrary triangle positions.
    lattice = _lattice(bm, _plane, 1.7, shift=(0.31, -0.17))
    quads = _quads(lattice)
    paths = {
        "3dface": _dxf_3dfaces(tmp_path / "f.dxf", quads),
        "mesh": _dxf_mesh(tmp_path / "m.dxf", quads),
        "polyface": _dxf_polyface(tmp_path / "p.dxf", quads),
        "polymesh": _dxf_polymesh(tmp_path / "g.dxf", lattice),
    }
    for kind, path in paths.items():
        np.testing.assert_array_equal(read_cave_dxf(path, bm), expected, err_msg=kind)


def test_closed_box_and_octahedron(tmp_path):
    """Closed shells: the mask is the analytic inside test (vertical faces ignored)."""
    bm = _grid()
    xs, ys, zs = bm.centroids()
    x, y, z = np.meshgrid(xs, ys, zs, indexing="ij")
    lo, hi = np.array([1004.0, 2003.0, 305.1]), np.array([1015.0, 2012.0, 321.7])
    c = [(lo[0], lo[1]), (hi[0], lo[1]), (hi[0], hi[1]), (lo[0], hi[1])]
    bottom = [(*p, lo[2]) for p in c]
    top = [(*p, hi[2]) for p in c]
    sides = [
        [bottom[i], bottom[(i + 1) % 4], top[(i + 1) % 4], top[i]] for i in range(4)
    ]
    box = [bottom[::-1], top, *sides]
    inside = (
        (x > lo[0])
        & (x < hi[0])
        & (y > lo[1])
        & (y < hi[1])
        & (z > lo[2])
        & (z < hi[2])
    )
    assert inside.any()
    np.testing.assert_array_equal(
        read_cave_dxf(_dxf_mesh(tmp_path / "b.dxf", box), bm), inside
    )
    # Octahedron |x-cx| + |y-cy| + |z-cz| < r centred on a column (cx, cy): the
    # column's ray runs through both apexes, others along its edges.
    cx, cy, cz, r = xs[5], ys[4], 313.3, 8.0
    apex = [(cx + r, cy, cz), (cx, cy + r, cz), (cx - r, cy, cz), (cx, cy - r, cz)]
    tris = []
    for i in range(4):
        a, b = apex[i], apex[(i + 1) % 4]
        tris += [[a, b, (cx, cy, cz + r)], [b, a, (cx, cy, cz - r)]]
    octa = np.abs(x - cx) + np.abs(y - cy) + np.abs(z - cz) < r
    assert octa[5, 4].sum() == 8  # the apex column: 306 .. 320
    np.testing.assert_array_equal(
        read_cave_dxf(_dxf_3dfaces(tmp_path / "o.dxf", tris), bm), octa
    )


def test_convex_polyhedron_against_scipy_hull(tmp_path):
    """A sphere-like closed polyhedron: inside = all of scipy's hull inequalities."""
    bm = _grid()
    rng = np.random.default_rng(11)
    d = rng.normal(size=(200, 3))
    pts = np.array([1012.0, 2009.0, 315.0]) + 9.0 * d / np.linalg.norm(
        d, axis=1, keepdims=True
    )
    hull = ConvexHull(pts)
    xs, ys, zs = bm.centroids()
    c = np.stack(np.meshgrid(xs, ys, zs, indexing="ij"), axis=-1)
    dist = c @ hull.equations[:, :3].T + hull.equations[:, 3]
    assert np.min(np.abs(dist)) > 1e-9  # no centroid on a facet plane
    inside = np.all(dist < 0, axis=-1)
    assert inside.sum() > 100
    path = _dxf_polyface(tmp_path / "h.dxf", pts[hull.simplices])
    np.testing.assert_array_equal(read_cave_dxf(path, bm), inside)


def _csv_surface(path):
    v = np.loadtxt(path, delimiter=",", skiprows=1, comments="#")
    return v[:, 0], v[:, 1], v[:, 2]


@pytest.mark.parametrize("source", ["surf_good.csv", "random"])
def test_agrees_with_csv_surface_reader(tmp_path, source):
    """Flat squares at the CSV's elevations over each plan cell: the two readers
    agree (surf_good.csv has a centroid exactly on the surface: not caved)."""
    bm = read_block_model_csv(DATA / "bm_massflow_good.csv")
    if source == "random":
        xs, ys, _ = bm.centroids()
        rng = np.random.default_rng(5)
        e, n = (a.ravel() for a in np.meshgrid(xs, ys, indexing="ij"))
        z = rng.uniform(195.0, 225.0, e.size)
        csv = tmp_path / "s.csv"
        csv.write_text(
            "X,Y,cave_back\n"
            + "".join(
                f"{float(a)!r},{float(b)!r},{float(c)!r}\n"
                for a, b, c in zip(e, n, z, strict=True)
            )
        )
    else:
        csv = DATA / source
        e, n, z = _csv_surface(csv)
    h = bm.cell_size_m / 2
    squares = [
        [(a - h, b - h, c), (a + h, b - h, c), (a + h, b + h, c), (a - h, b + h, c)]
        for a, b, c in zip(e, n, z, strict=True)
    ]
    mask = read_cave_dxf(_dxf_3dfaces(tmp_path / "s.dxf", squares), bm)
    np.testing.assert_array_equal(mask, read_cave_surface_csv(csv, bm))


def test_rays_through_shared_edges_and_vertices(tmp_path):
    """Triangle corners on every other centroid: rays hit vertices (valence 4 and
    8), axis-parallel edges and diagonals; each must count exactly once."""
    bm = _grid()
    lattice = _lattice(bm, _plane, 2 * bm.cell_size_m)
    q = _quads(lattice)
    flip = (np.arange(q.shape[0]) % 2).astype(bool)  # alternate the diagonal
    tris = np.concatenate(
        [
            np.where(flip[:, None, None], q[:, [0, 1, 3]], q[:, [0, 1, 2]]),
            np.where(flip[:, None, None], q[:, [1, 2, 3]], q[:, [0, 2, 3]]),
        ]
    )
    expected = _below_plane(bm, _plane)
    xs, ys, _ = bm.centroids()
    on_vertex = np.isin(xs, lattice[:, 0, 0])[:, None] & np.isin(ys, lattice[0, :, 1])
    assert on_vertex.sum() > 10 and (~on_vertex).sum() > 10
    path = _dxf_3dfaces(tmp_path / "t.dxf", tris)
    np.testing.assert_array_equal(read_cave_dxf(path, bm), expected)
    # Orientation does not matter: the same triangles listed clockwise.
    path = _dxf_3dfaces(tmp_path / "cw.dxf", tris[:, ::-1])
    np.testing.assert_array_equal(read_cave_dxf(path, bm), expected)


def test_layers(tmp_path):
    bm = _grid()
    lattice = _lattice(bm, _plane, 3.1)
    low = lattice.copy()
    low[..., 2] -= 6.0
    doc = ezdxf.new("R2000")
    msp = doc.modelspace()
    for layer, p in (("Cave_2025", lattice), ("Cave_2030", low)):
        for quad in _quads(p):
            msp.add_3dface(
                [tuple(map(float, v)) for v in quad], dxfattribs={"layer": layer}
            )
    msp.add_line((0, 0), (1, 1), dxfattribs={"layer": "Outline"})
    path = _save(doc, tmp_path / "l.dxf")
    lower = _below_plane(bm, lambda x, y: _plane(x, y) - 6.0)
    np.testing.assert_array_equal(read_cave_dxf(path, bm, layers=["cave_2030"]), lower)
    both = read_cave_dxf(path, bm, layers=["CAVE_2025", "Cave_2030"])
    np.testing.assert_array_equal(both, _below_plane(bm, _plane) & ~lower)  # 2 hits
    with pytest.raises(InputError, match=r"unknown layer\(s\) 'Cave2030'.*'Cave_2025'"):
        read_cave_dxf(path, bm, layers=["Cave2030"])
    with pytest.raises(InputError, match="no face entities .* on layer.*found: 1 LINE"):
        read_cave_dxf(path, bm, layers=["Outline"])


def test_broken_files(tmp_path):
    bm = _grid()
    with pytest.raises(InputError, match="cannot read the cave DXF"):
        read_cave_dxf(tmp_path / "absent.dxf", bm)
    with pytest.raises(InputError, match="not a DXF") as info:
        read_cave_dxf(DATA / "cave_not_dxf.dxf", bm)
    assert str(info.value).startswith(str(DATA / "cave_not_dxf.dxf"))
    cut = tmp_path / "cut.dxf"
    text = (DATA / "cave_nan.dxf").read_text()
    cut.write_text(text[: len(text) // 2])
    with pytest.raises(InputError, match="not a valid DXF file .*truncated"):
        read_cave_dxf(cut, bm)
    with pytest.raises(InputError, match=r"non-finite coordinate in 3DFACE .*handle"):
        read_cave_dxf(DATA / "cave_nan.dxf", bm)
    doc = ezdxf.new("R2000")
    doc.modelspace().add_line((0, 0), (1, 1))
    doc.modelspace().add_circle((0, 0), 3)
    doc.modelspace().add_circle((0, 0), 4)
    with pytest.raises(InputError, match="no face entities.*found: 2 CIRCLE, 1 LINE"):
        read_cave_dxf(_save(doc, tmp_path / "lines.dxf"), bm)
    # A surface in local mine coordinates, the model in another grid: extents shown.
    lattice = _lattice(bm, _plane, 3.0, shift=(-50_000.0, 0.0))
    path = _dxf_3dfaces(tmp_path / "far.dxf", _quads(lattice))
    with pytest.raises(InputError, match=r"no cell .* caved: the faces span E -49"):
        read_cave_dxf(path, bm)
    vertical = [[(1001, 2001, 290), (1010, 2001, 290), (1010, 2001, 400)]]
    with pytest.raises(InputError, match="no cell"):
        read_cave_dxf(_dxf_3dfaces(tmp_path / "v.dxf", vertical), bm)


def test_ngons_and_concave_quads(tmp_path):
    """A hexagon (ear-clipped) and concave quads (dart shapes, reflex corner first
    or second) on the tilted plane: inside the outline in plan (matplotlib's
    point-in-polygon) and below the plane. (For planar faces the parity rule gives
    this whatever the split; the test checks that no part is lost or doubled.)"""
    from matplotlib.path import Path as Outline

    bm = _grid()
    xs, ys, _ = bm.centroids()
    cx, cy = 1012.1, 2009.3  # off the centroid lattice: no centre on an outline
    angle = np.linspace(0.0, 2 * np.pi, 7)[:-1] + 0.2
    hexagon = np.stack([cx + 9.0 * np.cos(angle), cy + 7.0 * np.sin(angle)], -1)
    dart = np.array(
        [[cx, cy], [cx + 10.3, cy - 8.1], [cx + 0.7, cy + 9.2], [cx - 9.6, cy - 7.7]]
    )
    shapes = {"hexagon": hexagon, "dart0": dart, "dart1": np.roll(dart, 1, axis=0)}
    px, py = (a.ravel() for a in np.meshgrid(xs, ys, indexing="ij"))
    for name, outline in shapes.items():
        polygon = np.column_stack([outline, _plane(outline[:, 0], outline[:, 1])])
        inside = Outline(outline).contains_points(np.column_stack([px, py]))
        expected = (
            _below_plane(bm, _plane) & inside.reshape(xs.size, ys.size)[..., None]
        )
        assert expected.any() and not expected.all()
        mesh = read_cave_dxf(_dxf_mesh(tmp_path / f"{name}.dxf", [polygon]), bm)
        np.testing.assert_array_equal(mesh, expected, err_msg=name)


def test_block_references_are_expanded(tmp_path):
    """A plane stored in a block, in the block's own coordinates, referenced by a
    rotated, scaled, translated INSERT (itself inside another block): the mask
    equals the analytic world-coordinate plane's."""
    bm = _grid()
    expected = _below_plane(bm, _plane)
    world = _quads(_lattice(bm, _plane, 1.7, shift=(0.31, -0.17)))
    ins, s = np.array([1010.0, 2005.0, 290.0]), 2.0
    # INSERT maps local -> world as ins + s * Rz(90) @ local; invert it here
    d = (world - ins) / s
    local = np.stack([d[..., 1], -d[..., 0], d[..., 2]], axis=-1)
    doc = ezdxf.new("R2000")
    inner = doc.blocks.new("CAVE_PLANE")
    for q in local:
        inner.add_3dface([tuple(map(float, v)) for v in q])
    outer = doc.blocks.new("CAVE_WRAP")
    outer.add_blockref("CAVE_PLANE", (0.0, 0.0, 0.0))  # nested, identity
    doc.modelspace().add_blockref(
        "CAVE_WRAP",
        tuple(map(float, ins)),
        dxfattribs={"xscale": s, "yscale": s, "zscale": s, "rotation": 90.0,
                    "layer": "CAVE"},
    )  # fmt: skip
    path = _save(doc, tmp_path / "blocks.dxf")
    # rounding of the inverse transform moves vertices by ~1e-13 m: no centroid
    # is that close to the plane (min gap asserted in _below_plane is 1e-6 m)
    np.testing.assert_array_equal(read_cave_dxf(path, bm), expected)
    np.testing.assert_array_equal(read_cave_dxf(path, bm, layers=["cave"]), expected)
