"""``jaxcave optimize``: the scenario's draw schedule optimised for its
``[optimize]`` objective (:func:`jaxcave.planning.optimize_schedule`).

The scenario's inputs are built as for a run (:func:`build_inputs`: the schedule
after its ``[draw_control]`` rule), the objective is the discounted value of the
metal of the priced grades minus a dilution penalty per tonne of the scenario's
diluent (:class:`jaxcave.planning.MetalValue`, per period), and the constraints
kept exactly by projection after every step are: tonnes in ``[0, max_rate_t]``
per drawpoint and period (``[draw_control] max_rate_t``; without it, the
period's total) and each period's total equal to the starting schedule's. A
HOD limit or a uniformity band is refused (not a constraint this optimiser
keeps). Checkpoints every K steps go to ``.NAME.optimize-checkpoint`` next to the
output folder; ``resume`` continues one bit for bit.
"""

from __future__ import annotations

import dataclasses
import json
import os
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from .. import _checkpoint_file as ckf, io, planning
from .._fs import OutputFolder
from ._errors import ScenarioError
from ._inputs import FlowInputs, build_inputs
from ._optimize_spec import OptimizeSpec
from ._scenario import Scenario

__all__ = [
    "OPTIMIZE_STEPS",
    "SCHEDULE_CHANGE",
    "OPTIMIZE_SUMMARY",
    "ScenarioObjective",
    "optimize_inputs",
    "resplit_notes",
    "optimize_scenario",
    "scenario_objective",
]

OPTIMIZE_STEPS = "optimize_steps.csv"
SCHEDULE_CHANGE = "schedule_change.csv"
OPTIMIZE_SUMMARY = "optimize_summary.json"


class ScenarioObjective(eqx.Module):
    """Sum of :class:`jaxcave.planning.MetalValue` terms, one per priced grade
    (the dilution penalty in the first only); one value per period."""

    terms: tuple[planning.MetalValue, ...]

    def __call__(self, state, history) -> jax.Array:
        return sum(t(state, history) for t in self.terms)


def _spec(inputs: FlowInputs) -> OptimizeSpec:
    return inputs.scenario.optimize or OptimizeSpec()


def scenario_objective(inputs: FlowInputs, spec: OptimizeSpec | None = None):
    """The objective of ``spec`` (default: the scenario's ``[optimize]``) on the
    inputs' grades and diluent."""
    spec = _spec(inputs) if spec is None else spec
    prices = spec.prices or tuple((g, 1.0) for g in inputs.grade_names)
    if not prices:
        raise ScenarioError(
            inputs.scenario.path,
            "the block model reports no grade to value; give optimize.prices",
            field="optimize.prices",
        )
    terms = []
    for i, (g, price) in enumerate(prices):
        if g not in inputs.grade_names:
            raise ScenarioError(
                inputs.scenario.path,
                f"not a reported grade (expected one of {list(inputs.grade_names)}, "
                "block_model.grades)",
                field=f"optimize.prices.{g}",
                value=price,
            )
        terms.append(
            planning.MetalValue(
                g,
                price,
                grade_unit=spec.grade_unit,
                discount_rate=spec.discount_rate,
                dilution_penalty=spec.dilution_penalty if i == 0 else 0.0,
                diluent=tuple(inputs.diluent_ids),
            )
        )
    return ScenarioObjective(tuple(terms))


def _limits(inputs: FlowInputs) -> float | None:
    """The maximum rate per drawpoint and period (None: none); refuses the
    constraints this optimiser does not keep."""
    dc = inputs.scenario.draw_control
    if dc is None:
        return None
    if dc.hod_limit_m is not None:
        raise ScenarioError(
            inputs.scenario.path,
            "jaxcave optimize keeps the maximum rate and each period's production "
            "only, not a height-of-draw limit; remove it to optimise (jaxcave run "
            "applies it to the written schedule)",
            field="draw_control.hod_limit_m",
            value=dc.hod_limit_m,
        )
    if dc.strategy == "band":
        raise ScenarioError(
            inputs.scenario.path,
            "jaxcave optimize does not keep a uniformity band; expected strategy "
            '"schedule", "uniform" or "sequenced"',
            field="draw_control.strategy",
            value=dc.strategy,
        )
    return dc.max_rate_t


def _learning_rate(inputs: FlowInputs, spec: OptimizeSpec) -> float:
    if spec.learning_rate_t is not None:
        return float(spec.learning_rate_t)
    bm = inputs.block_model
    return 0.1 * float(np.asarray(bm.cell_tonnes)[np.asarray(bm.granular)].min())


def optimize_inputs(
    inputs: FlowInputs,
    *,
    key: jax.Array,
    spec: OptimizeSpec | None = None,
    steps: int | None = None,
    replicates: int | None = None,
    progress: bool | None = None,
    on_step=None,
    resume_from=None,
) -> planning.ScheduleOptimisation:
    """:func:`jaxcave.planning.optimize_schedule` on built scenario inputs, with
    the scenario's objective and constraints (module docstring)."""
    spec = _spec(inputs) if spec is None else spec
    max_rate = _limits(inputs)
    if max_rate is None:
        max_rate = inputs.schedule.sum(axis=1)[:, None]  # the period's total
    return planning.optimize_schedule(
        inputs.block_model,
        inputs.drawpoints,
        inputs.schedule,
        inputs.params,
        scenario_objective(inputs, spec),
        key=key,
        replicates=spec.replicates if replicates is None else replicates,
        steps=spec.steps if steps is None else steps,
        max_rate=max_rate,
        fixed_production=True,
        optimizer=optax.adam(_learning_rate(inputs, spec)),
        backend=inputs.scenario.backend,
        progress=progress,
        on_step=on_step,
        resume_from=resume_from,
    )


def checkpoint_path(out: str | Path) -> Path:
    """The checkpoint file of an optimisation writing to ``out``."""
    out = Path(os.path.abspath(out))
    return out.parent / f".{out.name}.optimize-checkpoint"


def _template(inputs: FlowInputs, spec: OptimizeSpec):
    x = jnp.asarray(np.asarray(inputs.schedule, float))
    with jax.numpy_dtype_promotion("standard"):
        opt = optax.adam(_learning_rate(inputs, spec)).init(x)
    empty = np.zeros(0)
    return planning.OptimiserState(0, np.asarray(x), opt, np.asarray(x), empty,
                                   empty, empty)  # fmt: skip


def _tree(state: planning.OptimiserState) -> dict:
    return {
        "schedule": state.schedule,
        "initial": state.initial,
        "opt_state": state.opt_state,
        "objective": state.objective,
        "objective_se": state.objective_se,
        "grad_norm": state.grad_norm,
    }


def _save(path: Path, state, run: dict) -> None:
    paths, leaves = ckf.flatten(_tree(state))
    header = {
        "format": ckf.FORMAT,
        "what": "jaxcave optimize",
        "run": run,
        "step": int(state.step),
        "leaves": ckf.leaf_specs(paths, leaves),
    }
    fd = os.open(path.parent, os.O_RDONLY)
    try:
        ckf.write_atomic(path.parent, fd, path.name, path.name + ".tmp-", header,
                         leaves)  # fmt: skip
    finally:
        os.close(fd)


def _load(path: Path, template, run: dict):
    try:
        raw = ckf.read_nofollow(path)
    except FileNotFoundError:
        raise ScenarioError(
            path, "--resume: no checkpoint to resume (run without --resume)"
        ) from None
    try:
        header, payload = ckf.decode(raw)
        if header.get("what") != "jaxcave optimize":
            raise ckf.Damaged("not a jaxcave optimize checkpoint")
        if header.get("run") != run:
            raise ScenarioError(
                path,
                "--resume: the checkpoint is of another optimisation (scenario, "
                "inputs, seed, steps or replicates differ); expected the same "
                "command line",
            )
        names, want = ckf.flatten(_tree(template))
        leaves = ckf.unpack_leaves(header["leaves"], payload, want, names,
                                   same_shape=False)  # fmt: skip
    except (ckf.Damaged, ckf.Mismatch) as e:
        raise ScenarioError(path, f"--resume: damaged checkpoint: {e}") from None
    tree = jax.tree.unflatten(jax.tree.structure(_tree(template)), leaves)
    return planning.OptimiserState(
        step=int(header["step"]),
        schedule=tree["schedule"],
        opt_state=tree["opt_state"],
        initial=tree["initial"],
        objective=tree["objective"],
        objective_se=tree["objective_se"],
        grad_norm=tree["grad_norm"],
    )


def resplit_notes(scenario: Scenario) -> list[str]:
    """What a run of the written schedule under this scenario would change."""
    dc = scenario.draw_control
    if dc is None or dc.strategy == "schedule":
        return []
    return [
        f"[draw_control] strategy {dc.strategy!r} re-splits each period's tonnes "
        "when jaxcave run reads the written schedule; to draw it as optimised, "
        'run it with strategy = "schedule"'
    ]


@dataclasses.dataclass(frozen=True)
class OptimizeOutput:
    """What :func:`optimize_scenario` wrote.

    Attributes:
        folder: the output folder.
        schedule_file: the optimised schedule in it (the scenario's form).
        result: the :class:`jaxcave.planning.ScheduleOptimisation`.
    """

    folder: Path
    schedule_file: Path
    result: planning.ScheduleOptimisation


def optimize_scenario(
    scenario: Scenario,
    out: str | Path,
    *,
    steps: int | None = None,
    replicates: int | None = None,
    seed: int | None = None,
    progress: bool | None = None,
    checkpoint_every: int | None = None,
    resume: bool = False,
    force: bool = False,
) -> OptimizeOutput:
    """Optimise the scenario's schedule and write, into ``out`` (complete or not
    at all): the schedule in the scenario's schedule form and file name (long or
    MassFlow wide; ``jaxcave run`` reads it), ``optimize_steps.csv`` (objective
    mean and standard error per step, gradient norm), ``schedule_change.csv``
    (initial and optimised tonnes per period and drawpoint) and
    ``optimize_summary.json``. Steps, replicates and seed default to
    ``[optimize]`` and ``[run] seed``."""
    start = time.perf_counter()
    inputs = build_inputs(scenario)
    spec = _spec(inputs)
    steps = spec.steps if steps is None else int(steps)
    replicates = spec.replicates if replicates is None else int(replicates)
    seed = scenario.seed if seed is None else int(seed)
    plan = io.read_schedule_csv(
        scenario.schedule, list(inputs.drawpoints.names), decimal=scenario.decimal
    )
    ck = checkpoint_path(out)
    run = {
        "inputs": scenario.input_sha256(),
        "seed": seed,
        "steps": steps,
        "replicates": replicates,
        "optimize": spec.as_dict(),
    }
    with OutputFolder(out, force=force) as folder:
        resume_from = _load(ck, _template(inputs, spec), run) if resume else None

        def on_step(state):
            if checkpoint_every and (
                state.step % checkpoint_every == 0 and state.step < steps
            ):
                _save(ck, state, run)

        res = optimize_inputs(
            inputs,
            key=jax.random.key(seed),
            spec=spec,
            steps=steps,
            replicates=replicates,
            progress=progress,
            on_step=on_step,
            resume_from=resume_from,
        )
        names = list(inputs.drawpoints.names)
        sched_name = Path(scenario.schedule).name
        with folder.writing(sched_name) as p:
            io.write_schedule_csv(p, plan.periods, names, res.schedule, plan.days,
                                  form=plan.form)  # fmt: skip
        with folder.writing(OPTIMIZE_STEPS) as p:
            io.write_csv(
                p,
                {
                    "step": np.arange(len(res.objective)),
                    "objective_mean": res.objective,
                    "objective_se": res.objective_se,
                    "grad_norm": res.grad_norm,
                },
            )
        P, D = res.schedule.shape
        with folder.writing(SCHEDULE_CHANGE) as p:
            io.write_csv(
                p,
                {
                    "period": [plan.periods[i] for i in range(P) for _ in range(D)],
                    "drawpoint": [names[j] for _ in range(P) for j in range(D)],
                    "initial_t": res.initial.reshape(-1),
                    "optimised_t": res.schedule.reshape(-1),
                    "change_t": (res.schedule - res.initial).reshape(-1),
                },
                significant=None,
            )
        summary = {
            "scenario": str(scenario.path),
            "name": scenario.name,
            "schedule_file": sched_name,
            "schedule_form": plan.form,
            "seed": seed,
            "steps": steps,
            "replicates": replicates,
            "optimize": spec.as_dict(),
            "constraints": {
                "max_rate_t": _limits(inputs),
                "fixed_production_per_period": True,
                "hod_limit": "not kept (refused when given)",
                "uniformity_band": "not kept (refused when given)",
            },
            "draw_count": "bernoulli (during the optimisation; jaxcave run draws "
            "the nearest whole cell count)",
            "notes": resplit_notes(scenario),
            "resumed_from_step": None if resume_from is None else resume_from.step,
            "input_sha256": scenario.input_sha256(),
            "run_time_s": time.perf_counter() - start,
        }
        with folder.writing(OPTIMIZE_SUMMARY) as p:
            p.write_text(json.dumps(summary, indent=2) + "\n")
        target = folder.commit()
    ck.unlink(missing_ok=True)
    return OptimizeOutput(target, target / sched_name, res)
