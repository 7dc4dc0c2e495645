"""The ``jaxcave`` command line.

``jaxcave run SCENARIO.toml --out DIR`` runs a scenario file (``docs/cli.md``);
``jaxcave demo`` runs the bundled example scenario; ``jaxcave check`` validates a
scenario without running it; ``jaxcave init DIR`` copies the bundled scenario as a
template; ``jaxcave calibrate {stress,bccm,travel,flow}`` runs the calibrations;
``jaxcave datasets`` lists the bundled data; ``jaxcave optimize SCENARIO``
optimises a scenario's draw schedule (:mod:`jaxcave._cli_optimize`). Bad input
prints one line naming the file, field and value and exits with status 2 (no
traceback); outputs appear only complete (``jaxcave.runner``).
"""

from __future__ import annotations

import argparse
import contextlib
import io as _io
import json
import os
import shutil
import sys
import time
import warnings
from pathlib import Path

EXIT_USAGE = 2  # bad input or unavailable command, as argparse uses


class _Unavailable(Exception):
    """A command that this version cannot run yet (exit status 2)."""


def _cmd_datasets(args) -> int:
    from . import data

    for name, description in data.datasets().items():
        print(f"{name:32s} {description}")
        if args.verbose:
            for line in data.provenance(name):
                print(f"{'':32s}   # {line}")
    return 0


def _warn_not_converged(what: str, report: str) -> None:
    """The stated warning line of a fit that stopped before its tolerances."""
    print(f"jaxcave: warning: {what} did not converge: {report}", file=sys.stderr)


def _bar(args, iterable, **kw):
    """A tqdm bar over a calibration's fits (none with -q)."""
    from tqdm import tqdm

    return tqdm(iterable, disable=args.quiet or None, file=sys.stderr, **kw)


def _cmd_calibrate_stress(args) -> int:
    import jax

    # calibrations run in float64 (finite-difference-grade gradients, LM steps)
    jax.config.update("jax_enable_x64", True)
    from .data import load_stress_static_models
    from .stress import (
        calibrate_static_model,
        calibration_table,
        write_calibration_csv,
    )

    start = time.perf_counter()
    models = load_stress_static_models(args.data)
    with _output(args) as folder:
        kwargs = {} if args.replicates is None else {"n_replicates": args.replicates}
        results = []
        bar = _bar(args, models, desc="stress calibration", unit="set-up")
        for m in bar:
            bar.set_postfix_str(f"test {m.test}")
            r = calibrate_static_model(m, **kwargs)
            results.append(r)
            if args.verbose:
                bar.write(f"test {m.test} ({r.seconds:.1f} s): {r.report}")
        name = "stress_static_calibration.csv"
        with folder.writing(name) as p:
            write_calibration_csv(results, p)
        out = folder.commit()
    print(calibration_table(results))
    for r in results:
        if not r.converged:
            _warn_not_converged(f"the fit of test {r.model.test}", r.report)
    print(f"wrote {out / name}; ran in {time.perf_counter() - start:.1f} s")
    return 0


def _cmd_calibrate_flow(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)  # float64 for calibrations
    from .runner import _calibrate_flow as cf

    start = time.perf_counter()
    if args.history is not None:
        if args.markers is not None or args.recoveries is not None:
            raise _Unavailable(
                "calibrate flow: give --history, or --markers and --recoveries"
            )
        return _calibrate_flow_history(args, start)
    if args.markers is None or args.recoveries is None:
        raise _Unavailable(
            "calibrate flow needs --markers CSV and --recoveries CSV, or --history CSV"
        )

    def fit(say):
        return cf.calibrate_flow_markers(
            args.scenario,
            args.markers,
            args.recoveries,
            holdout=args.holdout,
            replicates=args.replicates,
            n0=args.n0,
            thresholds=args.thresholds,
            steps=args.steps,
            seed=args.seed,
            progress=say,
        )

    def table(cal):
        rows = cf.calibration_rows(cal)
        return {
            "part": [part for part, _ in rows],
            **{k: [r[k] for _, r in rows] for k in rows[0][1]},
        }

    cal, out = _write_flow_calibration(args, fit, table)
    print(cal.report())
    if not cal.identified:
        _warn_not_converged("the flow fit", "n is not identified (see the report)")
    print(f"wrote {out}; ran in {time.perf_counter() - start:.1f} s")
    return 0


def _write_flow_calibration(args, fit, table):
    """Run ``fit(progress)`` and write its ``flow_calibration.json`` (summary) and
    ``flow_calibration.csv`` (``table(cal)``, columns) into the output folder, which
    appears only when complete; returns the calibration and the folder."""
    from .io import write_csv

    with _output(args) as folder:
        say = (
            None if args.quiet else (lambda s: print(f"jaxcave: {s}", file=sys.stderr))
        )
        cal = fit(say)
        with folder.writing("flow_calibration.json") as p:
            p.write_text(json.dumps(cal.summary(), indent=2) + "\n")
        with folder.writing("flow_calibration.csv") as p:
            write_csv(p, table(cal))
        return cal, folder.commit()


def _calibrate_flow_history(args, start) -> int:
    from .runner import _calibrate_flow_history as ch

    def fit(say):
        return ch.calibrate_flow_history(
            args.scenario,
            args.history,
            holdout_periods=args.holdout_periods,
            fit=args.fit,
            replicates=args.replicates,
            n0=args.n0,
            m0=args.m0,
            thresholds=args.thresholds,
            steps=args.steps,
            seed=args.seed,
            progress=say,
        )

    cal, out = _write_flow_calibration(args, fit, ch.history_rows)
    print(cal.report())
    missed = [p for p in cal.fitted if not cal.fit.identified[p]]
    if not cal.fit.converged:
        _warn_not_converged("the flow fit", "see the report")
    if missed:  # one line, beside the report's own line per parameter
        print(
            f"jaxcave: warning: the flow fit: {', '.join(missed)} not identified by "
            "the history (see the report)",
            file=sys.stderr,
        )
    print(f"wrote {out}; ran in {time.perf_counter() - start:.1f} s")
    return 0


def _fit_params(text: str) -> tuple[str, ...]:
    values = tuple(v.strip() for v in text.split(","))
    if (
        not values
        or any(v not in ("n", "m") for v in values)
        or len(set(values)) != len(values)
    ):
        raise argparse.ArgumentTypeError(f"{text!r}: expected n, m or n,m")
    return values


def _thresholds(text: str) -> tuple[int, ...]:
    try:
        values = tuple(int(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r}: expected integers 1..18 separated by commas"
        ) from None
    if not values or not all(1 <= v <= 18 for v in values):
        raise argparse.ArgumentTypeError(f"{text!r}: expected integers 1..18")
    return values


def _share(text: str) -> float:
    try:
        v = float(text)
    except ValueError:
        v = float("nan")
    if not 0.0 <= v < 1.0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a share in [0, 1)")
    return v


def _output(args):
    """The output folder of a command (jaxcave._fs.OutputFolder: locked, vetted
    and staged now, before any work; notes printed as they come)."""
    from ._fs import OutputFolder

    return OutputFolder(args.out, force=args.force)


def _cmd_calibrate_bccm(args) -> int:
    if args.data is None:
        raise _Unavailable(
            "calibrate bccm needs --data FILE (measured % passing per sieve of a feed "
            "and of tests at constant pressure; format in docs/formats.md): the "
            "bundled BCCM tables hold Paper 1's fitted parameters, not the measured "
            "size distributions a fit needs"
        )
    import jax

    jax.config.update("jax_enable_x64", True)
    from . import comminution as cm

    start = time.perf_counter()
    tests = cm.read_bccm_tests_csv(args.data, tau_day=args.tau_day)
    model0 = cm.bccm_preset(args.start, "normalized")
    with _output(args) as folder:
        results, notes = _fit_bccm(cm, tests, model0, args)
        with folder.writing("bccm_calibration.csv"):
            cm.write_bccm_comparison(tests, results, folder.stage)
        with folder.writing("bccm_calibration.png"):
            _bccm_figure(tests, results, folder.stage)
        out = folder.commit()
    print(_bccm_table(results))
    for note in notes:
        print(note)
    for rock, res in results.items():
        for name, f in (("normalized", res.normalized),
                        ("non-normalized", res.non_normalized)):  # fmt: skip
            if not f.fit.converged:
                _warn_not_converged(
                    f"the {name} fit of rock {rock!r}",
                    f.fit.report() + f" (raise --steps, now {args.steps})",
                )
    names = ("bccm_calibration.csv", "bccm_calibration_psd.csv", "bccm_calibration.png")
    print(f"wrote {', '.join(str(out / n) for n in names)}")
    print(f"ran in {time.perf_counter() - start:.1f} s")
    return 0


def _fit_bccm(cm, tests, model0, args) -> tuple[dict, list[str]]:
    results = {}
    for rock, t in _bar(args, tests.items(), desc="BCCM calibration", unit="rock"):
        d = t.data
        print(
            f"rock {rock!r}: {len(t.test_names)} tests at "
            f"{', '.join(f'{float(p):g}' for p in d.pressures_MPa)} MPa, "
            f"{d.sizes.shape[0]} sieves, tau = {float(d.tau_day):g} days; fitting "
            f"from rock type {args.start} of Paper 1 Table 3"
        )
        results[rock] = cm.compare_bccm_models(
            d, model0, steps=(args.steps, args.steps)
        )
    notes = []
    for rock, res in results.items():
        results[rock], note = _clip_f(rock, res)
        notes += note
    return results, notes


def _clip_f(rock, res):
    """F of Eq. 9 is >= 0 for nested least-squares optima; a negative value means
    the non-normalized fit ended a hair above the normalized MSE (it starts at a
    tiny delta > 0, not at the normalized optimum itself): delta adds nothing, so
    F is reported as 0 (p = 1) with the raw value stated."""
    import dataclasses

    ft = res.ftest
    if ft.f_value >= 0:
        return res, []
    note = (
        f"rock {rock!r}: F = {ft.f_value:.3g} < 0 reported as 0 (p = 1): the "
        "non-normalized MSE ended "
        f"{res.non_normalized.mse_percent2 - res.normalized.mse_percent2:.3g} %^2 "
        "above the normalized one, within the fits' tolerance: delta adds nothing"
    )
    clipped = dataclasses.replace(ft, f_value=0.0, p_value=1.0)
    return dataclasses.replace(res, ftest=clipped), [note]


def _bccm_table(results) -> str:
    head = (
        f"{'rock':8s} {'model':15s} {'S1E':>9s} {'Z1':>8s} {'Z2':>8s} {'alpha1':>7s} "
        f"{'alpha2':>7s} {'alpha3':>7s} {'delta':>8s} {'MSE %^2':>9s} {'conv':>5s}"
    )
    lines = [head]
    for rock, res in results.items():
        for name, f in (("normalized", res.normalized),
                        ("non-normalized", res.non_normalized)):  # fmt: skip
            s, b = f.model.selection, f.model.breakage
            lines.append(
                f"{rock:8s} {name:15s} {float(s.S1E):9.4g} {float(s.Z1):8.4g} "
                f"{float(s.Z2):8.4g} {float(b.alpha1):7.4g} {float(b.alpha2):7.4g} "
                f"{float(b.alpha3):7.4g} {float(getattr(b, 'delta', 0.0)):8.3g} "
                f"{f.mse_percent2:9.4g} {'yes' if f.fit.converged else 'no':>5s}"
            )
        ft = res.ftest
        lines.append(
            f"{'':8s} F test (Eq. 9): F = {ft.f_value:.3g}, F_0.95({ft.dof_num}, "
            f"{ft.dof_den}) = {ft.f_critical:.3g}, p = {ft.p_value:.3g}: "
            + (
                "delta is significant"
                if ft.reject_restricted
                else "no significant delta (normalized model suffices)"
            )
        )
    return "\n".join(lines)


def _bccm_figure(tests, results, out: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    from .comminution import bccm_predictions, fractions_to_passing

    fig, axes = plt.subplots(
        1, len(results), figsize=(5.5 * len(results), 4.2), squeeze=False
    )
    for ax, (rock, res) in zip(axes[0], results.items(), strict=True):
        t = tests[rock]
        x = np.asarray(t.data.sizes)
        ax.semilogx(x, t.feed_passing_pct, "k-", lw=1, label="feed")
        pred0 = bccm_predictions(res.normalized.model, t.data)
        pred1 = bccm_predictions(res.non_normalized.model, t.data)
        for k, name in enumerate(t.test_names):
            (line,) = ax.semilogx(x, t.passing_pct[k], "o", ms=4, label=name)
            c = line.get_color()
            ax.semilogx(x, 100 * np.asarray(fractions_to_passing(pred0[k])), "-", c=c)
            ax.semilogx(x, 100 * np.asarray(fractions_to_passing(pred1[k])), "--", c=c)
        ax.set_xlabel("sieve size (mm)")
        ax.set_ylabel("passing (%)")
        ax.set_title(
            f"{rock}: measured (dots), normalized (solid), non-normalized (dashed)",
            fontsize=8,
        )
        ax.legend(fontsize=7)
    fig.tight_layout()
    path = out / "bccm_calibration.png"
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def _cmd_calibrate_travel(args) -> int:
    import jax

    jax.config.update("jax_enable_x64", True)
    from . import comminution as cm
    from .calibration import ConvergenceWarning
    from .io import write_csv

    start = time.perf_counter()
    data = cm.travel_data(psd_path=args.data, materials_path=args.materials)
    with _output(args) as folder:
        for _ in _bar(args, range(1), desc="R50 calibration", unit="fit"):
            with warnings.catch_warnings():  # stated below, as for every calibration
                warnings.simplefilter("ignore", ConvergenceWarning)
                model, fit = cm.fit_r50(data)
        name = "travel_r50_calibration.csv"
        with folder.writing(name) as p:
            write_csv(
                p,
                {
                    "alpha_mm_per_m": [float(model.alpha)],
                    "beta": [float(model.beta)],
                    "sse_mm2": [float(fit.loss)],
                    "converged": [bool(fit.converged)],
                },
            )
        path = folder.commit() / name
    print(
        f"R50 = alpha (sigma_v / UCS)^beta: alpha = {float(model.alpha):.4g} mm/m, "
        f"beta = {float(model.beta):.4g}"
    )
    print(fit.report())
    if not fit.converged:
        _warn_not_converged("the R50 fit", fit.report())
    print(f"wrote {path}; ran in {time.perf_counter() - start:.1f} s")
    return 0


def _set_cpu_devices(n: int | None) -> None:
    """Split the CPU into ``n`` JAX devices, so that sharded ensembles use ``n``
    cores (XLA runs one program per device); must precede any JAX operation."""
    import jax

    if n is None:
        return
    try:
        jax.config.update("jax_num_cpu_devices", n)
    except RuntimeError:
        if len(jax.devices("cpu")) != n:
            raise _Unavailable(
                f"--cpu-devices {n}: JAX has already started with "
                f"{len(jax.devices('cpu'))} CPU device(s) in this process"
            ) from None


def _run_scenario(scenario, args) -> int:
    import jax

    _set_cpu_devices(args.cpu_devices)
    # tonnes are accounted in float64 so that the report's sums match to the bit
    jax.config.update("jax_enable_x64", True)
    from . import runner

    start = time.perf_counter()
    sc = runner.load_scenario(scenario)
    if sc.coupling is not None:
        print(
            f"jaxcave: note: {sc.path.name}: {runner.coupling_note()}", file=sys.stderr
        )
    inputs = runner.build_inputs(sc)
    R = sc.replicates if args.replicates is None else args.replicates
    print(
        f"scenario {sc.name!r}: {inputs.block_model.shape} blocks of "
        f"{inputs.table.cell_size_m:g} m, {len(inputs.drawpoints)} drawpoints, "
        f"{len(inputs.periods)} periods, {R} replicate(s)"
    )
    out = runner.run(
        sc,
        args.out,
        replicates=args.replicates,
        seed=args.seed,
        progress=False if args.no_progress else None,  # None: bar on terminals
        workers=args.workers,
        checkpoint_every=args.checkpoint_every,
        resume=args.resume,
        force=args.force,
        backend=args.backend,
    )
    notes = json.loads((out / runner.SUMMARY).read_text())["notes"]
    for note in notes:
        if not note.startswith("[coupling]"):  # printed above
            print(f"jaxcave: note: {note}", file=sys.stderr)
    if args.verbose:  # the planners' table: the per-drawpoint summary
        print((out / runner.DRAWPOINT_SUMMARY).read_text(), end="")
    print(f"wrote {out}; ran in {time.perf_counter() - start:.1f} s")
    return 0


def _cmd_run(args) -> int:
    return _run_scenario(args.scenario, args)


def _cmd_demo(args) -> int:
    from .runner import bundled_scenario_path

    return _run_scenario(bundled_scenario_path(), args)


def _cmd_mine_scale(args) -> int:
    from .scenarios import run_mine_scale

    if not args.scale > 0:
        raise ValueError(f"--scale: expected a value > 0, got {args.scale}")
    if args.replicates < 1:
        raise ValueError(f"--replicates: expected >= 1, got {args.replicates}")
    summary = run_mine_scale(
        scale=args.scale,
        replicates=args.replicates,
        key=args.seed,
        out_dir=args.out,
        progress=False if args.quiet else (True if args.scale >= 1 else None),
        workers=args.workers,
        force=args.force,
    )
    print(f"wrote {args.out} in {summary['run_time_s']:.0f} s")
    return 0


def _cmd_check(args) -> int:
    import jax

    # read and validate in the precision of 'run', for the same verdict
    jax.config.update("jax_enable_x64", True)
    from . import runner

    sc = runner.load_scenario(args.scenario)
    inputs = runner.build_inputs(sc)
    P, D = inputs.schedule.shape
    print(
        f"{sc.path}: ok: {inputs.block_model.shape} blocks of "
        f"{inputs.table.cell_size_m:g} m, materials {list(inputs.material_labels)}, "
        f"{D} drawpoints, {P} periods, {inputs.schedule.sum():.6g} t scheduled"
    )
    if inputs.draw_control is not None:
        from .runner._draw_control import draw_control_note

        print(f"{sc.path}: {draw_control_note(inputs)}")
    from .runner._report import input_notes

    for note in input_notes(inputs):  # absent blocks, sub-blocks, levels, ...
        print(f"jaxcave: note: {note}", file=sys.stderr)
    return 0


def _cmd_init(args) -> int:
    from .runner import bundled_scenario_path

    out = Path(args.folder)
    if out.exists() and any(out.iterdir()):
        raise ValueError(f"{out}: folder exists and is not empty; choose another")
    src = bundled_scenario_path().parent
    shutil.copytree(src, out, dirs_exist_ok=True, ignore=shutil.ignore_patterns("_*"))
    print(
        f"wrote {out}: edit demo.toml, then: jaxcave run {out / 'demo.toml'} --out DIR"
    )
    return 0


def _nonneg_int(lo: int, hi: int | None = None):
    def parse(text: str) -> int:
        try:
            v = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected an integer, got {text!r}"
            ) from None
        if v < lo:
            raise argparse.ArgumentTypeError(f"expected an integer >= {lo}, got {v}")
        if hi is not None and v > hi:
            raise argparse.ArgumentTypeError(f"expected an integer <= {hi}, got {v}")
        return v

    return parse


_SEED_MAX = 2**63 - 1  # jax.random.key takes a signed 64-bit seed


def _add_force(p):
    p.add_argument(
        "--force",
        action="store_true",
        help="when the output folder exists and is not an unchanged jaxcave "
        "output, move it aside to DIR.replaced-TIMESTAMP instead of refusing "
        "(nothing is deleted)",
    )


def _add_workers(p):
    p.add_argument(
        "--workers",
        type=_nonneg_int(1),
        default=None,
        metavar="W",
        help="coupled runs: replicates simulated at once in host threads (default: "
        "the CPU cores; each holds its own state in memory). Results do not "
        "depend on W",
    )


def _add_run_options(p, out_default=None):
    if out_default is None:
        p.add_argument("--out", required=True, help="output folder (created)")
    else:
        p.add_argument("--out", default=out_default, help="output folder (created)")
    p.add_argument(
        "--replicates",
        type=_nonneg_int(1),
        default=None,
        metavar="N",
        help="replicates of the ensemble (default: the scenario's run.replicates)",
    )
    p.add_argument(
        "--seed",
        type=_nonneg_int(0, _SEED_MAX),
        default=None,
        metavar="S",
        help="integer seed of jax.random.key (default: the scenario's run.seed)",
    )
    p.add_argument(
        "--no-progress",
        action="store_true",
        help="no progress bar (it is shown on terminals only anyway)",
    )
    p.add_argument(
        "--cpu-devices",
        type=_nonneg_int(1),
        default=None,
        metavar="D",
        help="on a CPU, split it into D JAX devices so that the replicates of a "
        "flow ensemble run on D cores (default: one device; GPUs are always all "
        "used). Integer results do not depend on D, floats only in the last bits",
    )
    _add_workers(p)
    p.add_argument(
        "--backend",
        choices=("jax", "native", "auto"),
        default=None,
        help="flow kernel: jax (the reference), native (compiled CPU kernel, "
        "needs a C compiler), auto (native where it builds on a CPU, else jax); "
        "default: the scenario's [flow] backend, else jax",
    )
    p.add_argument(
        "--checkpoint-every",
        type=_nonneg_int(1),
        default=None,
        metavar="K",
        help="flow-only runs: save the states every K periods to the hidden "
        "folder .DIR.checkpoint next to --out (removed when the run completes)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="continue an interrupted run from its checkpoint (same scenario, "
        "inputs, seed and replicates); the result is bit for bit the "
        "uninterrupted run's",
    )
    _add_force(p)


_OUTPUTS = (
    "Writes into DIR: drawpoint_report.csv (per period and drawpoint: tonnes, "
    "tonnes per material, dilution %, d50, grades, ore and metal recovery; "
    "ensemble percentiles when replicates > 1, with "
    "drawpoint_report_replicates.csv), drawpoint_summary.csv (per drawpoint: "
    "tonnes, HOD, dilution entry, recovery, grades), grade_tonnage.csv (with "
    "grade columns), summary.json (input "
    "hashes, parameters, seed, versions, timings), figures/*.png and "
    "fields/blocks.vti (ParaView). DIR appears only when complete."
)


def _version_line() -> str:
    from importlib import metadata

    def v(pkg):
        try:
            return metadata.version(pkg)
        except metadata.PackageNotFoundError:
            return "not installed"

    return f"jaxcave {v('jaxcave')} (jax {v('jax')}, jaxlib {v('jaxlib')})"


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="jaxcave",
        description="Gravity flow, stress and fragmentation for block caving, in JAX. "
        "Start with 'jaxcave demo', then 'jaxcave init my_scenario' to get a "
        "scenario file to edit.",
    )
    parser.add_argument("--version", action="version", version=_version_line())
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser(
        "run",
        help="run a scenario file (block model, drawpoints, schedule, parameters)",
        description="Run the scenario file SCENARIO (TOML; format in docs/cli.md). "
        + _OUTPUTS,
    )
    p.add_argument("scenario", metavar="SCENARIO.toml", help="the scenario file")
    _add_run_options(p)
    p.set_defaults(func=_cmd_run)

    p = sub.add_parser(
        "demo",
        help="run the bundled example scenario (small: 10-20 s on 2 CPU cores)",
        description="Run the bundled example scenario (a synthetic 10 x 6 x 14 "
        "block model with four drawpoints; see 'jaxcave init'). " + _OUTPUTS,
    )
    _add_run_options(p, out_default="results/demo")
    p.set_defaults(func=_cmd_demo)

    p = sub.add_parser(
        "mine-scale",
        help="the coupled El Salvador-like mine-scale ensemble (small cut: 15-30 s)",
        description="Flow, stress during draw and fragmentation during flow, coupled, "
        "on a block model in the spirit of El Salvador Inca Central Este (thesis "
        "Paper 5; layout, column and schedule reconstructed). --scale 0.25 is the "
        "small cut (36 x 51 x 100 cells, 12 drawpoints); --scale 1 the full "
        "145 x 205 x 400 grid with 107 drawpoints. Writes dilution curves with "
        "percentile bands, dilution entry, drawpoint d50 and extraction-level "
        "stress (CSV and PNG) to --out.",
    )
    p.add_argument("--out", default="results/mine_scale", help="output folder")
    p.add_argument("--scale", type=float, default=0.25, help="grid scale (1: full)")
    p.add_argument("--replicates", type=int, default=3, help="ensemble size")
    p.add_argument(
        "--seed", type=_nonneg_int(0, _SEED_MAX), default=0, help="random seed"
    )
    _add_workers(p)
    _add_force(p)
    p.set_defaults(func=_cmd_mine_scale)

    p = sub.add_parser(
        "check",
        help="validate a scenario file and its inputs without running it",
        description="Read and check SCENARIO and every file it names; exit 0 "
        "when all is well, 2 with a one-line message otherwise.",
    )
    p.add_argument("scenario", metavar="SCENARIO.toml")
    p.set_defaults(func=_cmd_check)

    from ._cli_optimize import add_optimize_parser

    add_optimize_parser(sub, _nonneg_int, _SEED_MAX, _add_force)

    p = sub.add_parser(
        "init",
        help="copy the bundled example scenario into a folder, as a template",
        description="Copy demo.toml and its CSVs into FOLDER (new or empty).",
    )
    p.add_argument("folder", metavar="FOLDER")
    p.set_defaults(func=_cmd_init)

    p = sub.add_parser("datasets", help="list the bundled thesis datasets")
    p.add_argument(
        "-v", "--verbose", action="store_true", help="show each file's provenance"
    )
    p.set_defaults(func=_cmd_datasets)

    cal = sub.add_parser(
        "calibrate",
        help="fit a model to the bundled or a user's data",
        description="Fit a model: stress (CA stress model, static base stresses), "
        "bccm (Block Caving Comminution Model), travel (d50 reduction with travel "
        "distance).",
    )
    calsub = cal.add_subparsers(dest="model", required=True, metavar="MODEL")
    p = calsub.add_parser(
        "stress",
        help="fit E, mu_s, sigma_s of the CA stress model to static base stresses",
        description="Fit E, mu_s, sigma_s of the CA stress model to the static "
        "physical-model base stresses; writes stress_static_calibration.csv.",
    )
    p.add_argument(
        "--data",
        default=None,
        help="a CSV with the columns of stress_static_physical_models.csv "
        "(default: the bundled one)",
    )
    p.add_argument(
        "--out", default="results/calibrate_stress", help="output folder (created)"
    )
    _add_force(p)
    p.add_argument(
        "--replicates", type=_nonneg_int(1), default=None, help="CA replicates"
    )
    p.set_defaults(func=_cmd_calibrate_stress)
    p = calsub.add_parser(
        "bccm",
        help="fit the normalized and non-normalized BCCM to confined-flow tests",
        description="Fit the Block Caving Comminution Model (Paper 1 Eqs. 4-8) to a "
        "user's confined-flow tests, both the normalized (delta = 0) and the "
        "non-normalized model, and compare them with the F test (Eq. 9). Writes "
        "bccm_calibration.csv, bccm_calibration_psd.csv and bccm_calibration.png. "
        "The bundled data hold fitted parameters only, so --data is required.",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="FILE",
        help="CSV of %% passing per sieve: columns test (feed or a test label), "
        "pressure_MPa, size_mm, passing_pct, optional rock and tau_day "
        "(docs/formats.md)",
    )
    p.add_argument(
        "--tau-day",
        type=float,
        default=None,
        metavar="T",
        help="residence time of the tests in days (instead of a tau_day column)",
    )
    p.add_argument(
        "--start",
        choices=("A", "B", "C", "D"),
        default="A",
        help="starting parameters: a rock type of Paper 1 Table 3 (default A)",
    )
    p.add_argument(
        "--steps",
        type=_nonneg_int(10),
        default=100,
        help="Levenberg-Marquardt steps per fitting stage (default 100)",
    )
    p.add_argument(
        "--out", default="results/calibrate_bccm", help="output folder (created)"
    )
    _add_force(p)
    p.set_defaults(func=_cmd_calibrate_bccm)
    p = calsub.add_parser(
        "travel",
        help="fit R50 = alpha (sigma_v/UCS)^beta to the tube tests (Paper 2)",
        description="Fit the d50 reduction ratio R50 = alpha (sigma_v / UCS)^beta "
        "to the tube tests of Paper 2 (bundled) or a user's tests in the same "
        "set-up (jaxcave.comminution.fit_r50); writes travel_r50_calibration.csv.",
    )
    p.add_argument(
        "--data",
        default=None,
        metavar="CSV",
        help="d10/d50/d80 per material and travel distance, with the columns of "
        "travel_distance_psd.csv (default: the bundled one)",
    )
    p.add_argument(
        "--materials",
        default=None,
        metavar="CSV",
        help="the materials' properties, with the columns of "
        "travel_distance_materials.csv (default: the bundled one)",
    )
    p.add_argument(
        "--out", default="results/calibrate_travel", help="output folder (created)"
    )
    _add_force(p)
    p.set_defaults(func=_cmd_calibrate_travel)
    p = calsub.add_parser(
        "flow",
        help="fit the flow rule's n (and m) to a marker trial or a drawpoint "
        "history (expected_grad)",
        description="Fit the distance exponent n of the flow rule (and search the "
        "void threshold) to a mine's marker trial by Newton steps with the "
        "gradient of jaxcave.flow.expected_grad, on the mine of a scenario file; "
        "a share of the markers is held out and predicted. With --history: fit n "
        "and m to a drawpoint dilution / grade history by Gauss-Newton steps with "
        "the expected_grad estimator's Jacobian, the last periods held out and "
        "predicted. Writes flow_calibration.json and flow_calibration.csv "
        "(docs/cli.md).",
    )
    p.add_argument("scenario", help="scenario TOML: the mine (block model, "
                   "drawpoints, schedule, m, order; its n and m start the fit)",
                   )  # fmt: skip
    p.add_argument("--markers", default=None, metavar="CSV",
                   help="installed markers: id, Easting, Northing, Elevation",
                   )  # fmt: skip
    p.add_argument("--recoveries", default=None, metavar="CSV",
                   help="recovered markers: id, drawpoint, tonnes")  # fmt: skip
    p.add_argument("--history", default=None, metavar="CSV",
                   help="drawpoint history instead of markers: drawpoint, period, "
                   "tonnes, dilution_pct and/or grades")  # fmt: skip
    p.add_argument("--holdout-periods", type=_nonneg_int(0), default=None,
                   metavar="K", help="--history: the last K periods are held out "
                   "and predicted (default a third)")  # fmt: skip
    p.add_argument("--fit", type=_fit_params, default="n,m", metavar="n,m",
                   help="--history: the parameters fitted (default n,m)")  # fmt: skip
    p.add_argument("--m0", type=float, default=None,
                   help="--history: starting m (default: the scenario's)")  # fmt: skip
    p.add_argument("--holdout", type=_share, default=0.25, metavar="SHARE",
                   help="share of the markers left out and predicted",
                   )  # fmt: skip
    p.add_argument("--replicates", type=_nonneg_int(2), default=32,
                   help="replicates of every estimate (default 32)")  # fmt: skip
    p.add_argument("--n0", type=float, default=None,
                   help="starting n (default: the scenario's)")  # fmt: skip
    p.add_argument("--thresholds", type=_thresholds, default=None, metavar="T,T",
                   help="void thresholds searched (default: the scenario's)",
                   )  # fmt: skip
    p.add_argument("--steps", type=_nonneg_int(1), default=8,
                   help="Newton steps per threshold (default 8)")  # fmt: skip
    p.add_argument("--seed", type=_nonneg_int(0, _SEED_MAX), default=0,
                   help="seed of the keys and of the held-out draw")  # fmt: skip
    p.add_argument(
        "--out", default="results/calibrate_flow", help="output folder (created)"
    )
    _add_force(p)
    p.set_defaults(func=_cmd_calibrate_flow)
    _speak_everywhere(parser)
    return parser


class _Terminated(BaseException):
    """SIGTERM, turned into an exception so that the stage and lock are cleaned."""


def _on_sigterm(signum, frame):
    raise _Terminated


class _HelpFormatter(argparse.HelpFormatter):
    """Shows each option's default, unless its help states it already."""

    def _get_help_string(self, action):
        text = action.help or ""
        if (
            "default" in text
            or not action.option_strings
            or action.default in (None, False, argparse.SUPPRESS)
        ):
            return text
        return text + " (default: %(default)s)"


def _speak_everywhere(parser: argparse.ArgumentParser) -> None:
    """Every command: -q/--quiet and -v/--verbose, defaults shown in --help."""
    parser.formatter_class = _HelpFormatter
    subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
    for action in subs:
        for sp in action.choices.values():
            _speak_everywhere(sp)
    if subs:
        return
    opts = parser._option_string_actions
    if "-q" not in opts:
        parser.add_argument(
            "-q", "--quiet", action="store_true",
            help="print only warnings and errors (no progress bars)",
        )  # fmt: skip
    if "-v" not in opts:
        parser.add_argument(
            "-v", "--verbose", action="store_true",
            help="print more: each fit's report, the drawpoint summary",
        )  # fmt: skip


@contextlib.contextmanager
def _one_warning(args):
    """Calibrations state each fit that did not converge on one line of their
    own (:func:`_warn_not_converged`): the library's ConvergenceWarning for the
    same fit is not printed as well."""
    if getattr(args, "command", None) != "calibrate":
        yield
        return
    from .calibration import ConvergenceWarning

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        yield


def main(argv: list[str] | None = None) -> int:
    """Entry point of the ``jaxcave`` script; returns the exit status."""
    script = argv is None  # the console script, not a caller in-process
    if script:
        import signal

        signal.signal(signal.SIGTERM, _on_sigterm)
    args = _parser().parse_args(argv)
    quiet = getattr(args, "quiet", False)
    if quiet and hasattr(args, "no_progress"):
        args.no_progress = True
    try:
        # -q: stdout discarded; warnings and errors (stderr) still shown
        mute = contextlib.redirect_stdout(_io.StringIO())
        with mute if quiet else contextlib.nullcontext(), _one_warning(args):
            rc = args.func(args)
        if script:
            sys.stdout.flush()  # a closed pipe shows here, inside the try
        return rc
    except _Unavailable as e:
        print(f"jaxcave: {e}", file=sys.stderr)
        return EXIT_USAGE
    except ValueError as e:  # InputError, ScenarioError, OutputError...
        print(f"jaxcave: {e}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        # the reader went away (``jaxcave datasets -v | head``): stop quietly,
        # as 'yes | head' does; the unflushed rest goes to /dev/null
        _silence_stdout()
        return 128 + 13  # SIGPIPE's status
    except OSError as e:  # e.g. an output folder that cannot be written
        where = e.filename or "jaxcave"
        print(f"jaxcave: {where}: {e.strerror or e}", file=sys.stderr)
        return EXIT_USAGE
    except (KeyboardInterrupt, _Terminated) as e:
        rc = 130 if isinstance(e, KeyboardInterrupt) else 143
        print("jaxcave: interrupted; no output folder was completed", file=sys.stderr)
        if script:
            # worker threads may still be inside a JAX call: leave without the
            # interpreter's teardown under them (the stage and lock are cleaned
            # already, on the way here)
            sys.stderr.flush()
            with contextlib.suppress(Exception):
                sys.stdout.flush()
            os._exit(rc)
        return rc


def _silence_stdout() -> None:
    with contextlib.suppress(Exception):
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
