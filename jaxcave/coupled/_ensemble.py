"""Replicates of the coupled simulation, run concurrently on the CPU cores.

:func:`simulate_coupled` is driven from the host period by period (stress every
``interval`` periods, the fragmentation hook in between), so an ensemble cannot be
one vmapped call as the flow-only one is. Its replicates are independent, though,
and XLA releases the GIL while it computes, so running them in a pool of host
threads keeps several cores busy. Each replicate depends only on its key: the
results are bit for bit those of sequential calls (tested).
"""

from __future__ import annotations

import os
from concurrent.futures import ThreadPoolExecutor

import jax
from tqdm import tqdm

from ..flow import BlockModel, Drawpoints, FlowParams
from ._simulate import CoupledResult, simulate_coupled

__all__ = ["simulate_coupled_ensemble"]


def simulate_coupled_ensemble(
    block_model: BlockModel,
    drawpoints: Drawpoints,
    schedule,
    flow_params: FlowParams,
    *,
    keys: jax.Array,
    workers: int | None = None,
    progress: bool | None = None,
    resume: list[CoupledResult] | None = None,
    **kwargs,
) -> list[CoupledResult]:
    """:func:`simulate_coupled` once per key, ``workers`` replicates at a time.

    Args:
        block_model, drawpoints, schedule, flow_params: as :func:`simulate_coupled`.
        keys: ``(R,)`` run keys; replicate ``r`` is exactly
            ``simulate_coupled(..., key=keys[r], **kwargs)``.
        workers: replicates run at once in host threads (default: the number of
            CPU cores, at most R). 1 runs them one after the other in this thread.
            The ``"native"`` flow backend always runs one at a time. Memory grows
            with ``workers`` (one flow state and stress field each).
        progress: a bar over periods (``workers = 1``) or over finished
            replicates (``workers > 1``); default tqdm's choice.
        resume: per replicate, the result of the earlier periods to continue
            (:func:`simulate_coupled`'s ``resume``), in key order.
        **kwargs: the other keywords of :func:`simulate_coupled` (``stress``,
            ``fragmentation``, ``probes``, ``period_days``, ``backend``,
            ``save_fields``, ``save_grids``); ``stress_key`` is derived per
            replicate (:func:`stress_key_for`) and cannot be given.

    Returns:
        The R :class:`CoupledResult` s in key order. Their ``timings`` are each
        replicate's own wall seconds; with ``workers > 1`` they overlap in time.
    """
    if "stress_key" in kwargs:
        raise ValueError(
            "stress_key: not accepted by an ensemble (each replicate derives its "
            "own from its key, stress_key_for(key))"
        )
    if "key" in kwargs:
        raise ValueError("key: give the replicates' keys as keys=")
    R = int(keys.shape[0]) if keys.ndim else 0
    if R < 1:
        raise ValueError(f"keys: expected a batch of >= 1 keys, got shape {keys.shape}")
    if workers is None:
        workers = min(R, os.cpu_count() or 1)
    if isinstance(workers, bool) or not isinstance(workers, int) or workers < 1:
        raise ValueError(f"workers: expected an integer >= 1, got {workers!r}")
    if kwargs.get("backend", "jax") == "native":
        workers = 1  # its C kernel is not known to be safe to run concurrently
    workers = min(workers, R)
    args = (block_model, drawpoints, schedule, flow_params)
    if resume is not None and len(resume) != R:
        raise ValueError(
            f"resume: expected {R} results (one per key), got {len(resume)}"
        )
    earlier = [None] * R if resume is None else list(resume)

    if workers == 1:
        return [
            simulate_coupled(*args, key=k, progress=progress, resume=r, **kwargs)
            for k, r in zip(keys, earlier, strict=True)
        ]

    def one(kr):
        k, r = kr
        return simulate_coupled(*args, key=k, progress=False, resume=r, **kwargs)

    bar = tqdm(
        total=R,
        desc="coupled replicates",
        disable=None if progress is None else not progress,
    )
    out = []
    # pool.map yields in key order; the first calls may trace and compile the same
    # steps concurrently (duplicated compile work, same compiled code)
    with bar:
        pool = ThreadPoolExecutor(max_workers=workers)
        try:
            for res in pool.map(one, list(zip(keys, earlier, strict=True))):
                out.append(res)
                bar.update()
        except BaseException:
            # Ctrl-C or an error: drop the replicates not started rather than
            # run them all before the exception can propagate
            pool.shutdown(wait=False, cancel_futures=True)
            raise
        pool.shutdown(wait=True)
    return out
