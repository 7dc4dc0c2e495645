"""A flow-only checkpoint altered and re-signed (so only the content checks can
catch it) is refused on --resume with one line naming the file and the leaf:
NaN or inf in the history's d50 or attribute means at a period that drew, in
the score, or a trailing axis swapped."""

import numpy as np
import pytest

from jaxcave import flow


@pytest.fixture(scope="module")
def interrupted(tmp_path_factory):
    """The report-only demo, one replicate, interrupted after 2 of 6 periods."""
    from conftest import copy_quiet_demo, interrupt_cli

    base = tmp_path_factory.mktemp("ckc")
    toml = copy_quiet_demo(base)
    out = base / "out"
    rc = interrupt_cli([*_args(toml), "--out", str(out)], flow, "simulate")
    assert rc == 130
    return toml, out


def _args(toml):
    return ["run", str(toml), "--no-progress", "--replicates", "1",
            "--checkpoint-every", "2"]  # fmt: skip


def _at_drawn(value):
    """Put ``value`` into the first entry of history d50 (or attributes): period
    0, drawpoint 0, which draws in the demo (120 t a period)."""

    def edit(a, spec):
        a.reshape(-1)[0] = value
        return a

    return edit


def _swap_trailing(a, spec):
    spec["shape"] = [*spec["shape"][:-2], spec["shape"][-1], spec["shape"][-2]]
    return np.ascontiguousarray(np.swapaxes(a, -1, -2))


DAMAGE = {
    "NaN in history d50 where it drew": (".d50", _at_drawn(float("nan")),
                                         "history d50: not finite"),
    "inf in history attributes": (".attributes", _at_drawn(float("inf")),
                                  "history attributes: not finite"),
    "NaN in history attributes where it drew": (
        ".attributes", _at_drawn(float("nan")), "history attributes: not finite"),
    "swapped trailing axes of history attributes": (
        ".attributes", _swap_trailing, "history attributes: shape (1, 2, 1, 4)"),
    "NaN in the score": (".score", _at_drawn(float("nan")), "state score: not finite"),
}  # fmt: skip


@pytest.mark.parametrize("damage", list(DAMAGE))
def test_damaged_flow_checkpoint_is_refused_naming_file_and_leaf(
    interrupted, tmp_path, capsys, damage
):
    from conftest import assert_damaged_resume_refused

    toml, out0 = interrupted
    assert_damaged_resume_refused(_args(toml), out0, tmp_path, capsys, DAMAGE[damage])
