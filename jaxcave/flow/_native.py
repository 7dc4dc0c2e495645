"""Native CPU backend of :func:`run_period`: a compiled sequential kernel behind the
same API (``backend="native"``).

The kernel (``jaxcave/flow/native/flow_ffi.cc``) is an XLA typed-FFI handler, built
by the package build (``setup.py``, against the FFI headers of jaxlib) into the
extension module ``jaxcave.flow._flow_ffi``, and called with :func:`jax.ffi.ffi_call`:
it runs inside ``jit``, ``lax.scan`` and ``vmap`` as one XLA custom call per period,
on the state's own buffers (its outputs alias its inputs, so a donated state is
updated in place), with no host round trip. Under ``vmap`` the replicates of a batch
run on a pool of threads, one per core (``$JAXCAVE_FLOW_THREADS`` caps it), and the
parcel tables that every replicate shares (material, density, d50, attributes) are
passed once, not copied per replicate.

Nothing is compiled or loaded at run time: if the extension module is missing (a
build without a C++ compiler) or sits in a directory others can write, the native
backend warns once and runs the JAX kernel instead (:func:`native_available` says
which).

The JAX kernel stays the reference: both follow the same single-void law (Eq. 4) and
pass the same exact statistical tests (tests/test_flow_native.py), run both processing
orders of ``FlowParams.order`` (docs/flow.md; tested to agree in law per order in
tests/test_flow_order.py) and differ in the random stream. The native seed is
``jax.random.bits(fold_in(key, period), (2,), uint32)``, so the same key reproduces a
run and any period replays from its state.
"""

from __future__ import annotations

import functools
import importlib
import importlib.util
import os
import stat
import threading
import warnings

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ._model import ORDERS, FlowParams
from ._state import FlowState

__all__ = [
    "NativeBackendError",
    "native_available",
    "native_supports",
    "resolve_backend",
]

BACKENDS = ("jax", "native", "auto")
_TARGET = "jaxcave_flow_period"
_ABI = 4
# FlowParams.order -> the kernel's order code (flow_ffi.cc)
_ORDERS = {"sweep": 0, "sequential": 1}
assert set(_ORDERS) == set(ORDERS)
_MODULE = "jaxcave.flow._flow_ffi"
_lock = threading.Lock()
_warned = False

# Operands of the custom call, in order (flow_ffi.cc, enum Arg): the first _N_MUT are
# modified (output i aliases input i), the rest read only.
_MUTABLE = (
    "grid",
    "parcel_last_moved",
    "parcel_distance",
    "slot_pos",
    "slot_birth",
    "slot_active",
    "emit_count",
    "owed",
    "ref_tonnes",
    "log_marker",
    "log_drawpoint",
    "log_period",
    "log_count",
    "score",
)
_N_MUT = len(_MUTABLE)
_N_RETS = _N_MUT + 6


class NativeBackendError(RuntimeError):
    """The native flow kernel's extension module is present but unusable."""


def _check_not_writable_by_others(path: str) -> None:
    for p in (path, os.path.dirname(path)):
        if os.stat(p).st_mode & stat.S_IWOTH:
            raise NativeBackendError(
                f"refusing to load the native flow kernel: {p} is writable by others"
            )


@functools.cache
def _module():
    """The extension module, checked and registered with XLA (once)."""
    spec = importlib.util.find_spec(_MODULE)
    if spec is None or spec.origin is None:
        raise NativeBackendError(
            "the native flow kernel was not built with this installation of jaxcave "
            "(no jaxcave.flow._flow_ffi; reinstall with a C++ compiler present: "
            'pip install -e ".[dev]")'
        )
    _check_not_writable_by_others(spec.origin)
    try:
        mod = importlib.import_module(_MODULE)
    except ImportError as err:
        raise NativeBackendError(
            f"the native flow kernel cannot be loaded: {err}"
        ) from err
    if mod.abi_version() != _ABI:
        raise NativeBackendError(
            f"stale native flow kernel {spec.origin} (operand layout "
            f"{mod.abi_version()}, expected {_ABI}): reinstall jaxcave"
        )
    jax.ffi.register_ffi_target(_TARGET, mod.flow_period(), platform="cpu")
    return mod


def native_supports(order: str) -> bool:
    """Whether the native kernel implements processing order ``order``
    (``FlowParams.order``): both ``"sweep"`` and ``"sequential"``."""
    return order in _ORDERS


def native_available() -> bool:
    """Whether the prebuilt native kernel loads here (never compiles anything)."""
    try:
        _module()
    except NativeBackendError:
        return False
    return True


def _warn_once(err: Exception) -> None:
    global _warned
    with _lock:
        if _warned:
            return
        _warned = True
    warnings.warn(
        f"the native flow backend is unavailable, running the JAX kernel instead "
        f"({err})",
        RuntimeWarning,
        stacklevel=4,
    )


def resolve_backend(backend: str) -> str:
    """Map ``"jax"``/``"native"``/``"auto"`` to the kernel that will run.

    ``"native"`` and ``"auto"`` run the native kernel on CPU when its prebuilt
    module loads; else (module missing or unsafe) they warn once and run the JAX
    kernel. ``"auto"`` on a GPU is the JAX kernel, silently."""
    if backend not in BACKENDS:
        raise ValueError(f"backend={backend!r}: expected one of {BACKENDS}")
    if backend == "jax":
        return "jax"
    if backend == "auto" and jax.default_backend() != "cpu":
        return "jax"
    try:
        _module()
    except NativeBackendError as err:
        _warn_once(err)
        return "jax"
    return "native"


# ---- the custom call under vmap ------------------------------------------------------


def _normalise(args, in_batched, size):
    """Arguments of a batched call: every modified operand with the leading batch
    axis, every read-only operand with a leading axis of ``size`` or 1 (shared)."""
    out = []
    for i, (x, b) in enumerate(zip(args, in_batched, strict=True)):
        if b:
            out.append(x)
        elif i < _N_MUT:
            out.append(jnp.broadcast_to(x, (size, *x.shape)))
        else:
            out.append(x[None])
    return out


@functools.cache
def _kernel(
    sx: int,
    sy: int,
    sz: int,
    threshold: int,
    order: int,
    score: bool,
    cell_size: float,
    M: int,
):
    """The period as a function of the operands, with a batching rule that keeps
    read-only operands shared and runs a batch in one threaded call."""

    def call(args, batch):
        lead = () if batch is None else (batch,)
        dt = args[_N_MUT + 1].dtype  # parcel density
        D = args[_N_MUT + 4].shape[-2]  # dp_cells
        A = args[_N_MUT + 3].shape[-2]  # attributes
        sds = jax.ShapeDtypeStruct
        out = [sds(x.shape, x.dtype) for x in args[:_N_MUT]] + [
            sds((*lead, D), dt),
            sds((*lead, D, M), dt),
            sds((*lead, D), jnp.int32),
            sds((*lead, D), dt),
            sds((*lead, D, A), dt),
            sds((*lead, 2), jnp.int32),
        ]
        fn = jax.ffi.ffi_call(
            _TARGET,
            out,
            input_output_aliases={i: i for i in range(_N_MUT)},
            vmap_method="sequential",  # not reached: the custom_vmap rules below
        )
        return tuple(
            fn(
                *args,
                sx=np.int64(sx),
                sy=np.int64(sy),
                sz=np.int64(sz),
                threshold=np.int64(threshold),
                order=np.int64(order),
                score=np.int64(score),
                cell_size=np.float64(cell_size),
            )
        )

    @jax.custom_batching.custom_vmap
    def one(*args):
        return call(args, None)

    @jax.custom_batching.custom_vmap
    def many(*args):  # modified operands (B, ...), read-only (B or 1, ...)
        return call(args, args[0].shape[0])

    @one.def_vmap
    def _one_rule(size, in_batched, *args):
        return many(*_normalise(args, in_batched, size)), (True,) * _N_RETS

    @many.def_vmap
    def _many_rule(size, in_batched, *args):
        # nested vmap: fold the new axis into the batch axis
        inner = args[0].shape[1] if in_batched[0] else args[0].shape[0]
        flat = []
        for i, (x, b) in enumerate(zip(args, in_batched, strict=True)):
            if not b and i >= _N_MUT and x.shape[0] == 1:
                flat.append(x)  # still shared by every replicate
                continue
            if not b:
                x = jnp.broadcast_to(x, (size, *x.shape))
            x = jnp.broadcast_to(x, (size, inner, *x.shape[2:]))
            flat.append(x.reshape(size * inner, *x.shape[2:]))
        outs = many(*flat)
        return (
            tuple(o.reshape(size, inner, *o.shape[1:]) for o in outs),
            (True,) * _N_RETS,
        )

    return one


def run_period_native(
    state: FlowState,
    tonnes: jax.Array,
    params: FlowParams,
    *,
    key: jax.Array,
):
    """:func:`run_period` on the native kernel; returns ``(state, accumulators,
    rounds, moves)`` for :func:`jaxcave.flow._kernel.run_period` to turn into a
    record."""
    _module()
    geo = state.geometry
    dt = state.parcel_density.dtype
    seed = jax.random.bits(jax.random.fold_in(key, state.period), (2,), jnp.uint32)
    nm = jnp.stack([jnp.asarray(params.n).astype(dt), jnp.asarray(params.m).astype(dt)])
    mut = [getattr(state, name) for name in _MUTABLE]
    mut[_MUTABLE.index("owed")] = state.owed + jnp.asarray(tonnes, dt)
    ro = [
        state.parcel_material,
        state.parcel_density,
        state.parcel_d50.astype(dt),
        state.parcel_attributes.astype(dt),
        state.dp_cells,
        state.period,
        seed,
        nm,
    ]
    fn = _kernel(  # params.order was validated by FlowParams
        geo.sx, geo.sy, geo.sz, int(params.threshold), _ORDERS[params.order],
        bool(params.score), float(geo.cell_size), geo.n_materials,
    )  # fmt: skip
    res = fn(*mut, *ro)
    new = dict(zip(_MUTABLE, res[:_N_MUT], strict=True))
    tn, bym, cells, d50s, attrs, counters = res[_N_MUT:]
    owed, ref = new.pop("owed"), new.pop("ref_tonnes")
    if not params.score:
        # the m = 0 sequential carry skips the score (it reads only the proposed
        # cell of a move); the other carries' score is dropped here, so that
        # score=False means the same on every path of both backends
        new["score"] = state.score
    st = eqx.tree_at(
        lambda s: tuple(getattr(s, n) for n in new), state, tuple(new.values())
    )
    acc = dict(
        owed=owed, tonnes=tn, by_mat=bym, cells=cells, d50=d50s, attrs=attrs, ref=ref
    )
    return st, acc, counters[0], counters[1]
