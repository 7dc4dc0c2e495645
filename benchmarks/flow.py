"""Speed and memory of the gravity-flow automaton against a sequential compiled C loop.

python benchmarks/flow.py            # mine grid 145 x 205 x 400, 107 drawpoints,
                                     # n = 4, m = 0, threshold 1: 200 k cells, one
                                     # replicate; 32 x 20 k cells ensembles; memory
python benchmarks/flow.py --full     # + the 1 M cell rows and the JAX ensemble
python benchmarks/flow.py --small    # 60 x 60 x 120, 9 drawpoints (quick check)
python benchmarks/flow.py --json out.json --markdown docs/generated/flow_benchmark.md
python benchmarks/flow.py --from-json out.json --markdown table.md   # render only

Rows: one replicate for each backend (native, jax) x order (sequential, sweep) x
score (on, off), FlowParams.order and .score set explicitly in every row; ensembles
of 32 replicates (native: sequential with the score on 1 and 2 threads, without it,
and the sweep order) beside k C loops run at once in threads (k = 2, all cores), the
bound of any k-thread ensemble against one C loop on this machine's memory.

The baseline is benchmarks/flow_baseline.c (cc -O3 -march=native, built into
benchmarks/_build/): a plain C loop of the same rule in the sequential order that
prefetches its candidate rows a few levels up; each run measures 0, 2, 3 and 4 levels
(alternated) and takes the fastest of 2, 3 and 4 as the run's baseline (--ahead to fix
one). Every ratio is taken within this process: each of our runs is bracketed by runs
of the C loop on the same work and divided by their mean rate (the load of a shared
machine drifts); the JSON records the load average before and after. Rates are void
moves per second; compile (trace + XLA) time is reported apart from run time. Memory
rows run each case in a fresh child process and report its peak resident memory minus
that of the same process before the run (the block model and jax loaded), per
replicate, and as a multiple of the int32 grid. float32 (JAX's default).
"""

from __future__ import annotations

import argparse
import ctypes
import json
import os
import pathlib
import platform
import shlex
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np

from jaxcave import flow
from jaxcave.flow._simulate import _period_donated, _run_period_jit, _split
from jaxcave.flow._state import batch_states

HERE = pathlib.Path(__file__).resolve().parent
MINE = dict(shape=(145, 205, 400), n_dp=107)
SMALL = dict(shape=(60, 60, 120), n_dp=9)


def build_c(name="flow_baseline"):
    # benchmarks/_build/ is ours (mode 0700), next to the sources
    out = HERE / "_build"
    out.mkdir(exist_ok=True, mode=0o700)
    so = out / f"{name}.so"
    src = HERE / f"{name}.c"
    if not so.exists() or so.stat().st_mtime < src.stat().st_mtime:
        cmd = ["cc", "-O3", "-march=native", "-shared", "-fPIC", str(src)]
        subprocess.run([*cmd, "-o", str(so), "-lm"], check=True)
    lib = ctypes.CDLL(str(so))
    if name == "flow_baseline":
        lib.flow_draw.restype = ctypes.c_longlong
    return lib


def latency(grid_bytes, repeat=3):
    """ns per random access over a grid-sized buffer: dependent (a chain, as the
    moves of one void) and independent (8 interleaved chains), 4 KB / huge pages."""
    lib = build_c("mem_latency")
    rows = []
    for huge in (0, 1):
        out = np.zeros(2)
        best = [np.inf, np.inf]
        for _ in range(repeat):
            lib.mem_latency(
                ctypes.c_int64(grid_bytes),
                ctypes.c_int(huge),
                ctypes.c_int64(4_000_000),
                out.ctypes.data_as(ctypes.c_void_p),
            )
            best = [min(best[0], out[0]), min(best[1], out[1])]
        rows.append(
            dict(
                case=f"random access, {grid_bytes / 1e6:.0f} MB, "
                + ("huge pages" if huge else "4 KB pages"),
                dependent_ns=best[0],
                independent_ns=best[1],
                bandwidth_GBps=64 / best[1],
            )
        )
    return rows


def scenario(shape, n_dp):
    nx, ny, nz = shape
    mat = np.zeros((nx, ny, nz), np.int32)
    d50 = np.full(mat.shape, 0.7, np.float32)
    bm = flow.BlockModel(mat, 2700.0, d50, cell_size=2.0, n_materials=2)
    gx = int(np.ceil(np.sqrt(n_dp * nx / ny)))
    gy = int(np.ceil(n_dp / gx))
    xs = np.linspace(6, nx - 7, gx).round().astype(int)
    ys = np.linspace(6, ny - 7, gy).round().astype(int)
    cells = [(int(x), int(y), 0) for x in xs for y in ys][:n_dp]
    return bm, flow.Drawpoints([f"DP{i:03d}" for i in range(n_dp)], cells)


PARAMS = dict(n=4.0, m=0.0)


# how many levels above the void the C loop prefetches its candidate rows. main()
# measures 0, 2, 3 and 4 on the run's grid, alternated, and makes the fastest of 2, 3
# and 4 (by median) the baseline of the run, unless --ahead (or FLOW_BASELINE_AHEAD)
# names one
C_AHEAD = int(os.environ.get("FLOW_BASELINE_AHEAD", "3"))


def run_c(lib, st0, cells_per_dp, seed=12345, ahead=None):
    g = st0.geometry
    grid = np.array(st0.grid, np.int32)
    d50 = (np.array(st0.parcel_d50, np.float64) ** (-PARAMS["m"])).astype(np.float32)
    dp = np.array(st0.dp_cells[:, 0], np.int32)
    drawn = ctypes.c_int64(0)
    t0, p0 = time.perf_counter(), time.process_time()
    moves = lib.flow_draw(
        grid.ctypes.data_as(ctypes.c_void_p),
        d50.ctypes.data_as(ctypes.c_void_p),
        g.sx,
        g.sy,
        dp.ctypes.data_as(ctypes.c_void_p),
        g.n_drawpoints,
        cells_per_dp,
        ctypes.c_double(PARAMS["n"]),
        ctypes.c_double(PARAMS["m"]),
        ctypes.c_uint64(seed),
        ctypes.byref(drawn),
        ctypes.c_int(C_AHEAD if ahead is None else ahead),
    )
    return dict(
        run_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - p0,
        moves=int(moves),
        cells=drawn.value,
    )


def run_c_parallel(lib, st0, cells_per_dp, k):
    """``k`` C loops at once, in threads (ctypes releases the GIL), each on its own
    copy of the grid: how the machine's cores scale on this latency-bound work, the
    most any k-thread ensemble can gain over one C loop."""
    import threading

    out = [None] * k

    def one(i):
        out[i] = run_c(lib, st0, cells_per_dp, seed=12345 + i)

    th = [threading.Thread(target=one, args=(i,)) for i in range(k)]
    t0 = time.perf_counter()
    for t in th:
        t.start()
    for t in th:
        t.join()
    wall = time.perf_counter() - t0
    return dict(
        run_s=wall,
        cpu_s=sum(o["cpu_s"] for o in out),
        moves=sum(o["moves"] for o in out),
        cells=sum(o["cells"] for o in out),
    )


def _compiled_period(st, tonnes, p, key, backend, batched):
    """The period as simulate()/simulate_ensemble() run it on their own states
    (donated: updated in place), compiled; returns (compiled, compile seconds)."""
    mine, kept = _split(st)
    keep = (kept, tonnes, p, key, backend, batched)
    t0 = time.perf_counter()
    comp = _period_donated.lower(keep, mine).compile()
    return comp, keep, time.perf_counter() - t0


def run_one(bm, dps, cells_per_dp, backend, *, order, score, periods=1):
    """One replicate, ``periods`` periods of the same tonnes, as simulate() runs a
    fresh state (its buffers donated to each period), in processing order ``order``
    (``"sequential"`` is the C loop's); ``score``: ``FlowParams.score`` (the C loop
    keeps no score)."""
    p = flow.FlowParams(**PARAMS, order=order, score=score)
    t_cell = float(bm.cell_tonnes[0, 0, 0])
    per = cells_per_dp // periods
    # a margin: owed tonnes are float32 here, and over ~10^4 cells per drawpoint
    # their rounding can let a drawpoint draw a cell or two more than scheduled
    st = flow.init_state(bm, dps, log_capacity=len(dps) * (per * periods + 16) + 8)
    tonnes = jnp.full((len(dps),), per * t_cell, jnp.float32)
    key = jax.random.key(0)
    comp, keep, t_compile = _compiled_period(st, tonnes, p, key, backend, False)
    mine = _split(st)[0]
    del st
    moves = cells = 0
    t0, p0 = time.perf_counter(), time.process_time()
    for _ in range(periods):
        mine, rec = comp(keep, mine)
        moves += int(rec.moves)
        cells += int(rec.cells.sum())
    return dict(
        compile_s=t_compile,
        run_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - p0,
        moves=moves,
        cells=cells,
    )


def run_ensemble(bm, dps, cells_per_dp, R, backend, *, order, score):
    """R replicates in one batched call, as simulate_ensemble() runs fresh states
    (one copy of the parcel tables, per-replicate buffers donated)."""
    p = flow.FlowParams(**PARAMS, order=order, score=score)
    t_cell = float(bm.cell_tonnes[0, 0, 0])
    st0 = flow.init_state(bm, dps, log_capacity=len(dps) * cells_per_dp + 8)
    states = batch_states(st0, R)
    del st0
    tonnes = jnp.full((len(dps),), cells_per_dp * t_cell, jnp.float32)
    keys = jax.random.split(jax.random.key(1), R)
    comp, keep, t_compile = _compiled_period(states, tonnes, p, keys, backend, True)
    mine = _split(states)[0]
    del states
    t0, p0 = time.perf_counter(), time.process_time()
    _, rec = comp(keep, mine)
    moves = int(rec.moves.sum())
    return dict(
        compile_s=t_compile,
        run_s=time.perf_counter() - t0,
        cpu_s=time.process_time() - p0,
        moves=moves,
        cells=int(rec.cells.sum()),
    )


def bracketed(lib, st0, cells_per_dp, fn, c_before, reps=1):
    """Run ``fn``, then the C loop; the ratio is to the mean C rate around it."""
    res = fn()
    c_after = run_c(lib, st0, cells_per_dp)
    c_rate = 0.5 * (
        c_before["moves"] / c_before["run_s"] + c_after["moves"] / c_after["run_s"]
    )
    c_cpu = 0.5 * (
        c_before["moves"] / c_before["cpu_s"] + c_after["moves"] / c_after["cpu_s"]
    )
    res["rate"] = res["moves"] / res["run_s"]
    res["vs_c"] = res["rate"] / c_rate / reps
    # the same ratio in CPU time (less sensitive to other jobs on a shared machine;
    # for threaded batches it is the work per move, not the throughput)
    res["vs_c_cpu"] = res["moves"] / res["cpu_s"] / c_cpu / reps
    return res, c_after


def rss(field: str) -> int:
    """VmRSS (now) or VmHWM (peak since the last reset) of this process, bytes."""
    for line in open("/proc/self/status"):
        if line.startswith(field + ":"):
            return int(line.split()[1]) * 1024
    raise RuntimeError(field)


def memory_child(case: str, shape, n_dp, cells_per_dp, R, backend):
    """Peak RSS (bytes) of a fresh process running one case, minus its RSS before
    the case (block model built, jax and the kernel loaded)."""
    code = (
        "import sys, json, gc; sys.argv = ['x'];"
        "import benchmarks.flow as b; import jax, jax.numpy as jnp;"
        f"bm, dps = b.scenario({tuple(shape)!r}, {n_dp});"
        "from jaxcave import flow; flow.native_available();"
        "gc.collect(); r0 = b.rss('VmRSS');"
        "open('/proc/self/clear_refs', 'w').write('5');"  # reset the peak (VmHWM)
        + (
            f"b.run_one(bm, dps, {cells_per_dp}, {backend!r}, periods=2, "
            "order='sequential', score=False)"
            if case == "one"
            else f"b.run_ensemble(bm, dps, {cells_per_dp}, {R}, {backend!r}, "
            "order='sequential', score=True)"
        )
        + ";print(json.dumps([r0, b.rss('VmHWM')]))"
    )
    env = dict(os.environ, PYTHONPATH=str(HERE.parent))
    out = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, env=env
    )
    if out.returncode != 0:
        raise RuntimeError(out.stderr[-2000:])
    r0, r1 = json.loads(out.stdout.strip().splitlines()[-1])
    return r1 - r0


def profile(bm, dps, cells_per_dp, backend, top=12, order="sequential", score=True):
    """Where one period's time goes, from JAX's profiler (XLA:CPU thunk events):
    ns per void move by operation, and the share of the whole call."""
    import collections
    import glob
    import tempfile

    p = flow.FlowParams(**PARAMS, order=order, score=score)
    t_cell = float(bm.cell_tonnes[0, 0, 0])
    st = flow.init_state(bm, dps, log_capacity=len(dps) * cells_per_dp + 8)
    tonnes = jnp.full((len(dps),), cells_per_dp * t_cell, jnp.float32)
    key = jax.random.key(0)
    jax.block_until_ready(_run_period_jit(st, tonnes, p, key=key, backend=backend))
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            t0 = time.perf_counter()
            _, rec = _run_period_jit(st, tonnes, p, key=key, backend=backend)
            jax.block_until_ready(rec)
            wall = time.perf_counter() - t0
        f = sorted(glob.glob(d + "/**/*.xplane.pb", recursive=True))[-1]
        data = jax.profiler.ProfileData.from_file(f)
        ops = collections.Counter()
        for plane in data.planes:
            for line in plane.lines:
                if "XLAEigen" not in line.name and "XLAPjRt" not in line.name:
                    continue
                for ev in line.events:
                    if not ev.name.startswith("ThunkExecutor"):
                        ops[ev.name] += ev.duration_ns
    moves = int(rec.moves)
    rows = [
        dict(
            case=f"profile, {backend}, {name}",
            ns_per_move=ns / moves,
            share=ns / 1e9 / wall,
        )
        for name, ns in ops.most_common(top)
    ]
    print(
        f"\nprofile of one period, {backend}: {moves:,} moves in {wall:.2f} s "
        f"({wall / moves * 1e9:.0f} ns per move); by XLA operation:"
    )
    for r in rows:
        print(f"  {r['case']:<60}{r['ns_per_move']:8.1f} ns/move {r['share']:6.1%}")
    return rows


def _machine():
    """The processor's model name and core count, as the docs quote the machine."""
    name = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{name}, {os.cpu_count()} cores"


def _commit():
    """HEAD of the checkout this script runs from, '+dirty' if it has changes."""
    git = ["git", "-C", str(HERE.parent)]
    try:
        head = subprocess.run(
            [*git, "rev-parse", "--short=12", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            [*git, "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def _load():
    """The 1, 5 and 15 minute load averages (the machine may be shared)."""
    return list(os.getloadavg())


def _x(r):
    return f"{r:.2f}x"


def _range(v, fmt="{:.2f}"):
    lo, hi = min(v), max(v)
    return (
        fmt.format(lo)
        if fmt.format(lo) == fmt.format(hi)
        else (fmt.format(lo) + "-" + fmt.format(hi))
    )


def _write_markdown(path: pathlib.Path, result) -> None:
    """The generated table, and beside it the JSON it was rendered from, which
    ``python -m jaxcave._docs check`` re-renders to catch a hand edit."""
    path.write_text(markdown(result))
    path.with_suffix(".json").write_text(json.dumps(result, indent=1) + "\n")


def markdown(result) -> str:
    """The benchmark's tables as markdown, from the JSON this script writes
    (``--json``): one row per case (repeats as ranges), with the command, machine,
    date, commit and load average of the run. For docs/generated/."""
    info, rows = result["info"], result["rows"]
    by = {}
    for r in rows:
        by.setdefault((r.get("group"), r["case"]), []).append(r)
    load = info.get("load_before"), info.get("load_after")
    out = [
        "<!-- generated by `python benchmarks/flow.py --markdown` from its JSON; "
        "do not edit by hand -->",
        "",
        f"Command: `{info['command']}`  ",
        f"Machine: {info['machine']}; jax {info['jax']}; {info.get('note') or ''}  ",
        f"Date: {info['date']}; commit `{info['commit']}`; load average (1, 5, 15 "
        f"min) {' '.join(f'{x:.2f}' for x in load[0])} before, "
        f"{' '.join(f'{x:.2f}' for x in load[1])} after  ",
        f"Work: grid {' x '.join(map(str, info['grid']))} cells, "
        f"{info['drawpoints']} drawpoints, n = {info['params']['n']:g}, "
        f"m = {info['params']['m']:g}, threshold {info['threshold']}, "
        f"{info['dtype']}. Baseline: `benchmarks/flow_baseline.c` (a plain C loop of "
        f"the same rule, sequential order, prefetching the candidate rows "
        f"{info['c_ahead']} levels up), run before and after each row in the same "
        "process; a ratio is the row's rate over the mean rate of those two C runs.",
        "",
    ]
    one = [k for k in by if k[0] == "one"]
    if one:
        out += [
            "| kernel | order | score | cells | run s | M moves/s | vs C loop | "
            "vs C loop, CPU time | compile s |",
            "|---|---|---|---:|---:|---:|---:|---:|---:|",
        ]
        for k in one:
            v = by[k]
            r0 = v[0]
            out.append(
                f"| {r0['backend']} | {r0['order']} | "
                f"{'on' if r0['score'] else 'off'} | {r0['cells']:,} | "
                f"{_range([r['run_s'] for r in v])} | "
                f"{_range([r['moves'] / r['run_s'] / 1e6 for r in v])} | "
                f"**{_range([r['vs_c'] for r in v])}x** | "
                f"{_range([r['vs_c_cpu'] for r in v])}x | "
                f"{_range([r['compile_s'] for r in v])} |"
            )
        c = [r for r in rows if r.get("group") == "c"]
        if c:
            rates = [r["moves"] / r["run_s"] / 1e6 for r in c]
            out += ["", f"C loop: {_range(rates, '{:.1f}')} M moves/s, {len(c)} runs."]
    ens = [k for k in by if k[0] in ("parallel", "ensemble")]
    if ens:
        out += [
            "",
            "| ensemble | order | score | threads | cells per replicate | run s | "
            "replicates x moves / s, M | vs one C loop |",
            "|---|---|---|---:|---:|---:|---:|---:|",
        ]
        for k in ens:
            v = by[k]
            r0 = v[0]
            what = (
                f"{r0['k']} C loops at once"
                if r0["group"] == "parallel"
                else f"{r0['backend']}, {r0['R']} replicates"
            )
            sc = "-" if r0["group"] == "parallel" else "on" if r0["score"] else "off"
            out.append(
                f"| {what} | {r0.get('order', 'sequential')} | "
                f"{sc} | {r0['threads']} | "
                f"{r0['cells_each']:,} | {_range([r['run_s'] for r in v])} | "
                f"{_range([r['moves'] / r['run_s'] / 1e6 for r in v])} | "
                f"**{_range([r['vs_c'] for r in v])}x** |"
            )
    ah = [r for r in rows if r.get("group") == "c_ahead"]
    if ah:
        out += ["", "C loop prefetch distance (levels up; 0 = none), M moves/s: "]
        d = {}
        for r in ah:
            d.setdefault(r["ahead"], []).append(r["moves"] / r["run_s"] / 1e6)
        out[-1] += (
            "; ".join(
                f"{a}: {_range(v, '{:.1f}')} (median {np.median(v):.1f})"
                for a, v in sorted(d.items())
            )
            + f" ({ah[0]['cells']:,} cells each, alternated)."
        )
    lat = [r for r in rows if r.get("group") == "latency"]
    if lat:
        out += [""] + [
            f"{r['case']}: dependent {r['dependent_ns']:.0f} ns, independent "
            f"{r['independent_ns']:.1f} ns per line.  "
            for r in lat
        ]
    mem = [r for r in rows if r.get("group") == "memory"]
    for r in mem:
        if "grids" in r:
            out.append(
                f"{r['case']}: peak {r['peak_bytes'] / 1e9:.2f} GB above the loaded "
                f"process ({r['grids']:.1f}x the int32 grid).  "
            )
        else:
            out.append(
                f"{r['case']}: {r['per_replicate_bytes'] / 1e9:.3f} GB = "
                f"{r['per_replicate_grids']:.2f}x the int32 grid.  "
            )
    return "\n".join(out).rstrip() + "\n"


def main():
    global C_AHEAD  # the run's baseline, chosen below
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--full", action="store_true", help="add the 1 M cell row")
    ap.add_argument("--small", action="store_true", help="a small grid (quick)")
    ap.add_argument("--json", type=pathlib.Path, help="write the rows to this file")
    ap.add_argument(
        "--markdown", type=pathlib.Path, help="write the tables as markdown here"
    )
    ap.add_argument(
        "--from-json",
        type=pathlib.Path,
        help="run nothing: render --markdown from this JSON",
    )
    ap.add_argument("--note", default="", help="a line on the machine's state")
    ap.add_argument(
        "--ahead",
        type=int,
        default=None,
        help="the C loop's prefetch distance (default: the fastest of 2, 3, 4)",
    )
    ap.add_argument("--repeat", type=int, default=1, help="repeat each row")
    ap.add_argument(
        "--cells",
        type=int,
        default=None,
        help="cells per drawpoint of the one-replicate rows (default 1870: 200 k)",
    )
    ap.add_argument(
        "--ens-cells",
        type=int,
        default=None,
        help="cells per drawpoint of each ensemble replicate (default 187: 20 k)",
    )
    ap.add_argument("--no-jax", action="store_true", help="skip the JAX kernel")
    ap.add_argument("--no-memory", action="store_true", help="skip the memory rows")
    ap.add_argument(
        "--latency", action="store_true", help="only the memory latency rows"
    )
    ap.add_argument(
        "--profile", action="store_true", help="only the per-operation profiles"
    )
    args = ap.parse_args()
    if args.from_json:
        if not args.markdown:
            ap.error("--from-json needs --markdown")
        _write_markdown(args.markdown, json.loads(args.from_json.read_text()))
        return
    sc = SMALL if args.small else MINE
    one_cells = [600] if args.small else [1870] + ([9346] if args.full else [])
    ens_cells, R = (100, 32) if args.small else (187, 32)  # 107 x 187 = 20 k cells
    if args.cells:
        one_cells = [args.cells]
    if args.ens_cells:
        ens_cells = args.ens_cells
    lib = build_c()
    native = flow.native_available()
    cores = os.cpu_count() or 1
    info = dict(
        command="python " + shlex.join(["benchmarks/flow.py", *sys.argv[1:]]),
        date=time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        commit=_commit(),
        machine=_machine(),
        note=args.note,
        load_before=_load(),
        jax=jax.__version__,
        cores=cores,
        grid=sc["shape"],
        drawpoints=sc["n_dp"],
        params=PARAMS,
        threshold=1,
        dtype="float32",
        native=native,
        c_ahead=C_AHEAD,
    )
    print(json.dumps(info))
    bm, dps = scenario(sc["shape"], sc["n_dp"])
    st0 = flow.init_state(bm, dps, log_capacity=8)
    g = st0.geometry
    grid_bytes = 4 * g.size
    rows = []

    def save():
        info["load_after"] = _load()
        result = dict(info=info, rows=rows)
        if args.json:
            args.json.parent.mkdir(parents=True, exist_ok=True)
            args.json.write_text(json.dumps(result, indent=1))
        if args.markdown:
            args.markdown.parent.mkdir(parents=True, exist_ok=True)
            _write_markdown(args.markdown, result)

    lat = latency(grid_bytes)
    for row in lat:
        row["group"] = "latency"
        print(
            f"{row['case']:<52} dependent {row['dependent_ns']:6.1f} ns, "
            f"independent {row['independent_ns']:5.1f} ns "
            f"({row['bandwidth_GBps']:.1f} GB/s of cache lines)"
        )
    rows += lat
    if args.latency:
        return save()
    if args.profile:
        for b in ["native"] * native + ["jax"]:
            for order in ("sequential", "sweep"):
                rows += profile(
                    bm, dps, 20 if not args.small else 50, b, order=order, score=True
                )
        return save()

    # the C loop's prefetch distance: 0 (none), 2, 3, 4 levels, alternated
    ahead_cells = min(100 if args.small else 300, one_cells[0])
    for _ in range(3):
        for a in (0, 2, 3, 4):
            r = run_c(lib, st0, ahead_cells, ahead=a)
            rows.append(
                dict(group="c_ahead", case=f"C loop, prefetch {a} up", ahead=a, **r)
            )
    rates = {
        a: [
            r["moves"] / r["run_s"] / 1e6
            for r in rows
            if r.get("ahead") == a and r["group"] == "c_ahead"
        ]
        for a in (0, 2, 3, 4)
    }
    print(
        "C loop prefetch distance, M moves/s:",
        {a: [round(x, 1) for x in v] for a, v in rates.items()},
    )
    if args.ahead is not None:
        C_AHEAD = args.ahead
    elif "FLOW_BASELINE_AHEAD" not in os.environ:
        C_AHEAD = max((2, 3, 4), key=lambda a: float(np.median(rates[a])))
    info["c_ahead"] = C_AHEAD
    print(f"baseline: the C loop prefetching {C_AHEAD} levels up")

    def show(row):
        rows.append(row)
        print(
            f"{row['case']:<60}{row.get('compile_s', float('nan')):9.2f}"
            f"{row['run_s']:9.2f}{row['cells']:11,}{row['moves']:14,}"
            f"{row['moves'] / row['run_s'] / 1e6:9.2f}{row.get('vs_c', 1.0):7.2f}"
            f"{row.get('vs_c_cpu', 1.0):9.2f}",
            flush=True,
        )

    print(f"{'case':<60}{'compile':>9}{'run s':>9}{'cells':>11}{'moves':>14}"
          f"{'Mmove/s':>9}{'vs C':>7}{'vs C cpu':>9}")  # fmt: skip
    # one replicate: each backend x order x score, every row between two C runs
    cases = [
        (b, order, score)
        for b in ["native"] * native + ["jax"] * (not args.no_jax)
        for order in ("sequential", "sweep")
        for score in (True, False)
    ]
    for cpd in one_cells:
        n = g.n_drawpoints * cpd
        c = run_c(lib, st0, cpd)
        show(dict(group="c", case=f"C loop, one replicate, {n:,} cells", **c))
        for _ in range(args.repeat):
            for b, order, score in cases:
                if b == "jax" and cpd > 2000 and order == "sweep":
                    continue  # 1 M cells: JAX sweep takes minutes
                r, c = bracketed(
                    lib,
                    st0,
                    cpd,
                    lambda b=b, cpd=cpd, o=order, s=score: run_one(
                        bm, dps, cpd, b, order=o, score=s
                    ),
                    c,
                )
                what = f"{order}, score {'on' if score else 'off'}"
                show(
                    dict(
                        group="one",
                        case=f"{b} ({what}), one replicate, {n:,} cells",
                        backend=b,
                        order=order,
                        score=score,
                        **r,
                    )
                )
                show(dict(group="c", case=f"C loop, one replicate, {n:,} cells", **c))
        save()
    # ensembles: R replicates in one call against one C loop (the total rate of R
    # replicates over one C loop's rate); beside them, k C loops at once (the most
    # any k-thread ensemble can gain over one C loop on this machine's memory)
    n = g.n_drawpoints * ens_cells
    ens = []
    if native:
        ens += [("native", "sequential", True, th) for th in sorted({1, 2, cores})] + [
            ("native", "sequential", False, cores),
            ("native", "sweep", True, cores),
        ]
    if args.full and not args.no_jax:
        ens += [("jax", "sequential", True, 1)]
    c = run_c(lib, st0, ens_cells)
    show(dict(group="c", case=f"C loop, one replicate, {n:,} cells", **c))
    for _ in range(args.repeat):
        for k in sorted({2, cores}):
            r, c = bracketed(
                lib,
                st0,
                ens_cells,
                lambda k=k: run_c_parallel(lib, st0, ens_cells, k),
                c,
            )
            show(
                dict(
                    group="parallel",
                    case=f"C loop, {k} at once (threads), {n:,} cells each",
                    k=k,
                    threads=k,
                    cells_each=n,
                    **r,
                )
            )
        for b, order, score, th in ens:
            os.environ["JAXCAVE_FLOW_THREADS"] = str(th)
            r, c = bracketed(
                lib,
                st0,
                ens_cells,
                lambda b=b, o=order, s=score: run_ensemble(
                    bm, dps, ens_cells, R, b, order=o, score=s
                ),
                c,
            )
            what = f"{order}, score {'on' if score else 'off'}"
            show(
                dict(
                    group="ensemble",
                    case=f"{b} ({what}), {R} x {n:,} cells, {th} thr.",
                    backend=b,
                    order=order,
                    score=score,
                    R=R,
                    threads=th,
                    cells_each=n,
                    **r,
                )
            )
            show(dict(group="c", case=f"C loop, one replicate, {n:,} cells", **c))
        os.environ.pop("JAXCAVE_FLOW_THREADS", None)
    save()
    if args.no_memory:
        return
    # memory, each case in a fresh process
    print(
        f"\npeak memory above the loaded process (int32 grid {grid_bytes / 1e6:.0f} MB)"
    )
    for b in ["native"] * native + ["jax"] * (not args.no_jax):
        peak = memory_child("one", sc["shape"], sc["n_dp"], one_cells[0], 1, b)
        row = dict(
            group="memory",
            case=f"memory, {b}, one replicate (sequential, score off), "
            f"{g.n_drawpoints * one_cells[0]:,} cells",
            peak_bytes=peak,
            grids=peak / grid_bytes,
        )
        rows.append(row)
        print(f"{row['case']:<56}{peak / 1e9:6.2f} GB = {row['grids']:5.1f} x grid")
    if native:
        # per replicate: the growth of the peak from 2 to 8 replicates (fixed costs
        # such as compilation, the shared tables and the workers' scratch cancel)
        p2, p8 = (
            memory_child("ensemble", sc["shape"], sc["n_dp"], ens_cells, k, "native")
            for k in (2, 8)
        )
        per = (p8 - p2) / 6
        row = dict(
            group="memory",
            case=f"memory, native ensemble (sequential, score on), per replicate, "
            f"{n:,} cells",
            peak_bytes_R2=p2,
            peak_bytes_R8=p8,
            per_replicate_bytes=per,
            per_replicate_grids=per / grid_bytes,
        )
        rows.append(row)
        print(
            f"{row['case']:<56}{per / 1e9:6.3f} GB = {per / grid_bytes:5.2f} x grid "
            f"(peak {p2 / 1e9:.2f} GB with 2, {p8 / 1e9:.2f} GB with 8; "
            f"32 replicates: {(p2 + 30 * per) / 1e9:.1f} GB)"
        )
    save()


if __name__ == "__main__":
    main()
