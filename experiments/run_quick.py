"""Run every experiment's quick mode (CI): each asserts its headline numbers against
the generated tables the docs include (``docs/generated/*.json``).

    python experiments/run_quick.py             # all, one after another
    python experiments/run_quick.py flow_calibration travel_distance
    python experiments/run_quick.py --budget 900  # CI: start none after 900 s

Prints one row per experiment (status, seconds) and exits 1 when any failed. An
experiment whose reference table has not been rendered from a full run yet runs
and is reported as ``unchecked`` (its values are printed, not compared). An
experiment listed in ``EXPECTED_TO_FAIL`` whose output shows the stated cause is
reported as ``xfail`` (printed, with its output's tail, not hidden); if it passes,
the runner says so and fails, so the entry is removed.
"""

from __future__ import annotations

import os
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
EXPERIMENTS = (
    "stress_static_calibration",
    "bccm_rock_types",
    "bccm_mine_cases",
    "travel_distance",
    "flow_calibration",
    "stress_draw_strategies",
    "fines_synthetic",
    "fines_physical_model",
    "cave_and_markers",
    "mine_dilution_entry",
    "mine_scale",
    "draw_strategies",
    "schedule_optimisation",
)
#: name -> (text the failure's output must contain, why): a known failure with a fix
#: on its way. Anything else that fails, fails CI.
EXPECTED_TO_FAIL: dict[str, tuple[str, str]] = {}
LIMIT_S = 600  # per experiment


def main(argv):
    budget = None  # --budget S: start no experiment after S seconds (CI's time limit)
    if "--budget" in argv:
        i = argv.index("--budget")
        budget, argv = float(argv[i + 1]), argv[:i] + argv[i + 2 :]
    names = argv or list(EXPERIMENTS)
    unknown = sorted(set(names) - set(EXPERIMENTS))
    if unknown:
        print(f"unknown experiment(s): {', '.join(unknown)}")
        return 2
    env = dict(os.environ, MPLBACKEND="Agg")
    rows, failed = [], []
    t_all = time.perf_counter()
    for name in names:
        t0 = time.perf_counter()
        if budget is not None and t0 - t_all > budget:
            # said in the table, not hidden: the run ends inside CI's time limit
            rows.append((name, f"NOT RUN (past the {budget:.0f} s budget)", 0.0))
            continue
        try:
            p = subprocess.run(
                [sys.executable, str(HERE / f"{name}.py"), "--quick"],
                cwd=HERE.parent, env=env, capture_output=True, text=True,
                timeout=LIMIT_S,
            )  # fmt: skip
            rc, out = p.returncode, p.stdout + p.stderr
        except subprocess.TimeoutExpired as e:
            rc, out = -1, f"timed out after {LIMIT_S} s\n{e.stdout or ''}"
        dt = time.perf_counter() - t0
        exp = EXPECTED_TO_FAIL.get(name)
        if rc == 0 and exp is None and "NO REFERENCE TABLE" in out:
            status = "unchecked (no reference table)"
        elif rc == 0 and exp is None:
            status = "pass"
        elif rc != 0 and exp is not None and exp[0] in out:
            status = "xfail"
        elif rc == 0:
            status = "XPASS"  # fixed: remove it from EXPECTED_TO_FAIL
            failed.append(name)
        else:
            status = "FAIL"
            failed.append(name)
        rows.append((name, status, dt))
        tail = "\n".join(out.strip().splitlines()[-25:])
        print(f"--- {name}: {status} in {dt:.0f} s\n{tail}\n", flush=True)
        if status == "xfail":
            print(f"    xfail: {exp[1]}\n")
    print("| experiment | quick mode | seconds |")
    print("|---|---|---|")
    for name, status, dt in rows:
        print(f"| {name} | {status} | {dt:.0f} |")
    print(f"total {time.perf_counter() - t_all:.0f} s")
    if failed:
        print("failed: " + ", ".join(failed))
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
