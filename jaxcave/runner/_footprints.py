"""Drawpoint footprints: the cells each drawpoint draws from.

By default a drawpoint is the one block that contains its coordinates. The
scenario's ``[drawpoints]`` table widens it (``docs/cli.md``):

- ``footprint_m = [wx, wy]``: the cells of the drawpoint's level whose centroids lie
  within the ``wx x wy`` rectangle (m, edges included) centred on the drawpoint's
  coordinates, and always the cell containing it;
- ``drawbells = true``: drawpoints sharing a drawbell id share the bell's opening:
  the bounding box of their coordinates widened by ``footprint_m / 2`` on each side
  (0 without ``footprint_m``); each cell of it goes to the nearest drawpoint of the
  bell in plan (ties to the first in file order), except that every drawpoint keeps
  the cell containing it. Drawpoints without a drawbell id keep their own footprint.

Cells are indexed on the block model's lattice, so a footprint reaching past the
grid names cells outside it; :meth:`jaxcave.flow.Drawpoints.validate` then refuses
those, cells in solid rock and cells shared by two drawpoints, naming the
drawpoints and the cell.
"""

from __future__ import annotations

import numpy as np

from .. import io
from ._errors import ScenarioError
from ._scenario import Scenario

__all__ = ["drawpoint_footprints"]

# centroids on a rectangle's edge count as inside (edge rounding in file coordinates)
_EDGE_TOL = 1e-9


def _span(lo_m: float, hi_m: float, origin_m: float, h: float) -> range:
    """Lattice indices whose centroid ``origin + i h`` lies in ``[lo, hi]``."""
    a = int(np.ceil((lo_m - origin_m) / h - _EDGE_TOL))
    b = int(np.floor((hi_m - origin_m) / h + _EDGE_TOL))
    return range(a, b + 1)


def _box(table, k, e_lo, e_hi, n_lo, n_hi) -> list[tuple[int, int, int]]:
    (x0, y0, _), h = table.origin_m, table.cell_size_m
    return [
        (i, j, k) for i in _span(e_lo, e_hi, x0, h) for j in _span(n_lo, n_hi, y0, h)
    ]


def _own_first(own, cells) -> tuple[tuple[int, int, int], ...]:
    return (own, *sorted(c for c in set(cells) if c != own))


def drawpoint_footprints(
    scenario: Scenario,
    records: tuple[io.DrawpointRecord, ...],
    table: io.BlockModelTable,
) -> tuple[tuple[tuple[int, int, int], ...], ...]:
    """The footprint cells of every drawpoint, in file order.

    Args:
        scenario: gives ``footprint_m`` (m) and ``drawbells``.
        records: the drawpoints as read with the block model (``cell`` set).
        table: the block model's grid.

    Returns:
        Per drawpoint a tuple of ``(i, j, k)`` cells, the cell containing it first
        and the rest in index order (cells may lie outside the grid: checked by
        :meth:`jaxcave.flow.Drawpoints.validate`). Raises :class:`ScenarioError`
        when ``drawbells`` is set but the drawpoints file has no drawbell ids, or
        when the drawpoints of one bell lie on different levels.
    """
    wx, wy = scenario.footprint_m or (0.0, 0.0)
    h = table.cell_size_m
    own = []
    for r in records:
        if scenario.footprint_m is None:
            own.append((r.cell,))
            continue
        cells = _box(
            table, r.cell[2], r.easting_m - wx / 2, r.easting_m + wx / 2,
            r.northing_m - wy / 2, r.northing_m + wy / 2,
        )  # fmt: skip
        own.append(_own_first(r.cell, cells))
    if not scenario.drawbells:
        return tuple(own)

    if all(r.drawbell is None for r in records):
        raise ScenarioError(
            scenario.drawpoints,
            "drawpoints.drawbells = true in "
            f"{scenario.path.name}, but this file has no drawbell ids (a column "
            "DBID, Drawbell, Drawbell_ID, DB or Bell)",
            field="drawbell",
        )
    bells: dict[str, list[int]] = {}
    for d, r in enumerate(records):
        if r.drawbell is not None:
            bells.setdefault(r.drawbell, []).append(d)
    out = list(own)
    (x0, y0, _) = table.origin_m
    for bell, members in bells.items():
        levels = {records[d].cell[2] for d in members}
        if len(levels) > 1:
            names = ", ".join(records[d].name for d in members)
            raise ScenarioError(
                scenario.drawpoints,
                f"the drawpoints of drawbell {bell!r} ({names}) lie on different "
                "levels; a drawbell opens on one level",
                field="drawbell",
                value=bell,
            )
        e = np.array([records[d].easting_m for d in members])
        n = np.array([records[d].northing_m for d in members])
        box = _box(
            table, levels.pop(), e.min() - wx / 2, e.max() + wx / 2,
            n.min() - wy / 2, n.max() + wy / 2,
        )  # fmt: skip
        mine: dict[int, list] = {d: [] for d in members}
        forced = {records[d].cell: d for d in members}
        for c in box:
            if c in forced:
                mine[forced[c]].append(c)
                continue
            cx, cy = x0 + c[0] * h, y0 + c[1] * h
            # argmin: ties go to the first drawpoint of the bell in file order
            mine[members[int(np.argmin(np.hypot(e - cx, n - cy)))]].append(c)
        for d in members:
            out[d] = _own_first(records[d].cell, mine[d])
    return tuple(out)
