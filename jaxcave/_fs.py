"""Safe writes: output folders that appear complete or not at all, never at the
cost of a file jaxcave did not write.

Every command that writes a folder (``jaxcave run``, ``demo``, ``mine-scale``,
``calibrate ...``) goes through :class:`OutputFolder`:

1. **Lock.** ``.NAME.lock`` next to the target ``NAME`` is created and locked
   (``fcntl.flock``) for the whole run; it covers the target and its checkpoint
   ``.NAME.checkpoint``. A second run on the same target fails at once (exit 2)
   naming the lock file.
2. **Vet the target before any work.** The target must be absent, an empty folder
   or a folder whose contents match its manifest ``.jaxcave-manifest.json`` exactly
   (every file jaxcave wrote there, with its SHA-256, and nothing else). Anything
   else is refused with one line; ``force=True`` (``--force``) moves such a folder
   aside to ``NAME.replaced-YYYYmmdd-HHMMSS`` instead: nothing is deleted.
3. **Stage.** The outputs are written into a fresh sibling ``.NAME.partial-XXXXXXXX``
   (created at the start, so an unwritable target is found before the simulation,
   and named by the user's path). It carries a marker file; the partial folders of
   killed runs (marker present, lock free) are removed by the next run on the same
   target, with a note.
4. **Commit.** The manifest is written last, then the stage is renamed to ``NAME``.
   An earlier run is renamed aside first and only its files that still match its
   manifest are deleted; anything else is kept and reported.

Folders and files are created with the process umask (mode ``0o777`` / ``0o666``
before the umask), like any other program's. Temporary files
(:func:`exclusive_file`) have unique names and are opened with ``O_EXCL`` and
``O_NOFOLLOW``, so a planted link is never followed.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import hashlib
import json
import os
import secrets
import shutil
import signal
import sys
import threading
import time
from pathlib import Path

__all__ = [
    "OutputError",
    "OutputFolder",
    "MANIFEST",
    "lock_path",
    "exclusive_file",
    "folder_matches_manifest",
]

MANIFEST = ".jaxcave-manifest.json"
PARTIAL_MARKER = ".jaxcave-partial"
LOCK_MAGIC = "jaxcave lock\n"


class OutputError(ValueError):
    """An output target that cannot be (or may not be) written: one line,
    ``PATH: problem``, exit status 2 on the command line.

    Attributes:
        path: the user's path (or the lock file) concerned.
        problem: what is wrong.
    """

    def __init__(self, path, problem: str):
        self.path = str(path)
        self.problem = problem
        super().__init__(" ".join(f"{self.path}: {problem}".split()))


def lock_path(target: str | Path) -> Path:
    """The lock file of an output target: ``.NAME.lock`` beside it."""
    target = Path(target).absolute()
    return target.with_name(f".{target.name}.lock")


def _sha256_file(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _walk(folder: Path) -> tuple[dict[str, Path], list[str], list[str]]:
    """Regular files, folders and other entries (links, devices...) under
    ``folder``, as paths relative to it (links are listed, never followed)."""
    files, dirs, other = {}, [], []
    for root, dnames, fnames in os.walk(folder, followlinks=False):
        r = Path(root)
        for d in list(dnames):
            p = r / d
            if p.is_symlink():
                other.append(str(p.relative_to(folder)))
                dnames.remove(d)
            else:
                dirs.append(str(p.relative_to(folder)))
        for f in fnames:
            p = r / f
            rel = str(p.relative_to(folder))
            if p.is_symlink() or not p.is_file():
                other.append(rel)
            else:
                files[rel] = p
    return files, dirs, other


def write_manifest(folder: Path) -> dict:
    """Record every file under ``folder`` with its size and SHA-256 (written last,
    as ``.jaxcave-manifest.json``); returns the manifest."""
    files, dirs, other = _walk(folder)
    files.pop(PARTIAL_MARKER, None)
    if other:
        raise OutputError(folder, f"unexpected entries in the output: {other[:3]}")
    man = {
        "jaxcave_manifest": 1,
        "folders": sorted(dirs),
        "files": {
            rel: {"bytes": p.stat().st_size, "sha256": _sha256_file(p)}
            for rel, p in sorted(files.items())
        },
    }
    text = json.dumps(man, indent=1) + "\n"
    fd = os.open(folder / MANIFEST, os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW,
                 0o666)  # fmt: skip
    with os.fdopen(fd, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())
    return man


_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


def _read_manifest(folder: Path) -> dict | None:
    p = folder / MANIFEST
    if p.is_symlink() or not p.is_file():
        return None
    try:
        man = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    if not isinstance(man, dict) or man.get("jaxcave_manifest") != 1:
        return None
    if not isinstance(man.get("files"), dict) or not isinstance(
        man.get("folders", []), list
    ):
        return None
    return man


def folder_matches_manifest(folder: str | Path) -> tuple[bool, str]:
    """Whether ``folder`` holds exactly the files its manifest lists, unchanged.

    Returns ``(True, "")`` or ``(False, why)`` (the first difference found)."""
    folder = Path(folder)
    man = _read_manifest(folder)
    if man is None:
        return False, f"it holds no jaxcave manifest ({MANIFEST})"
    files, dirs, other = _walk(folder)
    files.pop(MANIFEST, None)
    if other:
        return False, f"it holds {other[0]!r}, which jaxcave did not write"
    extra = sorted(set(files) - set(man["files"]))
    if extra:
        return False, f"it holds {extra[0]!r}, which jaxcave did not write"
    missing = sorted(set(man["files"]) - set(files))
    if missing:
        return False, f"{missing[0]!r} of the earlier run is missing"
    extra_dirs = sorted(set(dirs) - set(man.get("folders", [])))
    if extra_dirs:
        return False, f"it holds the folder {extra_dirs[0]!r}, not jaxcave's"
    for rel, p in files.items():
        want = man["files"][rel]
        if not isinstance(want, dict) or p.stat().st_size != want.get("bytes"):
            return False, f"{rel!r} was changed after jaxcave wrote it"
        if _sha256_file(p) != want.get("sha256"):
            return False, f"{rel!r} was changed after jaxcave wrote it"
    return True, ""


def _remove_own(folder: Path, man: dict) -> list[str]:
    """Delete the files of ``folder`` that still match ``man`` and the folders left
    empty; return what was kept (anything not jaxcave's, or changed)."""
    files, dirs, other = _walk(folder)
    kept = list(other)
    for rel, p in files.items():
        want = man["files"].get(rel) if rel != MANIFEST else None
        if rel == MANIFEST or (
            isinstance(want, dict) and _sha256_file(p) == want.get("sha256")
        ):
            continue
        kept.append(rel)
    for rel, p in files.items():
        if rel not in kept and rel != MANIFEST:
            p.unlink()
    if not kept:
        (folder / MANIFEST).unlink(missing_ok=True)
    for rel in sorted(dirs, key=lambda d: -d.count(os.sep)):
        with contextlib.suppress(OSError):
            (folder / rel).rmdir()  # only when empty
    with contextlib.suppress(OSError):
        folder.rmdir()
    return kept


def exclusive_file(folder: Path, prefix: str, *, dir_fd: int | None = None):
    """Create a new file with a unique name in ``folder`` (``O_EXCL | O_NOFOLLOW``,
    mode 0o666 before the umask); returns ``(name, fd)``."""
    for _ in range(100):
        name = f"{prefix}{secrets.token_hex(6)}"
        try:
            fd = os.open(
                name if dir_fd is not None else folder / name,
                os.O_WRONLY | os.O_CREAT | os.O_EXCL | _NOFOLLOW,
                0o666,
                dir_fd=dir_fd,
            )
        except FileExistsError:
            continue
        return name, fd
    raise OutputError(folder, "cannot create a unique temporary file")


def _unique_dir(parent: Path, prefix: str) -> Path:
    for _ in range(100):
        p = parent / f"{prefix}{secrets.token_hex(4)}"
        try:
            os.mkdir(p, 0o777)  # the umask applies
        except FileExistsError:
            continue
        return p
    raise OutputError(parent, "cannot create a unique folder")


class _Lock:
    """An exclusive ``flock`` on ``.NAME.lock``, refused at once when held."""

    def __init__(self, path: Path):
        self.path = path
        self.fd: int | None = None

    def acquire(self) -> None:
        for _ in range(10):
            try:
                fd = os.open(self.path, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o666)
            except OSError as e:
                if e.errno == errno.ELOOP:
                    raise OutputError(
                        self.path, "the lock file is a symbolic link; not followed"
                    ) from None
                raise
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                raise OutputError(
                    self.path,
                    "locked: another jaxcave run is writing this output folder "
                    "(wait for it to finish)",
                ) from None
            try:
                same = os.fstat(fd).st_ino == os.stat(self.path).st_ino
            except FileNotFoundError:
                same = False
            if not same:  # the holder removed it between our open and lock
                os.close(fd)
                continue
            head = os.pread(fd, 64, 0).decode("utf-8", "replace")
            if head and not head.startswith(LOCK_MAGIC):
                os.close(fd)
                raise OutputError(
                    self.path, "exists and is not a jaxcave lock file; remove it"
                )
            os.ftruncate(fd, 0)
            os.pwrite(fd, f"{LOCK_MAGIC}pid {os.getpid()}\n".encode(), 0)
            self.fd = fd
            return
        raise OutputError(self.path, "cannot take the lock")

    def release(self) -> None:
        if self.fd is None:
            return
        # unlink while holding it: a later run re-checks the inode it locked
        with contextlib.suppress(OSError):
            if os.fstat(self.fd).st_ino == os.stat(self.path).st_ino:
                self.path.unlink()
        os.close(self.fd)
        self.fd = None


def _user_error(path: Path, e: OSError, doing: str) -> OutputError:
    why = e.strerror or str(e)
    return OutputError(path, f"{doing}: {why}")


@contextlib.contextmanager
def _signals_held():
    main = threading.current_thread() is threading.main_thread()
    sigs = {signal.SIGINT, signal.SIGTERM}
    old = signal.pthread_sigmask(signal.SIG_BLOCK, sigs) if main else None
    try:
        yield
    finally:
        if old is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)


class OutputFolder:
    """The one output contract of every command that writes a folder.

    Use as a context manager: entering locks, vets the target and creates the stage
    (raising :class:`OutputError` before any work); write into :attr:`stage`; call
    :meth:`commit`; leaving without a commit removes the stage and keeps whatever
    was at the target.

    Args:
        target: the output folder the user named.
        force: move a target that is not an earlier jaxcave output (or was changed
            since) aside to ``NAME.replaced-TIMESTAMP`` instead of refusing.
        option: how the user named the target, for messages (``--out``).
    """

    def __init__(self, target: str | Path, *, force: bool = False, option="--out"):
        self.user_path = Path(target)
        self.target = Path(os.path.abspath(target))
        self.force = bool(force)
        self.option = option
        self.stage: Path | None = None
        self.notes: list[str] = []
        self._lock = _Lock(lock_path(self.target))
        self._committed = False

    # ---------------------------------------------------------------- entry
    def __enter__(self) -> OutputFolder:
        self.open()
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def open(self) -> None:
        """Lock, vet the target, clean stale partial folders, create the stage."""
        t, up = self.target, self.user_path
        if t.name in ("", ".", ".."):
            raise OutputError(up, f"{self.option}: expected a folder name")
        try:
            t.parent.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            msg = f"{self.option}: cannot create its parent folder"
            raise _user_error(up, e, msg) from None
        if not t.parent.is_dir():
            raise OutputError(up, f"{self.option}: its parent is not a folder")
        try:
            self._lock.acquire()
        except OSError as e:
            raise _user_error(
                up, e, f"{self.option}: cannot create the lock {self._lock.path.name}"
            ) from None
        try:
            self._vet()
            self._clean_stale()
            try:
                self.stage = _unique_dir(t.parent, f".{t.name}.partial-")
                (self.stage / PARTIAL_MARKER).write_text(f"pid {os.getpid()}\n")
            except OSError as e:
                raise _user_error(up, e, f"{self.option}: cannot write here") from None
        except BaseException:
            self.close()
            raise

    def _vet(self) -> None:
        t, up = self.target, self.user_path
        if t.is_symlink():
            raise OutputError(
                up, f"{self.option} is a symbolic link; jaxcave does not follow it"
            )
        if not t.exists():
            self._replace = None
            return
        if not t.is_dir():
            raise OutputError(up, f"{self.option} exists and is not a folder")
        if not any(t.iterdir()):
            self._replace = "empty"
            return
        ok, why = folder_matches_manifest(t)
        if ok:
            self._replace = "ours"
            return
        if not self.force:
            raise OutputError(
                up,
                f"{self.option} exists, is not empty and is not an unchanged jaxcave "
                f"output: {why}; "
                "choose another folder, or --force to move it aside (nothing is "
                "deleted)",
            )
        self._replace = "aside"

    def _clean_stale(self) -> None:
        """Remove the partial folders of killed runs on this target (we hold its
        lock, so no live run owns them); report foreign look-alikes."""
        t = self.target
        for p in t.parent.glob(f".{t.name}.partial-*"):
            if p.is_symlink() or not p.is_dir():
                continue
            if (p / PARTIAL_MARKER).is_file():
                shutil.rmtree(p)
                self._note(f"removed {p.name}, left by an interrupted run")
            else:
                self._note(f"{p} looks like a partial output but carries no "
                                  "jaxcave marker; left as it is")  # fmt: skip

    # ---------------------------------------------------------------- writing
    @contextlib.contextmanager
    def writing(self, rel: str):
        """Wrap the writing of ``rel`` (a file or folder in the stage): a disk
        error names the file at the target, not the hidden stage."""
        try:
            yield self.stage / rel
        except OSError as e:
            # ENOSPC, EDQUOT, EIO...: the user's name of the file, not the stage's
            name = self.target / rel
            if e.filename and self.stage is not None:
                with contextlib.suppress(ValueError):
                    name = self.target / Path(e.filename).relative_to(self.stage)
            raise _user_error(
                name, e, f"cannot write (nothing was written to {self.user_path})"
            ) from None

    def commit(self) -> Path:
        """Write the manifest, move the stage into place; returns the target.

        Ctrl-C and SIGTERM are held back while the folders are renamed (they take
        effect right after), so an interruption never leaves the target missing
        between the two renames."""
        with _signals_held():
            return self._commit()

    def _commit(self) -> Path:
        assert self.stage is not None and not self._committed
        t = self.target
        (self.stage / PARTIAL_MARKER).unlink()
        try:
            write_manifest(self.stage)
        except OSError as e:
            raise _user_error(t / MANIFEST, e, "cannot write") from None
        # re-vet under the lock: the user may have changed the folder meanwhile
        self._vet()
        old = None
        if self._replace == "empty":
            with contextlib.suppress(OSError):
                t.rmdir()
        elif self._replace == "ours":
            old = _unique_dir(t.parent, f".{t.name}.old-")
            os.rmdir(old)
            t.rename(old)
        elif self._replace == "aside":
            stamp = time.strftime("%Y%m%d-%H%M%S")
            aside = t.with_name(f"{t.name}.replaced-{stamp}")
            n = 1
            while aside.exists() or aside.is_symlink():
                n += 1
                aside = t.with_name(f"{t.name}.replaced-{stamp}-{n}")
            t.rename(aside)
            self._note(f"--force: moved the earlier contents of {t} to {aside}")
        self.stage.rename(t)
        self.stage = None
        self._committed = True
        if old is not None:
            man = _read_manifest(old) or {"files": {}}
            kept = _remove_own(old, man)
            if kept:
                self._note(
                    f"kept {old} (it holds {kept[0]!r}, changed or not jaxcave's)"
                )
        return t

    def close(self) -> None:
        """Remove an uncommitted stage and release the lock."""
        if self.stage is not None and self.stage.exists():
            shutil.rmtree(self.stage, ignore_errors=True)
            self.stage = None
        self._lock.release()

    def _note(self, text: str) -> None:
        # said at once (on standard error), and kept in ``notes``
        self.notes.append(text)
        print(f"jaxcave: note: {text}", file=sys.stderr)
