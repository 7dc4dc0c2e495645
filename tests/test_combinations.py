"""Every scenario section combines (issue 23): the combination matrix.

Factors (144 cells in the full product): block model {dense (the bundled demo),
sparse with sub-blocks (``tests/data/sparse``)} x cave {none, surveyed surfaces,
propagation rule} x draw control {none, ``uniform``, ``band``} x coupling {off,
on (stress and fragmentation)} x backend {jax, native} x run {uninterrupted,
checkpointed, interrupted and resumed}.

Design: the rows of ``ROWS`` cover every pair of levels of every two factors
(``test_design_covers_every_pair`` checks it), with the triples most likely to
break forced in first: sparse + cave surfaces + coupling + resume, sparse +
propagation + band + native + resume, dense + surfaces + uniform + coupling +
native + resume, dense + propagation + band + coupling + resume (the cave, the
coupled stress/fragmentation state and the checkpoint meet there). 11 rows instead
of 144: a failure of two features together shows in a pair; a full product would
cost 144 simulations and their compilations. At about 30 s of CPU a row
(compilation included, 2-core dev machine) the design does not fit the default
suite's budget: ``DEFAULT``, three rows that take every level of every factor, runs
there, the whole design with ``-m slow``. Every cell of the product runs (none
is refused: ``REFUSED`` is empty, and each row asserts it runs), so the one-line
refusal check applies to nothing today; it is kept so a refusal added later must
be listed here with its reason.

Each run (one replicate, the demo's and the sparse fixture's periods) checks:
parcels conserved exactly (the markers in the grid and the extraction log are each
once, and are the blocks granular at the start or caved since), tonnes drawn =
the rule's tonnes less what the simulator owes (whole cells), the rule's tonnes
<= the tonnes asked and given + carried = asked, balances printed without float
noise, caved cells > 0 where a cave is given, dilution entries in [0, 100] or
empty (not reached), and a resumed run equal bit for bit to the uninterrupted one.
"""

import csv
import itertools
import json
import shutil

import jax
import numpy as np
import pytest
from conftest import coupling_section

from jaxcave import flow, runner
from jaxcave.runner._checkpoint import Checkpoint, run_identity


def _ids(row):
    return "-".join(row)


FACTORS = {
    "model": ("dense", "sparse"),
    "cave": ("none", "surfaces", "propagation"),
    "draw": ("none", "uniform", "band"),
    "coupling": ("off", "on"),
    "backend": ("jax", "native"),
    "run": ("whole", "resume"),
}
ROWS = [
    ("sparse", "surfaces", "none", "on", "jax", "resume"),
    ("sparse", "propagation", "band", "off", "native", "resume"),
    ("dense", "surfaces", "uniform", "on", "native", "resume"),
    ("dense", "propagation", "band", "on", "jax", "resume"),
    ("dense", "none", "none", "off", "jax", "resume"),
    ("sparse", "none", "uniform", "on", "native", "whole"),
    ("dense", "none", "uniform", "off", "jax", "whole"),
    ("dense", "propagation", "none", "off", "native", "whole"),
    ("dense", "none", "band", "off", "jax", "whole"),
    ("dense", "surfaces", "band", "off", "jax", "whole"),
    ("dense", "propagation", "uniform", "off", "jax", "whole"),
]
REFUSED: dict = {}  # row -> the one-line refusal expected (none today)
# the rows of the default suite (about 30 s of CPU a row on the 2-core dev machine,
# compilation included): the two risky sparse rows and a dense one, which between
# them take every level of every factor; the others run with ``-m slow``
DEFAULT = {ROWS[0], ROWS[1], ROWS[6]}


def _params(rows):
    return [
        pytest.param(r, id=_ids(r), marks=() if r in DEFAULT else pytest.mark.slow)
        for r in rows
    ]


def test_design_covers_every_pair():
    names = list(FACTORS)
    for a, b in itertools.combinations(range(len(names)), 2):
        seen = {(r[a], r[b]) for r in ROWS}
        want = set(itertools.product(FACTORS[names[a]], FACTORS[names[b]]))
        assert seen == want, (names[a], names[b], want - seen)
    # the default suite's rows take every level of every factor
    for i, name in enumerate(names):
        assert {r[i] for r in DEFAULT} == set(FACTORS[name]), name


# the coupled rows: stress every period, fragmentation of each material's PSD
_DENSE_COUPLING = coupling_section({"ore": (0.3, "MeanDia"), "waste": (0.1, "MeanDia")})
_SPARSE_COUPLING = coupling_section({"ORE": (0.2, 0.5), "CAP": (0.3, 0.8)})


def _scenario(tmp, row):
    model, cave, draw, coupling, backend, _ = row
    d = tmp / _ids(row)
    if model == "dense":
        shutil.copytree(runner.bundled_scenario_path().parent, d)
        text = (d / "demo.toml").read_text().replace("replicates = 4", "replicates = 1")
        shapes = ["cave_p1.csv", "cave_p2.csv", "cave_p3.csv"]
        if cave != "none":
            text = text.replace('cave_surface = "cave_back.csv"', "")
        h = 2.0
    else:
        from test_runner_sparse_cave import sparse_cave_scenario

        src = sparse_cave_scenario(tmp / f"src-{_ids(row)}", cave=False)
        shutil.copytree(src.parent, d)
        text = (d / "sc.toml").read_text()
        h = 4.0
    text = text.replace("figures = true", "figures = false")
    text = text.replace("fields = true", "fields = false")
    text = text.replace("[flow]", f'[flow]\nbackend = "{backend}"')
    if draw != "none":
        text += f'\n[draw_control]\nstrategy = "{draw}"\n'
        if draw == "band":
            text += f"band_m = {2 * h:g}\n"
    if coupling == "on":
        text += _DENSE_COUPLING if model == "dense" else _SPARSE_COUPLING
    if cave != "none":
        text += "\n[cave]\nswell = 1.15\n"
        if model == "dense":
            first = shapes if cave == "surfaces" else shapes[:1]
            text += f"shapes = {json.dumps(first)}\n"
        elif cave == "surfaces":
            text += 'surfaces = "backs.csv"\n'
        else:  # the first surveyed back only, then the rule
            rows = (d / "backs.csv").read_text().splitlines()
            (d / "back1.csv").write_text(
                "\n".join(r for r in rows if r[:2] not in ("2,", "3,")) + "\n"
            )
            text += 'surfaces = "back1.csv"\n'
        if cave == "propagation":
            text += f"propagation_limit_m = 0.0\npropagation_rate_m = {h:g}\n"
    (d / "matrix.toml").write_text(text)
    return d / "matrix.toml"


class _Stop(Exception):
    pass


def _resumed(inputs, out, backend):
    """The run checkpointed every period, stopped after its first chunk's
    checkpoint, then resumed from it."""
    sc = inputs.scenario
    kind = ("flow" if inputs.coupling is None else "coupled") + (
        "" if inputs.cave is None else "+cave"
    )
    ident = run_identity(sc, kind=kind, seed=sc.seed, replicates=1,
                         periods=len(inputs.periods), backend=backend)  # fmt: skip
    ck = Checkpoint(out, 1, ident)
    real = ck.save_run

    def stop_after_first(*a):
        real(*a)
        raise _Stop

    ck.save_run = stop_after_first
    with pytest.raises(_Stop):
        runner.simulate_scenario(inputs, progress=False, checkpoint=ck)
    assert ck.header()["periods_done"] == 1
    ck = Checkpoint(out, 1, ident)
    res = runner.simulate_scenario(inputs, progress=False, checkpoint=ck, resume=True)
    ck.remove()
    return res


_RUNS: dict = {}


def _run(tmp_path_factory, row):
    if row not in _RUNS:
        tmp = tmp_path_factory.mktemp("matrix")
        inputs = runner.build_inputs(runner.load_scenario(_scenario(tmp, row)))
        res = runner.simulate_scenario(inputs, progress=False)
        out = runner.write_outputs(res, tmp / "out")
        again = _resumed(inputs, tmp / "ck", row[4]) if row[5] == "resume" else None
        _RUNS[row] = (res, out, again)
    return _RUNS[row]


def _same(a, b):
    la, lb = jax.tree.leaves(a), jax.tree.leaves(b)
    assert len(la) == len(lb)
    for x, y in zip(la, lb, strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert np.array_equal(x, y, equal_nan=x.dtype.kind in "fc")


@pytest.mark.parametrize("row", _params(ROWS))
def test_combination(tmp_path_factory, row):
    assert row not in REFUSED  # every combination runs today
    res, out, again = _run(tmp_path_factory, row)
    inp = res.inputs
    bm = inp.block_model
    st = flow.replicate(res.states, 0)
    assert res.backend == row[4]

    # parcels conserved exactly: every block granular at the start or caved since
    # is once in the grid or the extraction log, nothing else is
    have = np.asarray(bm.granular).copy()
    if res.cave is not None:
        have |= (res.cave["caved_periods"][0] >= 0) & ~np.asarray(bm.air)
    want = np.flatnonzero(have.reshape(-1))
    grid = np.asarray(flow.cell_markers(st)).reshape(-1)
    log = flow.extraction_log(st)
    seen = np.sort(np.concatenate([grid[grid >= 0], log["marker"]]))
    np.testing.assert_array_equal(seen, want)

    # tonnes: drawn + owed = the rule's tonnes (whole cells); the rule's <= asked
    hist = res.history
    drawn = np.asarray(hist.tonnes, float)[0].sum(axis=0)
    owed = np.asarray(hist.owed, float)[0, -1]
    given = np.asarray(inp.schedule, float).sum(axis=0)
    np.testing.assert_allclose(drawn + owed, given, rtol=1e-9, atol=1e-6)
    cell_t = float(np.asarray(bm.cell_tonnes)[have].max())
    assert np.all(drawn <= given + cell_t + 1e-9)
    if inp.draw_control is not None:
        plan = inp.draw_control
        asked = plan["requested_t"].sum()
        assert plan["given_t"].sum() <= asked * (1 + 1e-12)
        assert plan["given_t"].sum() + plan["carried_t"][-1] == pytest.approx(
            asked, rel=1e-12
        )
        with open(out / "draw_control_periods.csv", newline="") as f:
            for r in csv.DictReader(f):
                for k in ("carried_t", "carried_in_t", "target_t"):
                    v = abs(float(r[k]))
                    # no float noise (a residue of the rule's sums prints as 0)
                    assert v == 0 or v > 1e-9 * asked, (k, r[k])

    summary = json.loads((out / "summary.json").read_text())
    if row[1] != "none":
        cave = summary["cave"]
        assert cave["parcels_conserved"] is True
        assert sum(cave["caved_cells_per_period"]) > 0
    if row[3] == "on":
        assert res.stress is not None and res.frag_report is not None
    with open(out / "drawpoint_summary.csv", newline="") as f:
        for r in csv.DictReader(f):
            de = r["dilution_entry_pct"]
            assert de == "" or 0.0 <= float(de) <= 100.0, (r["drawpoint"], de)

    if again is not None:  # resumed bit for bit
        _same(res.states, again.states)
        _same(res.history, again.history)
        if res.cave is not None:
            keep = [k for k in res.cave if k != "balance"]
            _same([res.cave[k] for k in keep], [again.cave[k] for k in keep])
        if res.frag_report is not None:
            _same(res.frag_report, again.frag_report)


# One HOD: the draw-control rule's HOD at the end of the run equals the summary's
# (both from jaxcave.runner._draw_column), to the one cell the simulator draws whole.
@pytest.mark.parametrize("row", _params([r for r in ROWS if r[2] != "none"]))
def test_one_hod_across_rule_and_summary(tmp_path_factory, row):
    res, out, _ = _run(tmp_path_factory, row)
    plan = res.inputs.draw_control
    with open(out / "drawpoint_summary.csv", newline="") as f:
        hod = {r["drawpoint"]: float(r["hod_m"]) for r in csv.DictReader(f)}
    cell_t = float(np.asarray(res.inputs.block_model.cell_tonnes).max())
    for d, name in enumerate(res.inputs.drawpoints.names):
        # the simulator draws whole cells: at most one cell's tonnes apart
        tol = cell_t / plan["tonnes_per_m"][d] + 1e-9
        assert abs(plan["hod_given_m"][-1, d] - hod[name]) <= tol, name


@pytest.mark.slow  # 2 x 16 replicates of the demo with a growing cave
def test_backends_agree_in_law_on_tonnes_by_material(tmp_path):
    """The dense demo with three cave shapes, 16 replicates on each backend: the
    waste tonnes drawn per replicate have the same law (Welch's t and
    Kolmogorov-Smirnov, p > 0.001 each; the two kernels use other random streams,
    so only the law can agree), and each replicate draws the same total."""
    from scipy import stats

    row = ("dense", "surfaces", "none", "off", "jax", "whole")
    toml = _scenario(tmp_path, row)
    waste = {}
    for backend in ("jax", "native"):
        sc = runner.load_scenario(toml)
        inputs = runner.build_inputs(sc)
        res = runner.simulate_scenario(
            inputs, replicates=16, progress=False, backend=backend
        )
        w = inputs.material_labels.index("waste")
        tbm = np.asarray(res.history.tonnes_by_material, float)  # (R, P, D, M)
        waste[backend] = tbm[..., w].sum(axis=(1, 2))
        total = tbm.sum(axis=(1, 2, 3))
        assert np.ptp(total) <= float(np.asarray(inputs.block_model.cell_tonnes).max())
    a, b = waste["jax"], waste["native"]
    assert stats.ttest_ind(a, b, equal_var=False).pvalue > 1e-3, (a.mean(), b.mean())
    assert stats.ks_2samp(a, b).pvalue > 1e-3
