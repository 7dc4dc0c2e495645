"""Every notebook in notebooks/ runs top to bottom in a fresh kernel, and what the
calibration notebooks print is checked against an independent value.

The notebooks are executed by the documentation site's hook
(``docs/hooks/notebooks.py``) into its git-ignored copies under docs/notebooks/, so
that ``mkdocs build`` afterwards (CI) reuses them instead of running each notebook a
second time; a copy is reused only while its key (the notebook's and the whole
package's SHA-256) matches, so a changed notebook or package re-executes it.
"""

import importlib.util
import json
import pathlib
import re

import numpy as np
import pytest

nbformat = pytest.importorskip("nbformat")
nbclient = pytest.importorskip("nbclient")

ROOT = pathlib.Path(__file__).resolve().parents[1]
NOTEBOOKS = sorted((ROOT / "notebooks").glob("*.ipynb"))
_NUM = r"(-?[\d.]+(?:e[-+]?\d+)?)"


def _hook():
    spec = importlib.util.spec_from_file_location(
        "jaxcave_docs_notebooks", ROOT / "docs" / "hooks" / "notebooks.py"
    )
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _executed(path):
    """The executed copy of ``path`` (executed now unless an up-to-date copy of this
    notebook and package exists) and its printed text."""
    hook = _hook()
    key = hook.cache_key(path)
    copy = hook.COPIES / path.name
    mark = hook._is_ours(copy)
    if mark is None or mark.get("key") != key:
        hook.execute(path, key)  # raises CellExecutionError on a failing cell
    nb = json.loads(copy.read_text())
    errors = [o for c in nb["cells"] for o in c.get("outputs", ())
              if o.get("output_type") == "error"]  # fmt: skip
    assert not errors, errors[0].get("ename")
    text = "".join(
        "".join(o.get("text", ""))
        for c in nb["cells"]
        for o in c.get("outputs", ())
        if o.get("output_type") == "stream"
    )
    return nb, text


@pytest.mark.parametrize("path", NOTEBOOKS, ids=[p.stem for p in NOTEBOOKS])
def test_notebook_runs(path):
    nb = nbformat.read(path, as_version=4)
    text = "".join(c.source for c in nb.cells if c.cell_type == "code")
    # the notebooks show their figures inline; none forces a backend itself
    assert 'matplotlib.use("Agg")' not in text, f"{path.name} forces a backend"
    assert not any(
        cell.get("outputs") for cell in nb.cells if cell.cell_type == "code"
    ), f"{path.name} is committed with outputs; clear them"
    executed, printed = _executed(path)
    code = [c for c in executed["cells"] if c["cell_type"] == "code"]
    assert all(c.get("execution_count") for c in code), "a cell did not run"
    if path.stem in CHECKS:
        CHECKS[path.stem](printed)


def _values(pattern, printed):
    """The numbers of the first printed line matching ``pattern``."""
    found = re.search(pattern, printed)
    assert found, f"no line matching {pattern!r} in the notebook's output"
    return [float(x) for x in found.groups()]


def _grad_step(printed, rel):
    """The notebook's own gradient (jax.grad / filter_grad) against its central
    difference, both as printed, within ``rel``; and its one step downhill lowered
    the loss it printed."""
    g, fd = _values(rf"grad {_NUM}, central difference {_NUM}", printed)
    assert g == pytest.approx(fd, rel=rel) and g != 0.0, (g, fd)
    before, after = _values(rf"one step \(lr = [^)]*\): \w+ {_NUM} -> {_NUM}", printed)
    assert after < before


def _flow_grad(printed):
    """expected_grad's dE[S]/dn against the common-random-number central
    difference the notebook prints, within 3 combined standard errors (a 0.3 %
    false-alarm rate for a Gaussian difference), and n recovered."""
    g, se = _values(rf"dE\[S\]/dn = {_NUM} \+- {_NUM}", printed)
    fd, fd_se = _values(rf"difference \(h = [^)]*\): {_NUM} \+- {_NUM}", printed)
    assert abs(g - fd) < 3.0 * np.hypot(se, fd_se), (g, se, fd, fd_se)
    n, n_se, true = _values(rf"fitted n = {_NUM} \+- {_NUM} \(true {_NUM}\)", printed)
    assert abs(n - true) < 2.0 * n_se and n_se > 0


def _fines(printed):
    """Eq. 4 for one void (coarse cell above, fine diagonal cell), computed here
    from the weights d^-n d50^-m, against the probabilities the notebook prints
    (3 decimals)."""
    got = [float(x) for x in re.findall(r"m = \d: P = ([\d.]+)", printed)]
    got += [float(re.search(r"m = 2: ([\d.]+)", printed).group(1))]
    n = 3.4
    for m, p in zip((0.0, 1.0, 2.0), got, strict=True):
        fine, coarse = np.sqrt(3.0) ** -n * 0.09**-m, 1.15**-m
        assert p == pytest.approx(fine / (fine + coarse), abs=5e-4)


# stderr/stdout of each notebook, checked by value (the others: ran, no error)
CHECKS = {
    # 1e-4: central differences at h = 1e-6..1e-7 of smooth float64 losses agree
    # with the exact gradient to about 1e-6 relative; 1e-4 leaves room for the
    # printed 8 significant digits and for rounding in the loss
    "calibrate_bccm": lambda t: _grad_step(t, 1e-4),
    "calibrate_stress": lambda t: _grad_step(t, 1e-4),
    "travel_distance": lambda t: _grad_step(t, 1e-4),
    "calibrate_flow": _flow_grad,
    "fines_migration": _fines,
}


def test_every_calibration_notebook_is_checked_by_value():
    names = {p.stem for p in NOTEBOOKS}
    assert {"calibrate_bccm", "calibrate_stress", "travel_distance",
            "calibrate_flow"} <= names <= set(CHECKS) | {"flow_ensemble",
                                                         "your_mine"}  # fmt: skip
