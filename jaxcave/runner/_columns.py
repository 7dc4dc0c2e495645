"""Block-model columns named by a scenario, found in the block model as read.

Shared by the input builders (:mod:`._inputs`, :mod:`._coupling`): a column is
found by its exact name, else case-insensitively, and a missing one is a one-line
:class:`ScenarioError` naming the scenario field and listing the file's columns.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .. import io
from ._errors import ScenarioError
from ._scenario import Scenario

__all__ = ["column", "first_bad"]


def column(table: io.BlockModelTable, name: str, scenario: Scenario, field: str):
    """The block-model column ``name`` (exact, else case-insensitive); a
    :class:`ScenarioError` naming the scenario ``field`` when there is none."""
    if name in table.attributes:
        return name
    matches = [c for c in table.attributes if c.lower() == name.lower()]
    if len(matches) == 1:
        return matches[0]
    raise ScenarioError(
        scenario.path,
        f"no such column in {Path(table.path).name} (its columns: "
        f"{', '.join(table.attributes)})",
        field=field,
        value=name,
    )


def first_bad(table: io.BlockModelTable, bad: np.ndarray) -> str:
    """Where the first ``True`` of ``bad`` ``(nx, ny, nz)`` is, in model coordinates."""
    i, j, k = (int(v) for v in np.argwhere(bad)[0])
    x, y, z = (
        o + c * table.cell_size_m
        for o, c in zip(table.origin_m, (i, j, k), strict=True)
    )
    return f"at the block centred at ({x:g}, {y:g}, {z:g})"
