"""Draw-schedule optimisation on the bundled demo, judged on held-out keys.

python experiments/schedule_optimisation.py          # a few minutes on 2 cores
python experiments/schedule_optimisation.py --quick  # CI: fewer steps, replicates

The demo's schedule is optimised by :func:`jaxcave.runner._optimize.optimize_inputs`
(what ``jaxcave optimize`` runs: projected adam steps on score-function gradients
under the Bernoulli cell count, each period's production and the box kept) for
an illustrative objective (Cu at 9000 per tonne of metal, 1 % discount per
period, 20 per tonne of waste drawn). Six schedules are then simulated:
``scenario`` (the demo's, the optimiser's start), ``uniform`` (each period's
total split equally over the drawpoints), ``optimised`` and
``optimised_from_uniform`` (the same optimisation started from ``uniform``), after
the ``jaxcave optimize`` default steps and after four times as many (``_N_steps``),
on two key sets:
``optimisation`` (the keys of the default run's last step, which every
optimisation here used) and ``held_out`` (keys
from another root, never seen), each under both cell counts: ``bernoulli`` (what
the optimiser saw) and ``nearest`` (what ``jaxcave run`` draws). A gain that
comes only from avoiding the Bernoulli count's rounding noise shows as a gain
under ``bernoulli`` that is absent under ``nearest``.

Writes results/schedule_optimisation.csv (the issue's columns plus
``draw_count``), results/schedule_optimisation_diff.csv (paired differences
optimised - scenario, optimised - uniform and optimised_from_uniform - uniform on
the same keys, 95 % normal
intervals over replicates, of metal, head grade, objective, tonnes drawn and
dilution entry: the nearest count draws whole cells, so equal scheduled tonnes
are not equal drawn tonnes, and head grade is metal at equal tonnes), the figure
docs/img/schedule_optimisation.png (results/quick/ with --quick) and the docs
tables results/schedule_optimisation.json and
results/schedule_optimisation_diff.json. The draw-control strategies of
jaxcave.planning are not run: on the demo (no HOD limit, every drawpoint open
from period 1) ``Uniform`` and ``Sequenced`` give the ``uniform`` and
``scenario`` schedules' split (not checked here). The El Salvador cut is not run.

``--quick``: the uniform schedule's held-out metal under the nearest count (it
does not depend on the optimisation) is checked against the reference table
within its combined standard error.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import pathlib
import time

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import matplotlib  # noqa: E402

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from jaxcave import _docs, flow, runner  # noqa: E402
from jaxcave.runner._draw_column import run_draw_columns  # noqa: E402
from jaxcave.runner._optimize import optimize_inputs, scenario_objective  # noqa: E402

ROOT = pathlib.Path(__file__).resolve().parents[1]
SPEC = runner.OptimizeSpec(
    prices=(("CU_PCT", 9000.0),), discount_rate=0.01, dilution_penalty=20.0
)
Z = 1.959963984540054  # 95 % two-sided normal quantile


def _params(base, count):
    return flow.FlowParams(base.n, base.m, base.threshold, base.order,
                           score=False, draw_count=count)  # fmt: skip


def _evaluate(inputs, sched, count, keys, objective, column_t, backend):
    """Per replicate: tonnes, metal t, objective, mean dilution entry %."""
    bm, dps = inputs.block_model, inputs.drawpoints
    st, h = flow.simulate_ensemble(bm, dps, sched, _params(inputs.params, count),
                                   keys=keys, progress=False,
                                   backend=backend)  # fmt: skip
    vals = jax.vmap(objective, in_axes=(flow.replicate_axes(st), 0))(st, h)
    obj = np.asarray(vals).reshape(keys.shape[0], -1).sum(axis=1)
    t = np.asarray(h.tonnes)  # (R, P, D)
    a = inputs.grade_names.index("CU_PCT")
    g = np.where(t > 0, np.asarray(h.attributes)[..., a], 0.0)
    metal = (t * g).sum(axis=(1, 2)) * SPEC.grade_unit
    de = []
    for r in range(keys.shape[0]):
        e = flow.dilution_entry(flow.replicate(st, r), inputs.diluent_ids, column_t)
        de.append(np.nanmean(e) if np.isfinite(e).any() else np.nan)
    tonnes = t.sum(axis=(1, 2))
    # the nearest count draws whole cells: schedules of equal scheduled tonnes
    # draw unequal tonnes, so metal per tonne drawn (head grade, %) is compared too
    return dict(tonnes=tonnes, metal=metal, objective=obj, de=np.asarray(de),
                grade=100.0 * metal / tonnes)  # fmt: skip


def _ci(x):
    x = np.asarray(x, float)
    m, se = x.mean(), x.std(ddof=1) / np.sqrt(x.size)
    return m, se, m - Z * se, m + Z * se


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--steps", type=int, default=None)
    ap.add_argument("--long-steps", type=int, default=None, help="default 4 x steps")
    ap.add_argument("--replicates", type=int, default=None, help="per step")
    ap.add_argument("--eval", type=int, default=None, help="evaluation replicates")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--backend", default="native", choices=("jax", "native"))
    args = ap.parse_args()
    steps = args.steps or (4 if args.quick else SPEC.steps)
    reps = args.replicates or (16 if args.quick else SPEC.replicates)
    n_eval = args.eval or (64 if args.quick else 1000)
    long = args.long_steps or 4 * steps
    t_start = time.perf_counter()
    sc = runner.load_scenario(runner.bundled_scenario_path())
    inputs = runner.build_inputs(sc)
    # the optimiser runs the scenario's backend: the one chosen here
    inputs = dataclasses.replace(
        inputs, scenario=dataclasses.replace(sc, backend=args.backend)
    )
    objective = scenario_objective(inputs, SPEC)
    start = np.asarray(inputs.schedule, float)
    P, D = start.shape
    uniform = np.repeat(start.sum(axis=1, keepdims=True) / D, D, axis=1)
    # each optimisation runs `long` steps; its first `steps` are exactly the run
    # of `steps` steps (step s's keys depend on s only), kept through on_step.
    # The second starts from the uniform split: does it beat uniform?
    runs, at = {}, {}
    for name, s0 in (("optimised", start), ("optimised_from_uniform", uniform)):

        def keep(state, name=name):
            if state.step == steps:
                at[name] = state.schedule

        runs[name] = optimize_inputs(
            dataclasses.replace(inputs, schedule=s0), key=jax.random.key(args.seed),
            spec=SPEC, steps=long, replicates=reps, progress=None, on_step=keep,
        )  # fmt: skip
    t_opt = time.perf_counter() - t_start
    res = runs["optimised"]
    schedules = {
        "scenario": start,
        "uniform": uniform,
        "optimised": at["optimised"],
        "optimised_from_uniform": at["optimised_from_uniform"],
        f"optimised_{long}_steps": res.schedule,
        f"optimised_from_uniform_{long}_steps": runs["optimised_from_uniform"].schedule,
    }
    column_t = run_draw_columns(inputs).column_t
    last = jax.random.split(jax.random.fold_in(jax.random.key(args.seed), steps - 1),
                            reps)  # fmt: skip
    held = jax.random.split(jax.random.key(10_000_019 + args.seed), n_eval)
    key_sets = {"optimisation": last, "held_out": held}
    rows, diffs, per = [], [], {}
    for kname, keys in key_sets.items():
        for count in ("nearest", "bernoulli"):
            for sname, s in schedules.items():
                m = _evaluate(inputs, jnp.asarray(s), count, keys, objective,
                              column_t, args.backend)  # fmt: skip
                per[kname, count, sname] = m
                mt, ot = _ci(m["metal"]), _ci(m["objective"])
                rows.append({
                    "scenario": "demo", "schedule": sname, "keys": kname,
                    "replicates": keys.shape[0],
                    "tonnes": float(m["tonnes"].mean()),
                    "metal_t_mean": mt[0], "metal_t_ci_low": mt[2],
                    "metal_t_ci_high": mt[3],
                    "dilution_entry_pct_mean": float(np.nanmean(m["de"])),
                    "objective_mean": ot[0], "objective_ci_low": ot[2],
                    "objective_ci_high": ot[3], "draw_count": count,
                })  # fmt: skip
            pairs = [(f"optimised{x}", "scenario") for x in ("", f"_{long}_steps")]
            pairs += [(f"optimised{x}", "uniform") for x in ("", f"_{long}_steps")]
            pairs += [(f"optimised_from_uniform{x}", "uniform")
                      for x in ("", f"_{long}_steps")]  # fmt: skip
            for new, base in pairs:
                a, b = per[kname, count, new], per[kname, count, base]
                for q in ("metal", "grade", "objective", "tonnes", "de"):
                    dm = _ci(a[q] - b[q])
                    diffs.append({
                        "scenario": "demo", "keys": kname, "draw_count": count,
                        "comparison": f"{new} - {base}", "quantity": q,
                        "replicates": keys.shape[0], "mean": dm[0], "se": dm[1],
                        "ci_low": dm[2], "ci_high": dm[3],
                    })  # fmt: skip
    out = ROOT / "results" / ("quick" if args.quick else "")
    out.mkdir(parents=True, exist_ok=True)
    _csv(out / "schedule_optimisation.csv", rows)
    _csv(out / "schedule_optimisation_diff.csv", diffs)
    img = out if args.quick else ROOT / "docs" / "img"  # the figure of planning.md
    img.mkdir(parents=True, exist_ok=True)
    _figure(img / "schedule_optimisation.png", res, inputs, schedules)
    run_s = time.perf_counter() - t_start
    print(f"optimisation {t_opt:.0f} s, all {run_s:.0f} s")
    _tables(rows, diffs, per, (steps, long), reps, n_eval, args, t_opt, run_s)
    if args.quick:
        _docs.finish_quick("schedule_optimisation")


def _csv(path, rows):
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]), lineterminator="\n")
        w.writeheader()
        for r in rows:
            w.writerow({k: (f"{v:.10g}" if isinstance(v, float) else v)
                        for k, v in r.items()})  # fmt: skip
    print(f"wrote {path}")


def _figure(path, res, inputs, schedules):
    long = [k for k in schedules if k.startswith("optimised_") and k[10].isdigit()][0]
    change = schedules[long] - schedules["scenario"]
    P, D = change.shape
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.8))
    lim = max(np.abs(change).max(), 1e-9)
    im = ax[0].imshow(change.T, cmap="RdBu_r", vmin=-lim, vmax=lim, aspect="auto")
    for p in range(P):
        for d in range(D):
            ax[0].text(p, d, f"{change[p, d]:+.0f}", ha="center", va="center",
                       fontsize=7)  # fmt: skip
    ax[0].set_xticks(range(P), [str(p + 1) for p in range(P)])
    ax[0].set_yticks(range(D), list(inputs.drawpoints.names))
    ax[0].set_xlabel("period")
    ax[0].set_title(f"tonnes moved: {long} - scenario (t)", fontsize=9)
    fig.colorbar(im, ax=ax[0], shrink=0.8)
    x = np.arange(D)
    names = ("scenario", "optimised", long, "uniform")
    w = 0.2
    for i, name in enumerate(names):
        ax[1].bar(x + (i - 1.5) * w, schedules[name].sum(axis=0), w, label=name)
    ax[1].set_xticks(x, list(inputs.drawpoints.names))
    ax[1].set_ylabel("tonnes over the six periods (t)")
    ax[1].set_title("total per drawpoint", fontsize=9)
    ax[1].legend(fontsize=7)
    s = np.arange(len(res.objective))
    ax[2].fill_between(
        s,
        res.objective - Z * res.objective_se,
        res.objective + Z * res.objective_se,
        alpha=0.3,
        lw=0,
    )
    ax[2].plot(s, res.objective, lw=1)  # fmt: skip
    ax[2].set_xlabel("step")
    ax[2].set_ylabel("objective (currency units)")
    ax[2].set_title("objective per step from scenario (95 % CI)",
                    fontsize=9)  # fmt: skip
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    print(f"wrote {path}")


def _tables(rows, diffs, per, steps, reps, n_eval, args, t_opt, run_s):
    cols = ["schedule", "keys", "draw_count", "replicates", "tonnes",
            "metal t (95 % CI)", "dilution entry %", "objective (95 % CI)"]  # fmt: skip
    body = [
        [r["schedule"], r["keys"], r["draw_count"], str(r["replicates"]),
         f"{r['tonnes']:.1f}",
         f"{r['metal_t_mean']:.3f} ({r['metal_t_ci_low']:.3f}, "
         f"{r['metal_t_ci_high']:.3f})",
         f"{r['dilution_entry_pct_mean']:.1f}",
         f"{r['objective_mean']:.0f} ({r['objective_ci_low']:.0f}, "
         f"{r['objective_ci_high']:.0f})"]
        for r in rows
    ]  # fmt: skip
    u = per["held_out", "nearest", "uniform"]["metal"]
    head = {
        "uniform held-out nearest metal t": dict(
            value=float(u.mean()), se=float(u.std(ddof=1) / np.sqrt(u.size))
        )
    }
    setup = (
        f"bundled demo, objective Cu 9000 per t metal, 1 % discount per period, "
        f"20 per t waste; {steps[0]} (the jaxcave optimize default) and {steps[1]} "
        f"adam steps of {reps} replicates (Bernoulli count), "
        f"evaluation on {n_eval} held-out replicates ({args.backend} backend); "
        "role: predict (held_out), fit (optimisation)"
    )
    _docs.write_table(
        "schedule_optimisation", "Schedules on the demo: " + setup, cols, body,
        quick=args.quick, headline=head,
        notes=f"Optimisation ran {t_opt:.0f} s; the whole experiment {run_s:.0f} s "
        "on 2 CPU cores (shared).",
    )  # fmt: skip
    dcols = ["keys", "draw_count", "comparison", "quantity", "mean", "95 % CI"]
    names = {"metal": "metal t", "grade": "head grade % Cu",
             "objective": "objective", "tonnes": "tonnes drawn",
             "de": "dilution entry % (pts)"}  # fmt: skip
    dbody = [
        [d["keys"], d["draw_count"], d["comparison"], names[d["quantity"]],
         f"{d['mean']:.4g}", f"({d['ci_low']:.4g}, {d['ci_high']:.4g})"]
        for d in diffs
    ]  # fmt: skip
    _docs.write_table(
        "schedule_optimisation_diff",
        "Paired differences on the same keys (95 % normal intervals over "
        "replicates): " + setup, dcols, dbody, quick=args.quick,
        headline={}, notes="A difference whose interval holds 0 is no evidence "
        "of a gain or a loss.",
    )  # fmt: skip


if __name__ == "__main__":
    main()
