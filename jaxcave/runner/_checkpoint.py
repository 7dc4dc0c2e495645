"""Checkpoints of a long flow run, and resuming one bit for bit.

``jaxcave run SCENARIO --out DIR --checkpoint-every K`` simulates K periods at a
time and, after each chunk, writes the batched flow states and the history so far
to the hidden sibling folder ``.DIR.checkpoint/`` (``state.npz`` and ``meta.json``,
each replaced atomically). ``--resume`` continues from it. Because period ``p``
draws its randomness from ``fold_in(key, p)`` and the state carries everything else
(markers, owed tonnes, the extraction log), a resumed run is bit for bit the
uninterrupted one (tested). The checkpoint records the SHA-256 of every input file,
the seed and the replicates; resuming with anything different is refused. It is
removed when the run's outputs are complete.

Coupled scenarios (a ``[coupling]`` table) save every replicate's
:class:`jaxcave.coupled.CoupledResult` so far (flow and fragmentation states,
history, stress readings, reports) and resume with
:func:`jaxcave.coupled.simulate_coupled`'s ``resume``; with stress and
fragmentation, ``K`` must be a multiple of the stress interval.
"""

from __future__ import annotations

import json
import os
import shutil
from pathlib import Path

import jax
import numpy as np

from ._scenario import ScenarioError

__all__ = ["Checkpoint", "checkpoint_dir"]

FORMAT = 1


def checkpoint_dir(out: str | Path) -> Path:
    """The checkpoint folder of output folder ``out``: ``.NAME.checkpoint``."""
    out = Path(out).resolve()
    return out.with_name(f".{out.name}.checkpoint")


class Checkpoint:
    """Where and how often a run is checkpointed, and what it must match.

    Args:
        out: the run's output folder (the checkpoint is its hidden sibling).
        every: periods per chunk (>= 1).
        identity: what a resumed run must match (input hashes, seed, replicates,
            periods); stored in ``meta.json``.
    """

    def __init__(self, out: str | Path, every: int, identity: dict):
        if isinstance(every, bool) or not isinstance(every, int) or every < 1:
            raise ValueError(
                f"checkpoint_every: expected an integer >= 1 (periods), got {every!r}"
            )
        self.dir = checkpoint_dir(out)
        self.every = every
        self.identity = identity

    def exists(self) -> bool:
        return (self.dir / "meta.json").is_file()

    def save(self, tree, periods_done: int) -> None:
        """Write ``tree`` (states, history) after ``periods_done`` periods."""
        self.dir.mkdir(parents=True, exist_ok=True)
        leaves = jax.tree.leaves(tree)
        arrays = {f"leaf{i:04d}": np.asarray(x) for i, x in enumerate(leaves)}
        tmp = self.dir / "state.tmp.npz"
        np.savez(tmp, **arrays)
        os.replace(tmp, self.dir / "state.npz")
        meta = dict(self.identity, format=FORMAT, periods_done=int(periods_done))
        tmp = self.dir / "meta.tmp.json"
        tmp.write_text(json.dumps(meta, indent=2) + "\n")
        os.replace(tmp, self.dir / "meta.json")

    def _meta(self) -> dict:
        meta_path = self.dir / "meta.json"
        try:
            meta = json.loads(meta_path.read_text())
        except (OSError, ValueError) as e:
            msg = f"cannot read the checkpoint ({e})"
            raise ScenarioError(meta_path, msg) from None
        if meta.get("format") != FORMAT:
            raise ScenarioError(
                meta_path,
                f"checkpoint format {meta.get('format')!r}, expected {FORMAT}",
            )
        for k, want in self.identity.items():
            if meta.get(k) != want:
                raise ScenarioError(
                    meta_path,
                    f"--resume: this checkpoint was written by another run ({k} "
                    f"{_short(meta.get(k))} there, {_short(want)} now); remove "
                    f"{self.dir} or run without --resume",
                )
        return meta

    def load(self, template):
        """Read a checkpoint into the tree structure of ``template``, which also
        gives each leaf's dtype and rank (shapes grow with the periods done).

        Returns ``(tree, periods_done)``. Raises :class:`ScenarioError` when the
        checkpoint belongs to another run (inputs, seed, replicates, periods) or
        its arrays do not fit the template."""
        meta = self._meta()
        leaves, treedef = jax.tree.flatten(template)
        got = self._leaves()
        if len(got) != len(leaves) or any(
            g.dtype != np.asarray(w).dtype or g.ndim != np.ndim(w)
            for g, w in zip(got, leaves, strict=False)
        ):
            raise ScenarioError(self.dir / "state.npz", _MISMATCH)
        return jax.tree.unflatten(treedef, got), int(meta["periods_done"])

    def _leaves(self) -> list:
        with np.load(self.dir / "state.npz") as z:
            return [z[f"leaf{i:04d}"] for i in range(len(z.files))]

    def remove(self) -> None:
        shutil.rmtree(self.dir, ignore_errors=True)


_MISMATCH = (
    "the checkpoint's arrays do not match this scenario (written by another "
    "jaxcave version?); remove it or run without --resume"
)


def _short(v) -> str:
    s = json.dumps(v)
    return s if len(s) <= 80 else s[:77] + "..."
