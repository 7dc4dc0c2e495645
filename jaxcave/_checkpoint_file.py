"""The one checkpoint file format of jaxcave: the library's
:func:`jaxcave.flow.save_checkpoint` and the runner's ``--checkpoint-every`` both
write it, through the functions here.

Layout (format 2)::

    b"JAXCAVE-CHECKPOINT\\n" | header length (uint64, little endian) |
    header (JSON: format, what the file holds, the path, dtype and shape of every
    leaf) | the leaves' bytes (C order) | SHA-256 of everything before (32 bytes)

Nothing is unpickled: the header is JSON and the leaves are raw arrays of the
dtypes it names (object dtypes refused). A file is written to a unique temporary
file in its folder (``O_EXCL | O_NOFOLLOW``), synced, then renamed into place, so
a reader sees the old file or the new one, never half of one, and a link planted
at the temporary name is never followed. Files are read with ``O_NOFOLLOW``.

What a file holds, who may replace it and what its contents must satisfy are the
callers' business (the runner's :class:`jaxcave.runner._checkpoint.Checkpoint`,
the library's :mod:`jaxcave.flow._checkpoint`).
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import struct

import jax
import numpy as np

from ._fs import exclusive_file

__all__ = [
    "FORMAT",
    "MAGIC",
    "Damaged",
    "Mismatch",
    "flatten",
    "write_atomic",
    "read_nofollow",
    "decode",
    "unpack_leaves",
]

FORMAT = 2
MAGIC = b"JAXCAVE-CHECKPOINT\n"
NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)
_MIN = len(MAGIC) + 8 + 32  # magic, header length, checksum


class Damaged(ValueError):
    """The file is not a whole, unaltered checkpoint; ``str`` says why."""


class Mismatch(ValueError):
    """The file's leaves do not fit the expected tree: ``detail`` names the first
    leaf that differs, or is None when the number of leaves differs."""

    def __init__(self, detail: str | None):
        self.detail = detail
        super().__init__(detail or "another number of arrays")


def flatten(tree) -> tuple[list[str], list[np.ndarray]]:
    """The leaves of ``tree`` as C-ordered numpy arrays, with their paths
    (``jax.tree_util.keystr``, named in the header and in messages)."""
    flat = jax.tree_util.tree_flatten_with_path(tree)[0]
    return (
        [jax.tree_util.keystr(k) for k, _ in flat],
        [np.asarray(x, order="C") for _, x in flat],
    )


def leaf_specs(paths: list[str], leaves: list[np.ndarray]) -> list[dict]:
    """The header's description of every leaf: path, dtype, shape."""
    return [
        {"path": k, "dtype": x.dtype.str, "shape": list(x.shape)}
        for k, x in zip(paths, leaves, strict=True)
    ]


def write_atomic(
    folder,
    dir_fd: int,
    name: str,
    tmp_prefix: str,
    header: dict,
    leaves: list[np.ndarray],
    *,
    replace: bool = True,
) -> None:
    """Write a checkpoint file ``name`` in ``folder``, open as ``dir_fd``.

    The bytes go to a new temporary file ``tmp_prefix + random`` (``O_EXCL |
    O_NOFOLLOW``), are synced, and the file is then renamed to ``name``. With
    ``replace=False`` it is published with a hard link instead, which fails with
    :class:`FileExistsError` when ``name`` exists (whatever appeared there
    meanwhile is never replaced); a file system without hard links falls back to
    a rename after checking that ``name`` is still absent. The temporary file is
    removed on any error, which is raised (``OSError`` from the disk).
    """
    blob = json.dumps(header, sort_keys=True).encode()
    tmp, fd = exclusive_file(folder, tmp_prefix, dir_fd=dir_fd)
    renamed = False
    try:
        with os.fdopen(fd, "wb") as f:
            h = hashlib.sha256()
            for part in (MAGIC, struct.pack("<Q", len(blob)), blob):
                f.write(part)
                h.update(part)
            for x in leaves:
                b = memoryview(x.reshape(-1).view(np.uint8))
                f.write(b)
                h.update(b)
            f.write(h.digest())
            f.flush()
            os.fsync(f.fileno())
        if replace:
            os.replace(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
            renamed = True
        else:
            renamed = _publish_new(tmp, name, dir_fd)
        with contextlib.suppress(OSError):
            os.fsync(dir_fd)
    finally:
        # unless renamed, the temporary name is ours: the unfinished file, or the
        # second name of the file published by a hard link
        if not renamed:
            with contextlib.suppress(OSError):
                os.unlink(tmp, dir_fd=dir_fd)


def _publish_new(tmp: str, name: str, dir_fd: int) -> bool:
    """Give ``tmp`` the name ``name`` unless it exists; True when renamed (False:
    linked, ``tmp`` still to remove)."""
    try:
        os.link(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd,
                follow_symlinks=False)  # fmt: skip
        return False
    except FileExistsError:
        raise
    except OSError as e:
        if e.errno not in (errno.EPERM, errno.EOPNOTSUPP, errno.ENOTSUP,
                           errno.EMLINK, errno.ENOSYS):  # fmt: skip
            raise
        # no hard links here (FAT, some network file systems): check, then rename
        try:
            os.stat(name, dir_fd=dir_fd, follow_symlinks=False)
        except FileNotFoundError:
            os.rename(tmp, name, src_dir_fd=dir_fd, dst_dir_fd=dir_fd)
            return True
        raise FileExistsError(errno.EEXIST, os.strerror(errno.EEXIST), name) from None


def read_nofollow(path, *, dir_fd: int | None = None) -> bytes:
    """The bytes of the file ``path``, opened with ``O_NOFOLLOW`` (``OSError``
    with ``errno.ELOOP`` when it is a symbolic link)."""
    if not NOFOLLOW and os.path.islink(path):  # no O_NOFOLLOW on this platform
        raise OSError(errno.ELOOP, os.strerror(errno.ELOOP), str(path))
    fd = os.open(path, os.O_RDONLY | NOFOLLOW, dir_fd=dir_fd)
    with os.fdopen(fd, "rb") as f:
        return f.read()


def has_magic(head: bytes) -> bool:
    """Whether ``head`` (the first bytes of a file) starts like a checkpoint."""
    return head.startswith(MAGIC)


def decode(raw: bytes) -> tuple[dict, bytes]:
    """The header (a dict) and the leaves' bytes of a checkpoint file's bytes,
    after checking its magic and checksum; :class:`Damaged` otherwise."""
    if len(raw) < _MIN or not raw.startswith(MAGIC):
        raise Damaged("empty" if not raw else "not a jaxcave checkpoint, or truncated")
    if hashlib.sha256(raw[:-32]).digest() != raw[-32:]:
        raise Damaged("checksum mismatch: truncated or altered")
    (n,) = struct.unpack("<Q", raw[len(MAGIC) : len(MAGIC) + 8])
    start = len(MAGIC) + 8
    if n > len(raw) - start - 32:
        raise Damaged("header length out of range")
    try:
        header = json.loads(raw[start : start + n])
    except ValueError:
        raise Damaged("unreadable header") from None
    if not isinstance(header, dict):
        raise Damaged("unreadable header")
    return header, raw[start + n : -32]


def unpack_leaves(
    specs, payload: bytes, want: list, names: list[str], *, same_shape: bool
) -> list[np.ndarray]:
    """The arrays described by the header's ``specs`` (``header["leaves"]``), read
    from ``payload`` and copied.

    Every leaf must have the dtype of the matching leaf of ``want`` and its rank
    (``same_shape=False``: shapes that grow with the periods done) or its shape
    (``same_shape=True``); :class:`Mismatch` otherwise (``names`` are ``want``'s
    paths, for the message). :class:`Damaged` when the specs are malformed or the
    bytes are not exactly what they describe.
    """
    if not isinstance(specs, list) or len(specs) != len(want):
        raise Mismatch(None)
    got, off = [], 0
    for i, (spec, w) in enumerate(zip(specs, want, strict=True)):
        try:
            dt = np.dtype(spec["dtype"])
            shape = tuple(int(s) for s in spec["shape"])
        except (TypeError, KeyError, ValueError):
            raise Damaged("a leaf without dtype or shape") from None
        wd, ws = np.asarray(w).dtype, np.shape(w)
        if same_shape:
            if dt != wd or shape != ws or dt.hasobject:
                raise Mismatch(f"leaf {i} {names[i]}: {dt} {shape}, expected {wd} {ws}")
        elif dt != wd or len(shape) != len(ws) or dt.hasobject:
            raise Mismatch(
                f"leaf {i} {names[i]}: {dt} {shape}, expected {wd} of rank {len(ws)}"
            )
        if any(s < 0 for s in shape):
            raise Damaged(f"negative shape {shape}")
        nbytes = int(np.prod(shape, dtype=np.int64)) * dt.itemsize
        if off + nbytes > len(payload):
            raise Damaged("the arrays are shorter than the header says")
        got.append(np.frombuffer(payload, dt, nbytes // dt.itemsize, off)
                   .reshape(shape).copy())  # fmt: skip
        off += nbytes
    if off != len(payload):
        raise Damaged("the arrays are longer than the header says")
    return got
