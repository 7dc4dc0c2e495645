"""Input reading speed: the block model CSV (fast path vs the per-cell reference
path, same process, same file) and the DXF cave shape (ezdxf parsing and the
crossing count timed apart).

Run: python benchmarks/io.py [--small] [--blocks N] [--triangles T]
Synthetic files are written to a temporary folder and deleted afterwards.
"""

import argparse
import tempfile
import time
import types
from pathlib import Path

import numpy as np

from jaxcave.io import BlockModelTable, read_block_model_csv, read_cave_dxf
from jaxcave.io._cave_dxf import cave_mask


def write_block_model(path: Path, n_blocks: int, seed: int = 0) -> tuple[int, ...]:
    """A MassFlow-style block CSV (10 m cells, shuffled rows, 4 decimals)."""
    nz = 40
    side = max(1, int(round(np.sqrt(n_blocks / nz))))
    shape = (side, max(1, n_blocks // (side * nz)), nz)
    rng = np.random.default_rng(seed)
    i, j, k = rng.permutation(np.indices(shape).reshape(3, -1).T).T
    n = i.size
    cols = {
        "Easting": 1225.0 + 10.0 * i,
        "Northing": -1658.0 + 10.0 * j,
        "Elevation": 205.0 + 10.0 * k,
        "SolidsDen": rng.uniform(2.5, 2.9, n),
        "UCS": rng.uniform(50e3, 150e3, n),
        "CU_PCT": rng.gamma(2.0, 0.3, n),
        "AU_GT": rng.gamma(1.5, 0.2, n),
    }
    rock = rng.choice(np.array(["ORE", "WASTE", "CAP"]), n)
    header = [*cols, "Rock"]
    fmt = ["%.1f", "%.1f", "%.1f", "%.4f", "%.1f", "%.5f", "%.5f", "%s"]
    table = np.empty((n, len(header)), dtype=object)
    for c, v in enumerate(cols.values()):
        table[:, c] = v
    table[:, -1] = rock
    np.savetxt(
        path, table, fmt=fmt, delimiter=",", header=",".join(header), comments=""
    )
    return shape


def bench_block_model(n_blocks: int, repeats: int) -> None:
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "blocks.csv"
        shape = write_block_model(path, n_blocks)
        n = int(np.prod(shape))
        size_mb = path.stat().st_size / 1e6
        times = {}
        for slow in (False, True):
            runs = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                bm = read_block_model_csv(path, _slow=slow)
                runs.append(time.perf_counter() - t0)
            assert bm.shape == shape
            times[slow] = min(runs)
    print(f"block model CSV: {n:,} blocks {shape}, 8 columns, {size_mb:.1f} MB")
    print(f"{'path':<22}{'best s':>9}{'blocks/s':>14}")
    for slow, label in ((False, "fast (loadtxt)"), (True, "reference (per cell)")):
        print(f"{label:<22}{times[slow]:>9.3f}{n / times[slow]:>14,.0f}")
    print(f"speed-up: {times[True] / times[False]:.1f}x (best of {repeats})")


def _surface(n_triangles: int, bm: BlockModelTable) -> np.ndarray:
    """A wavy cave back over the model's plan (+1 cell), as triangles."""
    xs, ys, zs = bm.centroids()
    m = max(2, int(np.sqrt(n_triangles / 2)) + 1)
    gx = np.linspace(xs[0] - 10.0, xs[-1] + 10.0, m)
    gy = np.linspace(ys[0] - 10.0, ys[-1] + 10.0, m)
    x, y = np.meshgrid(gx, gy, indexing="ij")
    mid, amp = 0.5 * (zs[0] + zs[-1]), 0.3 * (zs[-1] - zs[0])
    z = mid + amp * np.sin(x / 97.0) * np.cos(y / 61.0)
    p = np.stack([x, y, z], axis=-1)
    q = np.stack([p[:-1, :-1], p[1:, :-1], p[1:, 1:], p[:-1, 1:]], 2).reshape(-1, 4, 3)
    return np.concatenate([q[:, [0, 1, 2]], q[:, [0, 2, 3]]])


def bench_dxf(n_triangles: int, shape: tuple[int, int, int]) -> None:
    import ezdxf

    empty = types.MappingProxyType({})
    bm = BlockModelTable(
        origin_m=(1000.0, 2000.0, 0.0),
        cell_size_m=2.0,
        shape=shape,
        attributes=empty,
        codes=empty,
    )
    tri = _surface(n_triangles, bm)
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "cave.dxf"
        doc = ezdxf.new("R2000")
        mesh = doc.modelspace().add_mesh()
        vertices, index = np.unique(tri.reshape(-1, 3), axis=0, return_inverse=True)
        with mesh.edit_data() as data:
            data.vertices = [tuple(v) for v in vertices.tolist()]
            data.faces = [tuple(f) for f in index.reshape(-1, 3).tolist()]
        doc.saveas(path)
        t0 = time.perf_counter()
        mask = read_cave_dxf(path, bm)
        total = time.perf_counter() - t0
    t0 = time.perf_counter()
    again = cave_mask(tri, bm)
    count = time.perf_counter() - t0
    assert np.array_equal(mask, again)
    cells = int(np.prod(shape))
    print(
        f"DXF cave surface: {tri.shape[0]:,} triangles (one MESH) over "
        f"{shape[0]} x {shape[1]} x {shape[2]} cells"
    )
    print(f"  read_cave_dxf total     {total:8.3f} s")
    print(f"  crossing count only     {count:8.3f} s  ({cells / count:,.0f} cells/s)")
    print(f"  ezdxf parse + faces     {total - count:8.3f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--small", action="store_true", help="a quick run (~5 s)")
    parser.add_argument("--blocks", type=int, default=None)
    parser.add_argument("--triangles", type=int, default=None)
    args = parser.parse_args()
    start = time.perf_counter()
    blocks = args.blocks or (50_000 if args.small else 500_000)
    triangles = args.triangles or (10_000 if args.small else 100_000)
    shape = (40, 50, 100) if args.small else (145, 205, 400)
    bench_block_model(blocks, repeats=3 if args.small else 2)
    print()
    bench_dxf(triangles, shape)
    print(f"\nran in {time.perf_counter() - start:.1f} s")


if __name__ == "__main__":
    main()
