"""Checkpoints of a flow state (one state, or a batch of replicates) in jaxcave's
one checkpoint format (:mod:`jaxcave._checkpoint_file`, the runner's too).

The header's ``kind`` is ``"flow-state"``; it also records the state's
:class:`Geometry`, so a state is never loaded into another problem of the same
array sizes.
"""

from __future__ import annotations

import contextlib
import dataclasses
import errno
import os
import stat
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import _checkpoint_file as _file
from ._state import AIR, ROCK, VOID, FlowState, Geometry, replicate

__all__ = ["save_checkpoint", "load_checkpoint", "check_state"]

KIND = "flow-state"
_DIRFLAGS = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0)


def _geometry(geo: Geometry) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v)
            for k, v in dataclasses.asdict(geo).items()}  # fmt: skip


def save_checkpoint(path, state: FlowState, *, overwrite: bool = False) -> None:
    """Write ``state`` (one state, or a batch of replicates) to the file ``path``.

    The file is written whole to a temporary file beside ``path`` and renamed.
    Refused (:class:`FileExistsError` naming ``path``): an existing ``path``,
    unless ``overwrite=True`` and it is itself a jaxcave checkpoint; a symbolic
    link or a folder at ``path`` in any case (never followed, never replaced).
    """
    path = Path(path)
    if path.name in ("", ".", ".."):
        raise ValueError(f"{path}: expected a file name for the checkpoint")
    paths, leaves = _file.flatten(state)
    header = {
        "format": _file.FORMAT,
        "kind": KIND,
        "geometry": _geometry(state.geometry),
        "leaves": _file.leaf_specs(paths, leaves),
    }
    folder, name = path.parent, path.name
    try:
        dfd = os.open(folder, _DIRFLAGS)
    except OSError as e:
        raise type(e)(e.errno, f"{path}: cannot write here: {e.strerror}") from None
    try:
        existing = _vet_target(path, name, dfd, overwrite)
        try:
            _file.write_atomic(folder, dfd, name, f".{name}.tmp-", header, leaves,
                               replace=existing)  # fmt: skip
        except FileExistsError:
            raise FileExistsError(
                f"{path}: appeared while the checkpoint was written; not replaced"
            ) from None
        except OSError as e:
            raise type(e)(
                e.errno, f"{path}: cannot write the checkpoint: {e.strerror or e}"
            ) from None
    finally:
        os.close(dfd)


def _vet_target(path: Path, name: str, dfd: int, overwrite: bool) -> bool:
    """Whether a checkpoint is to be replaced at ``name`` (False: nothing there);
    :class:`FileExistsError` when what is there may not be replaced."""
    try:
        st = os.stat(name, dir_fd=dfd, follow_symlinks=False)
    except FileNotFoundError:
        return False
    if stat.S_ISLNK(st.st_mode):
        raise FileExistsError(
            f"{path}: is a symbolic link; jaxcave neither follows nor replaces it "
            "(choose another path)"
        )
    if not stat.S_ISREG(st.st_mode):
        raise FileExistsError(f"{path}: exists and is not a file; not replaced")
    if not overwrite:
        raise FileExistsError(
            f"{path}: exists; not overwritten (overwrite=True replaces an earlier "
            "jaxcave checkpoint, and only that)"
        )
    try:
        fd = os.open(name, os.O_RDONLY | _file.NOFOLLOW, dir_fd=dfd)
    except OSError as e:
        raise FileExistsError(
            f"{path}: exists and cannot be read ({e.strerror}); not replaced"
        ) from None
    with contextlib.closing(os.fdopen(fd, "rb")) as f:
        head = f.read(len(_file.MAGIC))
    if not _file.has_magic(head):
        raise FileExistsError(
            f"{path}: exists and is not a jaxcave checkpoint; not replaced"
        )
    return True


def load_checkpoint(path, like: FlowState) -> FlowState:
    """Read a state written by :func:`save_checkpoint`.

    ``like`` is a state of the same problem (e.g. :func:`init_state` with the
    same log capacity, or :func:`batch_states` of it for a batch): it gives the
    tree, every leaf's dtype and shape, and the geometry. Refused
    (``ValueError``, one line naming the file): a symbolic link, a damaged or
    altered file (checksum), another file, a checkpoint of another kind or
    problem, arrays that do not fit ``like``, and contents that are not a flow
    state (:func:`check_state`).
    """
    path = Path(path)
    try:
        raw = _file.read_nofollow(path)
    except OSError as e:
        if e.errno == errno.ELOOP:
            raise ValueError(
                f"{path}: is a symbolic link; jaxcave does not follow links it did "
                "not create"
            ) from None
        msg = f"{path}: cannot read the checkpoint: {e.strerror}"
        raise type(e)(e.errno, msg) from None
    try:
        header, payload = _file.decode(raw)
    except _file.Damaged as e:
        raise ValueError(f"{path}: damaged checkpoint ({e})") from None
    if header.get("format") != _file.FORMAT:
        raise ValueError(
            f"{path}: checkpoint format {header.get('format')!r}, expected "
            f"{_file.FORMAT}"
        )
    if header.get("kind") != KIND:
        raise ValueError(
            f"{path}: not a flow-state checkpoint (a run's checkpoint is resumed "
            "with jaxcave run --resume)"
        )
    want_geo = _geometry(like.geometry)
    got_geo = header.get("geometry")
    if not isinstance(got_geo, dict):
        raise ValueError(f"{path}: damaged checkpoint (no geometry)")
    for k, w in want_geo.items():
        if got_geo.get(k) != w:
            hint = ""
            if k == "log_capacity":
                hint = f"; build `like` with log_capacity={got_geo.get(k)!r}"
            raise ValueError(
                f"{path}: written for another problem (geometry {k} "
                f"{got_geo.get(k)!r} there, {w!r} in `like`){hint}"
            )
    names, want = _file.flatten(like)
    try:
        got = _file.unpack_leaves(header.get("leaves"), payload, want, names,
                                  same_shape=True)  # fmt: skip
    except _file.Mismatch as e:
        raise ValueError(
            f"{path}: the checkpoint's arrays do not fit `like` "
            f"({e.detail or 'another number of arrays'}); pass a state of the same "
            "problem, batched the same way"
        ) from None
    except _file.Damaged as e:
        raise ValueError(f"{path}: damaged checkpoint ({e})") from None
    treedef = jax.tree.structure(like)
    state = jax.tree.unflatten(treedef, [jnp.asarray(x) for x in got])
    try:
        check_state(jax.tree.unflatten(treedef, got), jax.tree.map(np.asarray, like))
    except ValueError as e:
        raise ValueError(f"{path}: not a valid flow state ({e})") from None
    return state


def check_state(state: FlowState, like: FlowState) -> None:
    """Raise ``ValueError`` unless ``state`` (one state, or a batch shaped as
    ``like``) is a flow state of ``like``'s problem that a run can reach.

    These are the runner's checks of a resumed state (``check_flow_states``) that
    need neither the run's history nor its initial state, so that they hold under
    cave growth and fragmentation too: grid codes in range and the padding solid
    rock; every parcel at most once in grid and extraction log together; the log
    (``log_count``, drawpoints, periods before ``period`` and in order, unused
    entries -1) against ``emit_count``; voids in flight on distinct void cells,
    one per void cell; every float finite (the parcels' d50 and attributes NaN
    only where ``like`` has NaN), distances >= 0, the d50 of the parcels in the
    grid > 0; the drawpoints' cells and the parcels' materials those of
    ``like``. When ``like`` is at period 0 (an initial state), every parcel of
    ``like`` must be in the grid or the log (parcels leave only through a
    drawpoint) and solid rock cannot appear where ``like`` has none.
    """
    lead = None if np.ndim(state.grid) == 1 else np.shape(state.grid)[0]
    for r in range(1 if lead is None else lead):
        s = state if lead is None else replicate(state, r)
        w = like if lead is None else replicate(like, r)
        where = "" if lead is None else f"replicate {r}: "
        try:
            _check_one(jax.tree.map(np.asarray, s), jax.tree.map(np.asarray, w))
        except ValueError as e:
            raise ValueError(f"{where}{e}") from None


def _check_one(s: FlowState, w: FlowState) -> None:
    geo = s.geometry
    N = s.parcel_material.shape[0]
    D, L = geo.n_drawpoints, geo.log_capacity
    period = int(s.period)
    if period < 0:
        raise ValueError(f"period {period}, expected >= 0")
    for f in ("parcel_density", "parcel_distance", "owed", "ref_tonnes", "score"):
        if not np.all(np.isfinite(getattr(s, f))):
            raise ValueError(f"state {f}: not finite")
    if np.any(s.parcel_distance < 0):
        raise ValueError("state parcel_distance: negative")
    # the parcels' d50 and attributes: NaN only where `like` has it (a block
    # without a value), never infinite
    for f in ("parcel_d50", "parcel_attributes"):
        a, b = getattr(s, f), getattr(w, f)
        if np.any(np.isinf(a)) or np.any(np.isnan(a) & ~np.isnan(b)):
            raise ValueError(f"state {f}: not finite")
    for f in ("dp_cells", "parcel_material"):
        if not np.array_equal(getattr(s, f), getattr(w, f)):
            raise ValueError(f"state {f}: not those of `like` (another problem?)")
    g = s.grid
    if np.any(g < ROCK) or np.any(g >= N):
        raise ValueError("state grid: codes out of range")
    g3 = g.reshape(geo.sz, geo.sy, geo.sx)[: geo.nz]
    pad = np.concatenate([g3[:, 0], g3[:, -1], g3[:, :, 0], g3[:, :, -1]], axis=None)
    if np.any(pad != ROCK) or np.any(g.reshape(geo.sz, -1)[geo.nz] != AIR):
        raise ValueError("state grid: the padding is not solid rock and open top")
    n = int(s.log_count)
    if not 0 <= n <= L:
        raise ValueError(f"state log_count {n}, expected 0..{L}")
    logged = s.log_marker[:n]
    here = np.concatenate([g[g >= 0], logged])
    if np.any(logged < 0) or np.any(logged >= N) or np.unique(here).size != here.size:
        raise ValueError(
            f"parcels not conserved (grid + extraction log: {here.size} markers, "
            f"{np.unique(here).size} distinct)"
        )
    for f in ("log_marker", "log_drawpoint", "log_period"):
        if np.any(getattr(s, f)[n:] != -1):
            raise ValueError(f"state {f}: entries past log_count")
    ld, lp = s.log_drawpoint[:n], s.log_period[:n]
    if np.any((ld < 0) | (ld >= D)) or np.any((lp < 0) | (lp >= max(period, 0))):
        raise ValueError("state log: drawpoint or period out of range")
    if np.any(np.diff(lp) < 0):
        raise ValueError("state log: periods out of order")
    if not np.array_equal(np.bincount(ld, minlength=D), s.emit_count):
        raise ValueError("state emit_count: does not match the log")
    act = s.slot_active
    pos = s.slot_pos[act]
    if np.any((pos < 0) | (pos >= g.size)) or np.any(g[pos] != VOID):
        raise ValueError("state voids in flight: not on void cells")
    if np.unique(pos).size != pos.size or int(np.sum(g == VOID)) != pos.size:
        raise ValueError("state grid: voids without a slot, or sharing one")
    d50 = s.parcel_d50[g[g >= 0]]
    if not np.all(np.isfinite(d50) & (d50 > 0)):
        raise ValueError("state parcel_d50: not finite and > 0")
    if int(w.period) == 0:
        wn = int(w.log_count)
        before = np.concatenate([w.grid[w.grid >= 0], w.log_marker[:wn]])
        lost = np.setdiff1d(before, here)
        if lost.size:
            raise ValueError(
                f"parcels not conserved ({lost.size} parcels of `like` neither in the "
                f"grid nor in the extraction log, e.g. marker {int(lost[0])})"
            )
        if np.any((g == ROCK) & (w.grid != ROCK)):
            raise ValueError("state grid: solid rock where `like` has none")
