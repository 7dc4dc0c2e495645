"""Run a scenario: output folder, parse, inputs, simulate, report.

:func:`run` is the ``jaxcave run`` command and reads as the pipeline: it loads the
scenario (:mod:`._scenario`), builds the inputs (:mod:`._inputs`), opens the
output folder (:class:`jaxcave._fs.OutputFolder`: locked, vetted and staged
before the simulation), simulates (:mod:`._simulate`, with a checkpoint from
:mod:`._checkpoint` when asked) and writes the outputs (:mod:`._outputs`).
"""

from __future__ import annotations

import time
from pathlib import Path

from .._fs import OutputError, OutputFolder
from ._checkpoint import Checkpoint, run_identity
from ._inputs import build_inputs
from ._outputs import write_outputs
from ._scenario import Scenario, load_scenario
from ._simulate import SEED_MAX, check_count, simulate_scenario

__all__ = ["run"]


def _refuse_inputs_inside(sc: Scenario, out: Path) -> None:
    """An output folder that holds the scenario's own inputs is never replaced
    (nor moved aside), whatever ``force`` says."""
    t = Path(out).absolute().resolve()
    for role, p in sc.input_files().items():
        q = Path(p).resolve()
        if q == t or t in q.parents:
            raise OutputError(
                out,
                f"--out holds the scenario's input {role} ({q.name}); choose "
                "another output folder",
            )


def run(
    scenario: str | Path | Scenario,
    out: str | Path,
    *,
    replicates: int | None = None,
    seed: int | None = None,
    progress: bool | None = None,
    workers: int | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    force: bool = False,
    backend: str | None = None,
) -> Path:
    """Load, check, simulate and write a scenario: the ``jaxcave run`` command.

    Every input is read and checked, and the output folder locked, vetted and
    staged (:class:`jaxcave._fs.OutputFolder`), before the simulation starts. With
    ``checkpoint_every`` (periods), the run saves its states to
    ``.OUT.checkpoint/`` after every chunk; ``resume`` continues from there (bit
    for bit the uninterrupted run). The checkpoint is removed once the outputs
    are complete. ``force`` moves an output folder that is not an unchanged
    earlier jaxcave output aside instead of refusing it. Returns the output
    folder.
    """
    t0 = time.perf_counter()
    # 1. parse the scenario, 2. build the inputs: every input read and checked
    sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    inputs = build_inputs(sc)
    _refuse_inputs_inside(sc, Path(out))
    R = (
        sc.replicates
        if replicates is None
        else check_count(replicates, "replicates", 1)
    )
    seed = sc.seed if seed is None else check_count(seed, "seed", 0, SEED_MAX)
    backend = sc.backend if backend is None else backend
    # the output folder: locked, vetted and staged before the simulation
    with OutputFolder(out, force=force) as folder:
        t_read = time.perf_counter() - t0
        ckpt = None
        if checkpoint_every is not None or resume:
            identity = run_identity(
                sc,
                kind=("flow" if inputs.coupling is None else "coupled")
                + ("" if inputs.cave is None else "+cave"),
                seed=seed,
                replicates=R,
                periods=len(inputs.periods),
                backend=backend,
            )
            P = len(inputs.periods)
            ckpt = Checkpoint(out, P if checkpoint_every is None else checkpoint_every,
                              identity)  # fmt: skip
        # 3. simulate (writes nothing but the checkpoint)
        result = simulate_scenario(
            inputs,
            replicates=R,
            seed=seed,
            progress=progress,
            workers=workers,
            checkpoint=ckpt,
            resume=resume,
            backend=backend,
        )
        # 4. report: every output file, then the folder is renamed into place
        path = write_outputs(result, out, timings={"read_s": t_read}, folder=folder)
        if ckpt is not None:
            ckpt.remove()  # the outputs are complete
    return path
