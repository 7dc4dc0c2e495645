"""``jaxcave optimize SCENARIO``: the command line of
:func:`jaxcave.runner.optimize_scenario` (wired into :mod:`jaxcave._cli`)."""

from __future__ import annotations

import sys
import time

__all__ = ["add_optimize_parser"]


def _cmd_optimize(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # as jaxcave run accounts tonnes
    from . import runner

    start = time.perf_counter()
    sc = runner.load_scenario(args.scenario)
    out = runner.optimize_scenario(
        sc,
        args.out,
        steps=args.steps,
        replicates=args.replicates,
        seed=args.seed,
        progress=False if args.no_progress else None,  # None: bar on terminals
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        force=args.force,
    )
    from .runner._optimize import resplit_notes

    for note in resplit_notes(sc):
        print(f"jaxcave: note: {note}", file=sys.stderr)
    res = out.result
    print(
        f"objective (ensemble mean of each step's fresh keys): step 0 "
        f"{res.objective[0]:.6g} +- {res.objective_se[0]:.2g}, last step "
        f"{res.objective[-1]:.6g} +- {res.objective_se[-1]:.2g}; "
        f"{abs(res.schedule - res.initial).sum() / 2:.6g} t moved"
    )
    print(
        f"wrote {out.folder} (schedule: {out.schedule_file.name}); ran in "
        f"{time.perf_counter() - start:.1f} s"
    )
    return 0


def add_optimize_parser(sub, nonneg_int, seed_max, add_force) -> None:
    """The ``optimize`` subcommand on the subparsers ``sub``."""
    p = sub.add_parser(
        "optimize",
        help="optimise a scenario's draw schedule for its [optimize] objective",
        description="Maximise the expected [optimize] objective of SCENARIO (value "
        "of the metal of the priced grades, discounted per period, minus a "
        "dilution penalty per tonne of diluent; without the table: tonnes of "
        "metal) over its schedule by projected adam steps on score-function "
        "gradients (Bernoulli cell counts, fresh keys each step). Kept exactly: "
        "each period's production and [draw_control] max_rate_t; a HOD limit or "
        "uniformity band is refused. Writes into DIR the optimised schedule in "
        "the scenario's schedule form and file name (jaxcave run reads it), "
        "optimize_steps.csv, schedule_change.csv and optimize_summary.json.",
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="the scenario file")
    p.add_argument("--out", default="results/optimize", help="output folder")
    p.add_argument("--steps", type=nonneg_int(1), default=None, metavar="N",
                   help="gradient steps (default: [optimize] steps, else 30)",
                   )  # fmt: skip
    p.add_argument("--replicates", type=nonneg_int(2), default=None, metavar="R",
                   help="replicates per step (default: [optimize] replicates, "
                   "else 48)")  # fmt: skip
    p.add_argument("--seed", type=nonneg_int(0, seed_max), default=None,
                   metavar="S", help="seed (default: the scenario's run.seed)",
                   )  # fmt: skip
    p.add_argument("--no-progress", action="store_true",
                   help="no progress bar (shown on terminals only anyway)",
                   )  # fmt: skip
    p.add_argument("--checkpoint-every", type=nonneg_int(1), default=None,
                   metavar="K", help="save the optimiser state every K steps to "
                   ".DIR.optimize-checkpoint next to --out (removed when done)",
                   )  # fmt: skip
    p.add_argument("--resume", action="store_true",
                   help="continue from the checkpoint (same command line); the "
                   "result is bit for bit the uninterrupted one's")  # fmt: skip
    add_force(p)
    p.set_defaults(func=_cmd_optimize)
