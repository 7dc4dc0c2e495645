"""Native CPU backend of :func:`run_period`: a compiled sequential kernel behind the
same API (``backend="native"``).

The C source ships with the package (``jaxcave/flow/native/``). At first use it is
compiled with the system C compiler (``$CC``, else ``cc``/``gcc``/``clang``;
``-O3 -shared -fPIC -ffp-contract=off``) into a cache directory keyed by the hash of
the source, the compiler and the flags (``$JAXCAVE_CACHE_DIR``, else
``$XDG_CACHE_HOME/jaxcave`` or ``~/.cache/jaxcave``), loaded with :mod:`ctypes`
and called through :func:`jax.pure_callback`, so it works under ``jit``, ``vmap``
(replicates run on a thread pool, the GIL released) and ``lax.scan``.

The JAX kernel stays the reference: both follow the same single-void law (Eq. 4)
and pass the same exact statistical tests (tests/test_flow_native.py); they differ
in the processing order of concurrent voids (docs/flow.md) and in the random
stream. The native seed is ``jax.random.bits(fold_in(key, period), (2,), uint32)``,
so the same key reproduces a run and any period replays from its state.
"""

from __future__ import annotations

import concurrent.futures
import ctypes
import functools
import hashlib
import os
import pathlib
import shutil
import subprocess
import sys
import tempfile
import threading
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import FlowParams
from ._state import FlowState

__all__ = ["NativeBackendError", "native_available", "resolve_backend"]

_SRC_DIR = pathlib.Path(__file__).resolve().parent / "native"
_SOURCES = ("flow_kernel.c", "flow_kernel_impl.h")
_FLAGS = ("-O3", "-shared", "-fPIC", "-std=c99", "-ffp-contract=off")
_ABI = 2
BACKENDS = ("jax", "native", "auto")
_lock = threading.Lock()


class NativeBackendError(RuntimeError):
    """The native flow kernel cannot be built or loaded (no C compiler, ...)."""


def _compiler() -> str | None:
    cc = os.environ.get("CC")
    if cc:
        return shutil.which(cc) or (cc if os.path.exists(cc) else None)
    for name in ("cc", "gcc", "clang"):
        path = shutil.which(name)
        if path:
            return path
    return None


def _cache_dir() -> pathlib.Path:
    env = os.environ.get("JAXCAVE_CACHE_DIR")
    if env:
        return pathlib.Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(
        os.path.expanduser("~"), ".cache"
    )
    return pathlib.Path(base) / "jaxcave"


def _build(cc: str) -> pathlib.Path:
    h = hashlib.sha256()
    for name in _SOURCES:
        h.update((_SRC_DIR / name).read_bytes())
    h.update(" ".join((cc, *_FLAGS, sys.platform)).encode())
    tag = h.hexdigest()[:16]
    candidates = [_cache_dir(), pathlib.Path(tempfile.gettempdir()) / "jaxcave"]
    last_err = None
    for d in candidates:
        so = d / f"flow_kernel-{tag}.so"
        if so.exists():
            return so
        try:
            d.mkdir(parents=True, exist_ok=True)
            fd, tmp = tempfile.mkstemp(suffix=".so", dir=d)
            os.close(fd)
        except OSError as err:  # not writable: try the next place
            last_err = err
            continue
        cmd = [cc, *_FLAGS, str(_SRC_DIR / "flow_kernel.c"), "-o", tmp, "-lm"]
        try:
            res = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
        except (OSError, subprocess.SubprocessError) as err:
            os.unlink(tmp)
            raise NativeBackendError(
                f"the native flow kernel could not be compiled ({' '.join(cmd)}): {err}"
            ) from err
        if res.returncode != 0:
            os.unlink(tmp)
            raise NativeBackendError(
                f"the native flow kernel failed to compile ({' '.join(cmd)}):\n"
                f"{res.stderr.strip()}"
            )
        os.replace(tmp, so)  # atomic: concurrent builders agree on the result
        return so
    raise NativeBackendError(
        f"no writable cache directory for the native flow kernel: {last_err}"
    )


@functools.cache
def _library() -> ctypes.CDLL:
    with _lock:
        cc = _compiler()
        if cc is None:
            raise NativeBackendError(
                "backend='native' needs a C compiler to build the flow kernel at "
                "first use, and none was found (set $CC, or install cc/gcc/clang); "
                "use backend='jax' (the reference) instead"
            )
        lib = ctypes.CDLL(str(_build(cc)))
    if lib.flow_kernel_abi_version() != _ABI:
        raise NativeBackendError("stale native flow kernel in the cache directory")
    for name in ("flow_period_f32", "flow_period_f64"):
        fn = getattr(lib, name)
        fn.restype = ctypes.c_int
        fn.argtypes = [ctypes.c_void_p] * 20 + [ctypes.c_uint64] + [ctypes.c_void_p] * 7
    return lib


def native_available() -> bool:
    """Whether the native kernel builds and loads here (compiles it on first call)."""
    try:
        _library()
    except NativeBackendError:
        return False
    return True


def resolve_backend(backend: str) -> str:
    """Map ``"jax"``/``"native"``/``"auto"`` to the kernel that will run.

    ``"auto"`` picks the native kernel on CPU when it builds, else the JAX kernel
    (with a warning on CPU, silently on GPU where the JAX kernel is the default).
    ``"native"`` raises :class:`NativeBackendError` if it cannot be built."""
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {BACKENDS}")
    if backend == "jax":
        return "jax"
    if backend == "native":
        _library()
        return "native"
    if jax.default_backend() != "cpu":
        return "jax"
    try:
        _library()
    except NativeBackendError as err:
        warnings.warn(
            f"backend='auto': falling back to the JAX flow kernel ({err})",
            RuntimeWarning,
            stacklevel=3,
        )
        return "jax"
    return "native"


_pool: concurrent.futures.ThreadPoolExecutor | None = None


def _executor() -> concurrent.futures.ThreadPoolExecutor:
    global _pool
    if _pool is None:
        _pool = concurrent.futures.ThreadPoolExecutor(
            max_workers=max(1, os.cpu_count() or 1), thread_name_prefix="jaxcave-flow"
        )
    return _pool


# Inputs of the callback, in order: (name, base ndim, modified in place?)
_INPUTS = (
    ("grid", 1, True),
    ("pmat", 1, False),
    ("pdens", 1, False),
    ("pd50", 1, False),
    ("pattr", 2, False),
    ("last_moved", 1, True),
    ("distance", 1, True),
    ("slot_pos", 1, True),
    ("slot_birth", 1, True),
    ("slot_active", 1, True),
    ("dp_cells", 2, False),
    ("owed", 1, True),
    ("emit_count", 1, True),
    ("ref", 1, True),
    ("log_marker", 1, True),
    ("log_drawpoint", 1, True),
    ("log_period", 1, True),
    ("log_count", 0, True),
    ("period", 0, False),
    ("seed", 1, False),
    ("nm", 1, False),
    ("score", 1, True),  # running score [d/dn, d/dm] log p (flow.expected_grad)
)
_N_MOD = sum(1 for _, _, mod in _INPUTS if mod)


def _period_host(geo, threshold, prefetch, out_shapes, *args):
    """Host side of the callback: run the C kernel on each replicate of a batch."""
    lib = _library()
    base = [nd for _, nd, _ in _INPUTS]
    batch = np.broadcast_shapes(
        *(a.shape[: a.ndim - nd] for a, nd in zip(args, base, strict=True))
    )
    outs = [np.empty(batch + s.shape, s.dtype) for s in out_shapes]
    real = out_shapes[6].dtype  # distance
    fn = lib.flow_period_f64 if real == np.float64 else lib.flow_period_f32

    def one(idx):
        sel = (*idx, Ellipsis)  # views, also for 0-d entries
        a = [
            np.broadcast_to(x, batch + x.shape[x.ndim - nd :])[sel]
            for x, nd in zip(args, base, strict=True)
        ]
        o = [x[sel] for x in outs]
        mods = [i for i, (_, _, mod) in enumerate(_INPUTS) if mod]
        for k, i in enumerate(mods):
            o[k][...] = a[i]
        full = list(a)
        for k, i in enumerate(mods):
            full[i] = o[k]
        ro = [np.ascontiguousarray(full[i]) for i in (1, 2, 3, 4, 10)]
        full[1], full[2], full[3], full[4], full[10] = ro
        period = int(a[18])
        dims = np.array(
            [
                geo.sx,
                geo.sy,
                geo.sz,
                geo.nx * geo.ny * geo.nz,
                len(geo.attribute_names),
                geo.n_materials,
                geo.n_drawpoints,
                geo.footprint,
                geo.ring,
                geo.log_capacity,
                threshold,
                period,
                int(prefetch),
            ],
            np.int64,
        )
        fparams = np.array(
            [float(a[20][0]), float(a[20][1]), geo.cell_size], np.float64
        )
        s2 = a[19].astype(np.uint64)
        seed = int((s2[0] << np.uint64(32)) | s2[1])
        acc = o[_N_MOD:]
        for x in acc:
            x[...] = 0
        ptr = [x.ctypes.data for x in full[:18]]
        rc = fn(
            *ptr,
            dims.ctypes.data,
            fparams.ctypes.data,
            ctypes.c_uint64(seed),
            *[x.ctypes.data for x in acc],
            full[21].ctypes.data,
        )
        if rc != 0:
            raise MemoryError("native flow kernel: out of memory")

    idxs = list(np.ndindex(*batch))
    if len(idxs) == 1:
        one(idxs[0])
    else:
        for f in [_executor().submit(one, i) for i in idxs]:
            f.result()
    return tuple(outs)


def run_period_native(
    state: FlowState,
    tonnes: jax.Array,
    params: FlowParams,
    *,
    key: jax.Array,
    prefetch: bool = True,
):
    """:func:`run_period` on the native kernel; returns ``(state, accumulators)``
    for :func:`jaxcave.flow._kernel.run_period` to turn into a record."""
    geo = state.geometry
    dt = state.parcel_density.dtype
    D, M, A = geo.n_drawpoints, geo.n_materials, len(geo.attribute_names)
    seed = jax.random.bits(jax.random.fold_in(key, state.period), (2,), jnp.uint32)
    nm = jnp.stack([jnp.asarray(params.n).astype(dt), jnp.asarray(params.m).astype(dt)])
    args = (
        state.grid,
        state.parcel_material,
        state.parcel_density,
        state.parcel_d50,
        state.parcel_attributes,
        state.parcel_last_moved,
        state.parcel_distance,
        state.slot_pos,
        state.slot_birth,
        state.slot_active.astype(jnp.uint8),
        state.dp_cells,
        state.owed + jnp.asarray(tonnes, dt),
        state.emit_count,
        state.ref_tonnes,
        state.log_marker,
        state.log_drawpoint,
        state.log_period,
        state.log_count,
        state.period,
        seed,
        nm,
        state.score,
    )
    mods = [x for x, (_, _, mod) in zip(args, _INPUTS, strict=True) if mod]
    out_shapes = [jax.ShapeDtypeStruct(x.shape, x.dtype) for x in mods] + [
        jax.ShapeDtypeStruct((D,), dt),
        jax.ShapeDtypeStruct((D, M), dt),
        jax.ShapeDtypeStruct((D,), jnp.int32),
        jax.ShapeDtypeStruct((D,), dt),
        jax.ShapeDtypeStruct((D, A), dt),
        jax.ShapeDtypeStruct((2,), jnp.int32),
    ]
    host = functools.partial(
        _period_host, geo, int(params.threshold), prefetch, out_shapes
    )
    res = jax.pure_callback(host, tuple(out_shapes), *args, vmap_method="expand_dims")
    (
        grid,
        lm,
        dist,
        spos,
        sbirth,
        sact,
        owed,
        emit,
        ref,
        lmk,
        ldp,
        lper,
        lcount,
        score,
        tn,
        bym,
        cells,
        d50s,
        attrs,
        counters,
    ) = res
    st = eqx.tree_at(
        lambda s: (
            s.grid,
            s.parcel_last_moved,
            s.parcel_distance,
            s.slot_pos,
            s.slot_birth,
            s.slot_active,
            s.emit_count,
            s.log_marker,
            s.log_drawpoint,
            s.log_period,
            s.log_count,
            s.score,
        ),
        state,
        (
            grid,
            lm,
            dist,
            spos,
            sbirth,
            sact.astype(bool),
            emit,
            lmk,
            ldp,
            lper,
            lcount,
            score,
        ),
    )
    acc = dict(
        owed=owed,
        tonnes=tn,
        by_mat=bym,
        cells=cells,
        d50=d50s,
        attrs=attrs,
        ref=ref,
    )
    return st, acc, counters[0], counters[1]
