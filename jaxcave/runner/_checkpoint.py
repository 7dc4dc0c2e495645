"""Checkpoints of a long run, and resuming one bit for bit.

``jaxcave run SCENARIO --out DIR --checkpoint-every K`` simulates K periods at a
time and, after each chunk, writes the run so far to the hidden sibling folder
``.DIR.checkpoint/`` as **one file**, ``checkpoint.jxc``, replaced atomically (a
unique temporary file opened with ``O_EXCL | O_NOFOLLOW`` inside the folder, then
renamed; the folder is refused when it is a symbolic link). ``--resume``
continues from it. Because period ``p`` draws its randomness from
``fold_in(key, p)`` and the state carries everything else (markers, owed tonnes,
the extraction log), a resumed run is bit for bit the uninterrupted one (tested).

The file is jaxcave's one checkpoint format (:mod:`jaxcave._checkpoint_file`,
format 2, also written by :func:`jaxcave.flow.save_checkpoint`)::

    b"JAXCAVE-CHECKPOINT\\n" | header length (uint64, little endian) |
    header (JSON: format, identity, periods_done, dtype and shape of every leaf) |
    the leaves' bytes (C order) | SHA-256 of everything before (32 bytes)

Nothing is unpickled. On load the checksum, the header, every leaf's dtype and
shape, and the contents are checked: for flow states the grid codes and ranges,
the conservation of parcels (every marker at most once, and the grid plus the
extraction log account for every parcel of the block model), the log against the
drawpoints' counts and the history, and that every float is finite. A damaged
checkpoint, one of an older format and one written by another run (the SHA-256
of every input file, the seed, the replicates, the periods) are refused with one
line naming the file. The checkpoint is removed when the run's outputs are
complete.

Flow-only and coupled runs (a ``[coupling]`` table) write the same file through
the same path (:meth:`Checkpoint.save_run`, :meth:`Checkpoint.load_run`): the
leaves are ``(states, history, coupled)``, the flow states batched over
replicates, their history ``(R, periods_done, ...)`` and, for coupled runs, the
rest of every replicate's :class:`jaxcave.coupled.CoupledResult` (fragmentation
state, stress readings, BCCM reports, timings; nothing for flow-only runs). Both
are validated the same way: the flow part by :func:`check_flow_states`, the
coupled part by :func:`check_coupled_parts` (shapes, dtypes, finiteness, the
reading periods, the fragmentation state against the block model). The identity
(:func:`run_identity`) names the kind of run too, so a coupled run never resumes
a flow-only checkpoint. A coupled run resumes with
:func:`jaxcave.coupled.simulate_coupled`'s ``resume``; with stress and
fragmentation, ``K`` must be a multiple of the stress interval.
"""

from __future__ import annotations

import contextlib
import json
import os
from pathlib import Path

import jax
import numpy as np

from .. import _checkpoint_file as _file
from .._checkpoint_file import FORMAT
from .._fs import OutputError
from ..flow._state import ROCK, SHARED_FIELDS, VOID, replicate
from ._errors import ScenarioError
from ._scenario import Scenario

__all__ = [
    "Checkpoint",
    "checkpoint_dir",
    "check_coupled_parts",
    "check_flow_states",
    "run_identity",
]

MAGIC = _file.MAGIC  # the file's first bytes (read by the tests)
FILE = "checkpoint.jxc"
_TMP = ".tmp-"
_DIRFLAGS = os.O_RDONLY | getattr(os, "O_DIRECTORY", 0) | _file.NOFOLLOW


def run_identity(
    scenario: Scenario,
    *,
    kind: str,
    seed: int,
    replicates: int,
    periods: int,
    backend: str,
) -> dict:
    """What a resumed run must share with the run that wrote the checkpoint: the
    SHA-256 of every input file, the kind of run (``"flow"`` or ``"coupled"``),
    the seed, the replicates, the periods and the flow kernel (another kernel
    draws other cells)."""
    return {
        "inputs": scenario.input_sha256(),
        "run": kind,
        "seed": seed,
        "replicates": replicates,
        "periods": periods,
        "backend": backend,
    }


def checkpoint_dir(out: str | Path) -> Path:
    """The checkpoint folder of output folder ``out``: ``.NAME.checkpoint``."""
    out = Path(os.path.abspath(out))
    return out.with_name(f".{out.name}.checkpoint")


class Checkpoint:
    """Where and how often a run is checkpointed, and what it must match.

    Args:
        out: the run's output folder (the checkpoint is its hidden sibling).
        every: periods per chunk (>= 1).
        identity: what a resumed run must match (:func:`run_identity`: input
            hashes, kind of run, seed, replicates, periods, kernel); stored in the
            header.
    """

    def __init__(self, out: str | Path, every: int, identity: dict):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(
                f"checkpoint_every: expected an integer >= 1 (periods), got {every!r}"
            )
        self.dir = checkpoint_dir(out)
        self.path = self.dir / FILE
        self.every = every
        self.identity = identity
        # refused here, before a run simulates anything (and again at each use:
        # the folder may be replaced while the run goes on)
        self._refuse_link()

    # ------------------------------------------------------------- the folder
    def _refuse_link(self) -> None:
        if self.dir.is_symlink():
            raise OutputError(
                self.dir,
                "the checkpoint folder is a symbolic link; jaxcave does not follow "
                "links it did not create (remove it)",
            )
        if self.dir.exists() and not self.dir.is_dir():
            raise OutputError(self.dir, "the checkpoint folder is not a folder")

    @contextlib.contextmanager
    def _dir_fd(self, create: bool):
        self._refuse_link()
        if create:
            with contextlib.suppress(FileExistsError):
                os.mkdir(self.dir, 0o777)  # the umask applies
        try:
            fd = os.open(self.dir, _DIRFLAGS)
        except OSError as e:
            raise OutputError(
                self.dir, f"cannot open the checkpoint folder: {e.strerror}"
            ) from None
        try:
            yield fd
        finally:
            os.close(fd)

    def exists(self) -> bool:
        self._refuse_link()
        old = (self.dir / "meta.json").exists() or (self.dir / "state.npz").exists()
        return self.path.exists() or self.path.is_symlink() or old

    # ------------------------------------------------------------------ save
    def save(self, tree, periods_done: int) -> None:
        """Write ``tree`` (e.g. states and history) after ``periods_done`` periods,
        as one file replaced atomically."""
        paths, leaves = _file.flatten(tree)
        header = {
            "format": FORMAT,
            "identity": self.identity,
            "periods_done": int(periods_done),
            # the path names the leaf in messages (and for a reader of the file)
            "leaves": _file.leaf_specs(paths, leaves),
        }
        with self._dir_fd(create=True) as dfd:
            try:
                _file.write_atomic(self.dir, dfd, FILE, _TMP, header, leaves)
            except OSError as e:
                raise OutputError(
                    self.path, f"cannot write the checkpoint: {e.strerror or e}"
                ) from None

    # ------------------------------------------------------------------ load
    def _damaged(self, why: str) -> ScenarioError:
        return ScenarioError(
            self.path,
            f"damaged checkpoint ({why}); remove {self.dir} or run without --resume",
        )

    def _read(self) -> tuple[dict, bytes]:
        if (self.dir / "meta.json").exists() and not self.path.exists():
            raise ScenarioError(
                self.dir / "meta.json",
                f"checkpoint format 1 (an older jaxcave), expected {FORMAT}; remove "
                f"{self.dir} or run without --resume",
            )
        try:
            raw = _file.read_nofollow(self.path)
        except OSError as e:
            raise ScenarioError(
                self.path, f"cannot read the checkpoint: {e.strerror}"
            ) from None
        try:
            return _file.decode(raw)
        except _file.Damaged as e:
            raise self._damaged(str(e)) from None

    def header(self) -> dict:
        """The checkpoint's header (format, identity, ``periods_done``, the
        leaves' dtypes and shapes), after checking the file's checksum."""
        self._refuse_link()
        return self._read()[0]

    def _check_header(self, header: dict) -> int:
        if header.get("format") != FORMAT:
            raise ScenarioError(
                self.path,
                f"checkpoint format {header.get('format')!r}, expected {FORMAT}",
            )
        ident = header.get("identity")
        if not isinstance(ident, dict):
            raise self._damaged("no identity")
        for k, want in self.identity.items():
            if k not in ident:
                raise ScenarioError(
                    self.path,
                    f"--resume: this checkpoint does not record the {k!r} of its "
                    f"run (written by an older jaxcave?); remove {self.dir} or run "
                    "without --resume",
                )
            if ident.get(k) != want:
                raise ScenarioError(
                    self.path,
                    f"--resume: this checkpoint was written by another run ({k} "
                    f"{_short(ident.get(k))} there, {_short(want)} now); remove "
                    f"{self.dir} or run without --resume",
                )
        done = header.get("periods_done")
        P = self.identity.get("periods")
        if (
            isinstance(done, bool)
            or not isinstance(done, int)
            or done < 1
            or (P is not None and done > P)
        ):
            raise self._damaged(f"periods_done {done!r}, expected 1..{P}")
        return done

    def load(self, template, validate=None):
        """Read a checkpoint into the tree structure of ``template``, which also
        gives each leaf's dtype and rank (shapes grow with the periods done).

        Args:
            template: a tree of the saved structure.
            validate: ``validate(tree, periods_done)`` raising ``ValueError`` when
                the contents are not a state this run can reach (e.g.
                :func:`check_flow_states`).

        Returns ``(tree, periods_done)``. Raises :class:`ScenarioError` naming the
        file when the checkpoint is damaged, of another format, of another run
        (inputs, seed, replicates, periods) or its arrays do not fit."""
        self._refuse_link()
        header, payload = self._read()
        done = self._check_header(header)
        want, treedef = jax.tree.flatten(template)
        names = [
            jax.tree_util.keystr(k)
            for k, _ in jax.tree_util.tree_flatten_with_path(template)[0]
        ]
        try:
            got = _file.unpack_leaves(header.get("leaves"), payload, want, names,
                                      same_shape=False)  # fmt: skip
        except _file.Mismatch as e:
            msg = _MISMATCH if e.detail is None else f"{_MISMATCH} ({e.detail})"
            raise ScenarioError(self.path, msg) from None
        except _file.Damaged as e:
            raise self._damaged(str(e)) from None
        tree = jax.tree.unflatten(treedef, got)
        if validate is not None:
            try:
                validate(tree, done)
            except ValueError as e:
                raise self._damaged(str(e)) from None
        return tree, done

    # ------------------------------------------------------------ a run's state
    def save_run(self, states, history, coupled, periods_done: int) -> None:
        """Save a run after ``periods_done`` periods: ``states`` (batched, leading
        axis R), ``history`` (``(R, periods_done, ...)``) and ``coupled`` (None for
        a flow-only run, else one :class:`jaxcave.coupled.CoupledResult` per
        replicate with its ``state`` and ``history`` left out)."""
        self.save((states, history, coupled), periods_done)

    def load_run(
        self,
        initial,
        template,
        *,
        parcels_fixed: bool = True,
        check_coupled=None,
        cave_of=None,
    ):
        """Load what :meth:`save_run` wrote and check it is a state this run can
        reach: the flow part with :func:`check_flow_states` from ``initial`` (the
        unbatched :func:`jaxcave.flow.init_state`), the coupled part with
        ``check_coupled(coupled, periods_done)`` (:func:`check_coupled_parts`).

        Args:
            initial: the run's initial flow state.
            template: ``(states, history, coupled)`` of the saved structure,
                dtypes and ranks (shapes grow with the periods done).
            parcels_fixed: the parcels' properties cannot change (no
                fragmentation).
            check_coupled: validator of the coupled part, or None.
            cave_of: ``[cave]`` runs: ``cave_of(coupled)`` gives the batched
                :class:`jaxcave.flow.CaveState` saved with the run, against which
                the caved cells and the parcels are checked.

        Returns ``(states, history, coupled, periods_done)``. Raises
        :class:`ScenarioError` naming the file (one line) when there is no
        checkpoint, or it is damaged, of another format or of another run.
        """
        if not self.exists():
            raise ScenarioError(
                self.dir, "--resume: no checkpoint of this output folder to resume"
            )

        def validate(tree, done):
            states, history, coupled = tree
            caves = None if cave_of is None else cave_of(coupled)
            check_flow_states(states, history, initial, done,
                              parcels_fixed=parcels_fixed, caves=caves)  # fmt: skip
            if check_coupled is not None:
                check_coupled(coupled, done)

        (states, history, coupled), done = self.load(template, validate=validate)
        return states, history, coupled, done

    def remove(self) -> None:
        """Delete the checkpoint file (and this run's temporary files) and the
        folder when that leaves it empty; nothing else is touched."""
        if not self.dir.is_dir() or self.dir.is_symlink():
            return
        with self._dir_fd(create=False) as dfd:
            for name in os.listdir(dfd):
                if name == FILE or name.startswith(_TMP):
                    with contextlib.suppress(OSError):
                        os.unlink(name, dir_fd=dfd)
        with contextlib.suppress(OSError):
            self.dir.rmdir()


_MISMATCH = (
    "the checkpoint's arrays do not match this scenario (written by another "
    "jaxcave version?); remove it or run without --resume"
)


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 80 else s[:77] + "..."


# ---------------------------------------------------------------------------
# the contents: a flow state this run can reach


def check_flow_states(states, history, initial, periods_done: int, *,
                      parcels_fixed: bool = True, caves=None) -> None:  # fmt: skip
    """Raise ``ValueError`` unless ``states`` (batched, leading axis R) and
    ``history`` (``(R, periods_done, ...)``) are what a run from ``initial`` (the
    unbatched :func:`jaxcave.flow.init_state`) can reach after ``periods_done``
    periods.

    Checks: every shape and dtype (the history's whole shape, per-period axes
    included); ``period``; grid codes and ranges; solid rock unchanged; parcel
    conservation (each marker at most once in grid and log together, and
    together exactly the parcels of ``initial``); the log's drawpoints and
    periods and its counts per drawpoint against ``emit_count`` and the history;
    voids in flight on VOID cells; every float leaf of state and history finite
    (the score included; NaN only where ``initial`` has it, and in the history's
    d50 and attribute means only where no cell was drawn); with
    ``parcels_fixed`` (flow-only runs), the parcels' properties unchanged.
    With ``caves`` (the batched :class:`jaxcave.flow.CaveState` of a ``[cave]``
    run), solid rock may only have caved: a cell is rock unless its block caved
    (``caved_period``), and the parcels are those of the blocks with
    ``has_parcel``, whose cave record must cover the initial parcels.
    """
    names = [f for f in type(initial).__dataclass_fields__ if f != "geometry"]
    lead = np.shape(states.grid)[0]
    for f in names:
        a, w = np.asarray(getattr(states, f)), np.asarray(getattr(initial, f))
        # the parcel tables every replicate shares may be kept as one copy
        shared_ok = f in SHARED_FIELDS and a.shape == w.shape
        if (a.shape != (lead, *w.shape) and not shared_ok) or a.dtype != w.dtype:
            raise ValueError(
                f"state {f}: shape {a.shape} {a.dtype}, expected "
                f"{(lead, *w.shape)} {w.dtype}"
            )
    geo = initial.geometry
    g0 = np.asarray(initial.grid)
    markers0 = np.sort(g0[g0 >= 0])
    N = np.asarray(initial.parcel_material).shape[0]
    D, L = geo.n_drawpoints, geo.log_capacity
    _check_history(history, initial, lead, periods_done)
    for r in range(lead):
        s = jax.tree.map(np.asarray, replicate(states, r))
        where = f"replicate {r}: " if lead > 1 else ""
        if int(s.period) != periods_done:
            raise ValueError(f"{where}period {int(s.period)}, expected {periods_done}")
        for f in ("parcel_density", "parcel_distance", "owed", "ref_tonnes", "score"):
            if not np.all(np.isfinite(getattr(s, f))):
                raise ValueError(f"{where}state {f}: not finite")
        # NaN only where the block model has it (a parcel without a value)
        for f in ("parcel_d50", "parcel_attributes"):
            a, w = getattr(s, f), np.asarray(getattr(initial, f))
            if np.any(np.isinf(a)) or np.any(np.isnan(a) & ~np.isnan(w)):
                raise ValueError(f"{where}state {f}: not finite")
        if np.any(s.parcel_distance < 0):
            raise ValueError(f"{where}state parcel_distance: negative")
        if parcels_fixed:
            for f in ("parcel_material", "parcel_density", "parcel_d50",
                      "parcel_attributes", "dp_cells"):  # fmt: skip
                if not np.array_equal(
                    getattr(s, f), np.asarray(getattr(initial, f)), equal_nan=True
                ):
                    raise ValueError(f"{where}state {f}: changed")
        g = s.grid
        if np.any(g < ROCK) or np.any(g >= N):
            raise ValueError(f"{where}state grid: codes out of range")
        want0 = markers0
        if caves is None:
            if not np.array_equal(g == ROCK, g0 == ROCK):
                raise ValueError(f"{where}state grid: solid rock changed")
        else:
            cv = jax.tree.map(lambda x, r=r: np.asarray(x)[r], caves)
            has, cp = np.asarray(cv.has_parcel), np.asarray(cv.caved_period)
            want0 = np.nonzero(has)[0].astype(markers0.dtype)
            if (
                has.shape != (N,)
                or np.any(g[g0 != ROCK] == ROCK)
                or not np.all(has[markers0])
                or np.any(cp[has] < 0)
                or np.any(cp > periods_done)
                or np.any(cp[np.asarray(cv.solid)] >= 0)
            ):
                raise ValueError(f"{where}cave state: does not fit the grid")
        n = int(s.log_count)
        if not 0 <= n <= L:
            raise ValueError(f"{where}state log_count {n}, expected 0..{L}")
        logged = s.log_marker[:n]
        here = np.concatenate([g[g >= 0], logged])
        if np.any(logged < 0) or not np.array_equal(np.sort(here), want0):
            raise ValueError(
                f"{where}parcels not conserved (grid + extraction log: {here.size} "
                f"markers, {np.unique(here).size} distinct, expected the "
                f"{want0.size} of the block model)"
            )
        if np.any(s.log_marker[n:] != -1):
            raise ValueError(f"{where}state log_marker: entries past log_count")
        ld, lp = s.log_drawpoint[:n], s.log_period[:n]
        if np.any((ld < 0) | (ld >= D)) or np.any((lp < 0) | (lp >= periods_done)):
            raise ValueError(f"{where}state log: drawpoint or period out of range")
        emitted = np.bincount(ld, minlength=D)
        if not np.array_equal(emitted, s.emit_count):
            raise ValueError(f"{where}state emit_count: does not match the log")
        cells = np.asarray(history.cells)[r].sum(axis=0)
        if not np.array_equal(cells, s.emit_count):
            raise ValueError(f"{where}history cells: do not match the log")
        act = s.slot_active
        pos = s.slot_pos[act]
        if np.any((pos < 0) | (pos >= g.size)) or np.any(g[pos] != VOID):
            raise ValueError(f"{where}state voids in flight: not on void cells")
        if int(np.sum(g == VOID)) != int(act.sum()):
            raise ValueError(f"{where}state grid: voids without a slot")
        d50 = s.parcel_d50[g[g >= 0]]
        if not np.all(np.isfinite(d50) & (d50 > 0)):
            raise ValueError(f"{where}state parcel_d50: not finite and > 0")


def _check_history(history, initial, lead: int, periods_done: int) -> None:
    """Every leaf of the per-period history: its whole shape ``(R, periods_done,
    per-period shape)`` and dtype kind, its floats finite (a mean over the cells
    drawn, d50 and the attributes, may be NaN only where the drawpoint drew no
    cell that period, or for an attribute the block model lacks somewhere), and
    counts and tonnes drawn >= 0."""
    geo = initial.geometry
    D, M, A = geo.n_drawpoints, geo.n_materials, len(geo.attribute_names)
    per_period = {
        "tonnes": (D,), "tonnes_by_material": (D, M), "cells": (D,), "d50": (D,),
        "attributes": (D, A), "owed": (D,), "exhausted": (D,), "sweeps": (),
        "moves": (),
    }  # fmt: skip
    fields = list(type(history).__dataclass_fields__)
    for f in fields:
        h = np.asarray(getattr(history, f))
        want = (lead, periods_done, *per_period.get(f, h.shape[2:]))
        if h.shape != want:
            raise ValueError(f"history {f}: shape {h.shape}, expected {want}")
        if h.dtype.kind not in "biuf":
            raise ValueError(f"history {f}: dtype {h.dtype}, expected numbers")
    cells = np.asarray(history.cells)
    drew = cells > 0
    # attributes some parcel lacks (NaN in the block model) may average to NaN
    lacking = np.any(np.isnan(np.asarray(initial.parcel_attributes)), axis=1)
    for f in fields:
        h = np.asarray(getattr(history, f))
        if h.dtype.kind != "f":
            continue
        if f == "d50":
            bad = np.isinf(h) | (np.isnan(h) & drew)
        elif f == "attributes":
            bad = np.isinf(h) | (np.isnan(h) & drew[..., None] & ~lacking)
        else:
            bad = ~np.isfinite(h)
        if np.any(bad):
            r, p, *rest = (int(i) for i in np.argwhere(bad)[0])
            at = f" at drawpoint {rest[0]}" if rest else ""
            raise ValueError(
                f"history {f}: not finite (replicate {r}, period {p}{at}, "
                f"{h[(r, p, *rest)]!r})"
            )
    # (owed may be negative: a cell drawn beyond the tonnes owed is carried)
    for f in ("tonnes", "tonnes_by_material", "cells", "sweeps", "moves"):
        if f in fields and np.any(np.asarray(getattr(history, f)) < 0):
            raise ValueError(f"history {f}: negative")
    if np.any(np.asarray(history.d50)[drew] <= 0):
        raise ValueError("history d50: not > 0 where cells were drawn")


# ---------------------------------------------------------------------------
# the contents: the coupled part of a run this run can reach

# CoupledResult fields and how their leading axis grows: with the periods done,
# with the stress readings (1 + periods // interval), or not at all
_PER_PERIOD = ("frag_report", "cave_history")
_PER_READING = ("probes", "load_balance", "stress_fields", "grids")
_FIXED = ("frag_state", "timings", "cave_state")


def check_coupled_parts(parts, template, initial, periods_done: int, *,
                        interval: int | None) -> None:  # fmt: skip
    """Raise ``ValueError`` unless ``parts`` (one per replicate: a
    :class:`jaxcave.coupled.CoupledResult` without ``state`` and ``history``) fit a
    coupled run from ``initial`` after ``periods_done`` periods.

    ``template`` is one such part of a run of this scenario (any number of
    periods): it gives every leaf's dtype and its shape past the leading axis,
    and where the run writes NaN (a drawpoint that drew nothing). Checks: the
    number of replicates; every leaf's dtype and shape (the reports
    ``(periods_done, ...)``, the stress readings ``(1 + periods_done //
    interval, ...)``, the fragmentation state and timings as the template's);
    no infinite value, and NaN only where the template has NaN; the reading
    periods ``0, interval, 2 interval, ...`` and the cumulative tonnes at them
    non-decreasing; stress-time and tonnes >= 0; the initial d50 of the
    fragmentation state that of the block model.
    """
    if not isinstance(parts, list | tuple) or not parts:
        raise ValueError("coupled part: missing")
    readings = None if interval is None else 1 + periods_done // interval
    d50 = np.asarray(initial.parcel_d50)
    for r, part in enumerate(parts):
        where = f"replicate {r}: " if len(parts) > 1 else ""
        for group, lead in (
            (_PER_PERIOD, periods_done),
            (_PER_READING, readings),
            (_FIXED, None),
        ):
            for name in group:
                _check_like(f"{where}{name}", getattr(part, name),
                            getattr(template, name), lead)  # fmt: skip
        pr = part.probes
        if pr is not None:
            want = np.arange(readings) * interval
            if not np.array_equal(np.asarray(pr.period), want):
                raise ValueError(
                    f"{where}probes period: {np.asarray(pr.period).tolist()}, "
                    f"expected {want.tolist()}"
                )
            if np.any(np.diff(np.asarray(pr.mass_drawn_t)) < 0):
                raise ValueError(f"{where}probes mass_drawn_t: decreasing")
        fs = part.frag_state
        if fs is not None:
            if np.any(np.asarray(fs.stress_time) < 0):
                raise ValueError(f"{where}frag_state stress_time: negative")
            if not np.array_equal(np.asarray(fs.d50_initial), d50, equal_nan=True):
                raise ValueError(f"{where}frag_state d50_initial: changed")
        rep = part.frag_report
        if rep is not None and np.any(np.asarray(rep["tonnes"]) < 0):
            raise ValueError(f"{where}frag_report tonnes: negative")
        if any(float(v) < 0 for v in part.timings.values()):
            raise ValueError(f"{where}timings: negative")


def _check_like(name: str, got, want, lead: int | None) -> None:
    """``got`` has ``want``'s structure (the loader guarantees it), dtypes and
    shapes (leading axis ``lead`` unless None), no inf, NaN only where ``want``
    has NaN."""
    if (got is None) != (want is None):
        raise ValueError(f"{name}: {'missing' if got is None else 'unexpected'}")
    paths = jax.tree_util.tree_flatten_with_path(got)[0]
    for (path, a), w in zip(paths, jax.tree.leaves(want), strict=True):
        a, w = np.asarray(a), np.asarray(w)
        leaf = name + jax.tree_util.keystr(path)
        shape = w.shape if lead is None or w.ndim == 0 else (lead, *w.shape[1:])
        if a.dtype != w.dtype or a.shape != shape:
            raise ValueError(
                f"{leaf}: shape {a.shape} {a.dtype}, expected {shape} {w.dtype}"
            )
        if a.dtype.kind in "fc":
            if np.any(np.isinf(a)):
                raise ValueError(f"{leaf}: infinite")
            if np.any(np.isnan(a)) and not np.any(np.isnan(w)):
                raise ValueError(f"{leaf}: not finite")
