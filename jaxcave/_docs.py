"""Result tables of the experiments and benchmarks: written, rendered into the docs,
and checked.

Three steps, so that no number in the docs is typed by hand:

1. An experiment calls :func:`write_table`: the table goes to ``results/NAME.json``
   (``results/quick/NAME.json`` in ``--quick`` mode) with its provenance (command,
   machine, date, commit, mode) and its *headline* values (value, standard error or a
   stated tolerance). ``results/`` is git-ignored.
2. ``python -m jaxcave._docs render [NAME ...]`` renders ``results/NAME.json`` into
   ``docs/generated/NAME.md`` (the table with its command, machine, date and commit;
   the pages include it with ``--8<-- "docs/generated/NAME.md"``) and keeps the data
   beside it as ``docs/generated/NAME.json`` (committed: the reference the quick runs
   are checked against). ``--from-quick`` renders ``results/quick/NAME.json`` instead,
   labelled "quick mode" (for experiments too long to run in full here).
   A benchmark's JSON (``benchmarks/flow.py --json out.json``: ``{"info": {...},
   "rows": [{...}, ...]}``) is rendered with
   ``python -m jaxcave._docs bench out.json NAME [--columns a,b,c] [--title T]
   [--command "python benchmarks/flow.py ..."]``: one row per entry of ``rows``,
   ``info`` as the machine line.
3. In quick mode, :func:`write_table` compares every headline value with the one of
   ``docs/generated/NAME.json`` (within ``K_SIGMA`` combined standard errors, or the
   tolerance the experiment states) and :func:`finish_quick` exits 1 on a mismatch.
   ``python -m jaxcave._docs check`` (CI) verifies that every generated page is the
   rendering of its data (no hand edits), that every include resolves, that every
   number in a README/docs paragraph that links a generated table (a markdown link,
   an include, or ``<!-- from: generated/NAME.md -->`` in a docs page) is in it,
   and that every table of numbers in the docs pages is either generated or marked
   ``<!-- not-generated: why -->`` (thesis values, inputs, parameters).
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import math
import os
import pathlib
import platform
import re
import subprocess
import sys

ROOT = pathlib.Path(__file__).resolve().parents[1]
RESULTS = ROOT / "results"
GENERATED = ROOT / "docs" / "generated"
#: a quick-mode value passes when it is within K_SIGMA combined standard errors of
#: the reference: 4 sigma, a false alarm about once in 16,000 checks (normal).
K_SIGMA = 4.0
#: pages whose result tables must be generated (performance.md: the bench helper's)
CHECKED_PAGES = (
    "README.md",
    "docs/flow.md",
    "docs/stress.md",
    "docs/coupled.md",
    "docs/planning.md",
    "docs/comminution.md",
    "docs/fragmentation_during_flow.md",
    "docs/cave.md",
)

_failures: list[str] = []
_checks: list[tuple] = []
_unchecked: list[str] = []  # quick runs whose reference table is not rendered yet


# --- provenance -------------------------------------------------------------


def _git(*args):
    try:
        out = subprocess.run(
            ["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=20
        )
    except (OSError, subprocess.TimeoutExpired):
        return ""
    return out.stdout.strip() if out.returncode == 0 else ""


def commit() -> str:
    """Short hash of HEAD, ``+dirty`` when tracked files differ from it."""
    h = _git("rev-parse", "--short=10", "HEAD") or "unknown"
    dirty = _git("status", "--porcelain", "--untracked-files=no")
    return h + ("+dirty" if dirty else "")


def machine() -> str:
    """CPU model, core count and OS; ``JAXCAVE_MACHINE_NOTE`` is appended (e.g.
    'shared by 8 jobs')."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    s = f"{cpu}, {os.cpu_count()} cores, {platform.system()}"
    note = os.environ.get("JAXCAVE_MACHINE_NOTE")
    return f"{s} ({note})" if note else s


def command() -> str:
    """The command line of this process, relative to the repository root."""
    argv = list(sys.argv)
    try:
        argv[0] = str(pathlib.Path(argv[0]).resolve().relative_to(ROOT))
    except ValueError:
        pass
    return "python " + " ".join(argv)


def provenance(mode: str, **extra) -> dict:
    """Command, machine, UTC date, commit and mode (``full`` or ``quick``)."""
    now = _dt.datetime.now(_dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
    return dict(
        command=command(), machine=machine(), date=now, commit=commit(), mode=mode,
        **extra,
    )  # fmt: skip


# --- writing and checking ---------------------------------------------------


def _headline(h) -> dict:
    out = {}
    for k, v in (h or {}).items():
        d = dict(v) if isinstance(v, dict) else {"value": v}
        d["value"] = float(d["value"])
        for f in ("se", "tol"):
            if d.get(f) is not None:
                d[f] = float(d[f])
        out[k] = d
    return out


def write_table(
    name: str,
    title: str,
    columns,
    rows,
    *,
    quick: bool,
    headline=None,
    notes: str = "",
) -> pathlib.Path:
    """Write ``results[/quick]/NAME.json``; in quick mode check the headline values.

    ``rows``: lists of cells, already formatted as the docs show them (strings or
    numbers). ``headline``: ``{key: value}`` or ``{key: {"value", "se", "tol",
    "why"}}``: ``se`` is the value's standard error (Monte Carlo), ``tol`` a stated
    absolute tolerance with ``why`` its justification (deterministic results: the
    float noise of a refit). Returns the path written.
    """
    rows = [[c if isinstance(c, str) else _fmt(c) for c in r] for r in rows]
    data = dict(
        name=name, title=title, columns=list(columns), rows=rows, notes=notes,
        headline=_headline(headline), provenance=provenance(
            "quick" if quick else "full"),
    )  # fmt: skip
    d = RESULTS / "quick" if quick else RESULTS
    d.mkdir(parents=True, exist_ok=True)
    path = d / f"{name}.json"
    path.write_text(json.dumps(data, indent=1) + "\n")
    if quick:
        _compare(data)
    return path


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, int):
        return str(v)
    v = float(v)
    if not math.isfinite(v):
        return str(v)
    return f"{v:.4g}"


def _compare(data):
    ref_path = GENERATED / f"{data['name']}.json"
    if not ref_path.exists():
        # a table not yet rendered from a full run: said loudly (run_quick.py
        # reports the experiment as "unchecked"), not a silent pass
        _unchecked.append(f"{data['name']}: no docs/generated/{ref_path.name}")
        return
    ref = json.loads(ref_path.read_text())
    for key, h in data["headline"].items():
        r = ref["headline"].get(key)
        if r is None:
            _fail(data["name"], key, "not in the reference table (render it)")
            continue
        tol, how = _tolerance(h, r)
        diff = h["value"] - r["value"]
        ok = math.isfinite(diff) and abs(diff) <= tol
        if not math.isfinite(diff) and h["value"] == r["value"]:
            ok = True  # both the same non-finite value (nan/inf reported as such)
        _checks.append((data["name"], key, h["value"], r["value"], tol, how, ok))
        if not ok:
            _failures.append(f"{data['name']}: {key}")


def _tolerance(h, r):
    if h.get("tol") is not None:
        return h["tol"], h.get("why") or "stated"
    if h.get("se") is not None or r.get("se") is not None:
        s = math.hypot(h.get("se") or 0.0, r.get("se") or 0.0)
        return K_SIGMA * s, f"{K_SIGMA:g} SE"
    return 1e-9 * max(1.0, abs(r["value"])), "exact"


def _fail(name, key, why):
    _checks.append((name, key, math.nan, math.nan, math.nan, why, False))
    _failures.append(f"{name}: {key}: {why}")


def finish_quick(experiment: str) -> None:
    """Print the quick-mode checks of this process and exit 1 if any failed."""
    print(f"\nquick-mode checks of {experiment} (reference: docs/generated/*.json)")
    print("| table | value | quick | reference | tolerance | | ok |")
    print("|---|---|---|---|---|---|---|")
    for name, key, v, r, tol, how, ok in _checks:
        print(f"| {name} | {key} | {v:.6g} | {r:.6g} | {tol:.3g} | {how} | "
              f"{'yes' if ok else 'NO'} |")  # fmt: skip
    for why in _unchecked:
        print(f"NO REFERENCE TABLE, headline values not checked: {why}")
    if not _checks and not _unchecked:
        print("NO CHECKS RAN")
        sys.exit(1)
    if _failures:
        print("FAILED: " + "; ".join(_failures))
        sys.exit(1)


# --- rendering --------------------------------------------------------------


def render_markdown(data: dict) -> str:
    """The markdown of one table: title, table, notes, provenance line."""
    p = data["provenance"]
    mode = " (quick mode)" if p.get("mode") == "quick" else ""
    lines = [
        f"<!-- generated by `python -m jaxcave._docs` from {data['name']}.json; "
        "do not edit -->",
        "",
        f"**{data['title']}**{mode}",
        "",
        "| " + " | ".join(data["columns"]) + " |",
        "|" + "---|" * len(data["columns"]),
    ]
    for r in data["rows"]:
        lines.append("| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |")
    lines.append("")
    if data.get("notes"):
        lines += [data["notes"], ""]
    lines.append(
        f"*`{p['command']}`; {p['machine']}; {p['date']}; commit {p['commit']}; "
        + ("quick mode" if p.get("mode") == "quick" else "reference run, not --quick")
        + ".*"
    )
    return "\n".join(lines) + "\n"


def render(names=(), *, from_quick=False) -> list[pathlib.Path]:
    """Render ``results[/quick]/NAME.json`` (every one when ``names`` is empty)."""
    src = RESULTS / "quick" if from_quick else RESULTS
    paths = [src / f"{n}.json" for n in names] or sorted(src.glob("*.json"))
    GENERATED.mkdir(parents=True, exist_ok=True)
    out = []
    for path in paths:
        data = json.loads(path.read_text())
        (GENERATED / f"{data['name']}.json").write_text(
            json.dumps(data, indent=1) + "\n"
        )
        md = GENERATED / f"{data['name']}.md"
        md.write_text(render_markdown(data))
        out.append(md)
    return out


def bench_table(path, name, *, columns=None, title=None, command_line=None) -> dict:
    """A benchmark JSON (``{"info": {...}, "rows": [{...}]}``) as a table's data."""
    b = json.loads(pathlib.Path(path).read_text())
    rows = b["rows"]
    cols = columns or list(dict.fromkeys(k for r in rows for k in r))
    info = b.get("info", {})
    prov = dict(
        command=command_line
        or f"python benchmarks/... --json {pathlib.Path(path).name}",
        machine="; ".join(f"{k} {v}" for k, v in info.items()) or machine(),
        date=_dt.datetime.fromtimestamp(
            pathlib.Path(path).stat().st_mtime, _dt.UTC
        ).strftime("%Y-%m-%d %H:%M UTC"),
        commit=commit(),
        mode="full",
    )
    return dict(
        name=name, title=title or name, columns=cols,
        rows=[[_fmt(r.get(c, "")) if not isinstance(r.get(c, ""), str)
               else r.get(c, "") for c in cols] for r in rows],
        notes="", headline={}, provenance=prov,
    )  # fmt: skip


# --- the docs check ---------------------------------------------------------

_NUM = re.compile(r"(?<![\w.])\d[\d,]*(?:\.\d+)?(?![\w])")
# numbers that name things, not results: "Eq. 2.5", "Table 1", "Paper 3 §3.1"
_REF = re.compile(
    r"(?:Eqs?\.|Tables?|Figures?|Fig\.|Papers?|§|[Ss]ections?|ch\.|chapter|"
    r"issue|test|tests|ref\.|Appendix)\s*[\d.,\-–and ]*$"
)
_INCLUDE = re.compile(r'--8<--\s+"([^"]+)"')
_LINK = re.compile(r"\]\(([^)#]*generated/[\w.-]+\.md)(?:#[^)]*)?\)")
# a docs page (whose site excludes docs/generated) cites a table in a comment
_FROM = re.compile(r"<!--\s*from:?\s*(\S*generated/[\w.-]+\.md)\s*-->")


def _numbers(text):
    text = re.sub(r"`[^`]*`", " ", text)  # code: commands, names
    text = re.sub(r"\]\([^)]*\)", "]", text)  # link targets
    text = re.sub(r"<!--.*?-->", " ", text, flags=re.S)
    text = _INCLUDE.sub(" ", text)
    out = []
    for m in _NUM.finditer(text):
        if _REF.search(text[max(0, m.start() - 30) : m.start()]):
            continue
        out.append(m.group())
    return out


def _value_set(text):
    vals = []
    for t in _NUM.findall(text):
        try:
            vals.append(float(t.replace(",", "")))
        except ValueError:
            pass
    return vals


def _quoted_in(token, values):
    x = float(token.replace(",", ""))
    d = len(token.split(".")[1]) if "." in token else 0
    return any(round(v, d) == x or v == x for v in values)


def _paragraphs(text):
    return [p for p in re.split(r"\n\s*\n|\n(?=\s*[-*] )", text) if p.strip()]


def _render_any(root, data) -> str:
    """A generated page's rendering: an experiment table (:func:`render_markdown`),
    or a ``benchmarks/flow.py --json`` result (``{"info", "rows", ...}``, rendered by
    that script's own ``markdown``)."""
    if "headline" in data or "info" not in data:
        return render_markdown(data)
    import importlib.util

    spec = importlib.util.spec_from_file_location(
        "_bench_flow", root / "benchmarks" / "flow.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.markdown(data)


def check(root=ROOT) -> list[str]:
    """The docs-number check; returns the problems (empty: pass)."""
    problems = []
    gen = root / "docs" / "generated"
    for md in sorted(gen.glob("*.md")):
        js = md.with_suffix(".json")
        if not js.exists():
            problems.append(f"docs/generated/{md.name}: no {js.name} beside it")
        elif _render_any(root, json.loads(js.read_text())) != md.read_text():
            problems.append(
                f"docs/generated/{md.name}: differs from the rendering of {js.name} "
                "(edited by hand? rerun `python -m jaxcave._docs render`)"
            )
    for page in CHECKED_PAGES:
        path = root / page
        if not path.exists():
            continue
        text = path.read_text()
        for inc in _INCLUDE.findall(text):
            if not (root / inc).exists():
                problems.append(f"{page}: include {inc} does not exist")
        for para in _paragraphs(text):
            targets = [(path.parent / t).resolve() for t in _LINK.findall(para)]
            targets += [
                (root / t if t.startswith("docs/") else path.parent / t).resolve()
                for t in _FROM.findall(para)
            ]
            targets += [(root / t).resolve() for t in _INCLUDE.findall(para)]
            if not targets or para.lstrip().startswith("|"):
                continue
            vals = []
            for t in targets:
                if t.exists():
                    vals += _value_set(t.read_text())
                elif not _INCLUDE.search(para):  # a missing include: reported above
                    problems.append(f"{page}: link to missing {t.name}")
            for tok in _numbers(para):
                if not _quoted_in(tok, vals):
                    first = " ".join(para.split())[:70]
                    problems.append(
                        f"{page}: {tok} is not in {', '.join(t.name for t in targets)}"
                        f" (paragraph '{first}...')"
                    )
        problems += _table_problems(page, text)
    return problems


def _table_problems(page, text):
    out = []
    lines = text.splitlines()
    i = 0
    in_code = False
    while i < len(lines):
        if lines[i].lstrip().startswith("```"):
            in_code = not in_code
        if in_code or not lines[i].lstrip().startswith("|"):
            i += 1
            continue
        j = i
        while j < len(lines) and lines[j].lstrip().startswith("|"):
            j += 1
        body = "\n".join(lines[i + 2 : j])
        before = "\n".join(lines[max(0, i - 4) : i])
        has_numbers = re.search(r"\d\.\d", body) is not None
        if has_numbers and "not-generated:" not in before:
            out.append(
                f"{page}:{i + 1}: a table of numbers that is neither generated "
                "(--8<-- include) nor marked <!-- not-generated: why -->"
            )
        i = j
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m jaxcave._docs")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("render", help="results/NAME.json -> docs/generated/NAME.md")
    r.add_argument("names", nargs="*")
    r.add_argument("--from-quick", action="store_true")
    b = sub.add_parser("bench", help="a benchmark JSON -> docs/generated/NAME.md")
    b.add_argument("json", type=pathlib.Path)
    b.add_argument("name")
    b.add_argument("--columns")
    b.add_argument("--title")
    b.add_argument("--command")
    sub.add_parser("check", help="the docs-number check (CI)")
    a = ap.parse_args(argv)
    if a.cmd == "render":
        for p in render(a.names, from_quick=a.from_quick):
            print(f"wrote {p.relative_to(ROOT)}")
    elif a.cmd == "bench":
        data = bench_table(
            a.json, a.name, title=a.title, command_line=a.command,
            columns=a.columns.split(",") if a.columns else None,
        )  # fmt: skip
        GENERATED.mkdir(parents=True, exist_ok=True)
        (GENERATED / f"{a.name}.json").write_text(json.dumps(data, indent=1) + "\n")
        (GENERATED / f"{a.name}.md").write_text(render_markdown(data))
        print(f"wrote docs/generated/{a.name}.md")
    else:
        problems = check()
        for p in problems:
            print(p)
        print(f"docs check: {len(problems)} problem(s)")
        return 1 if problems else 0
    return 0


if __name__ == "__main__":
    sys.exit(main())
