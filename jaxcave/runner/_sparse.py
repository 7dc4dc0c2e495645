"""Sparse block models: what the absent blocks become, and grades with gaps.

A planning package exports only the blocks that exist (:class:`jaxcave.io.
BlockModelTable` marks them in ``present``). For a flow model every cell needs a
state, so the scenario's rules decide (``docs/cli.md``, ``[block_model]``):

- ``absent_above`` (default ``"air"``): absent cells above the highest block of
  their plan column: the surface, air.
- ``absent_below`` (default ``"rock"``): absent cells below it, and every cell of a
  plan column with no block at all: ``"air"``, ``"rock"`` (solid, not caved) or
  the label of a material of the model, which the cells then hold with the
  median density and d50 of that material's blocks and no grades.

Grades missing in present blocks (empty cells, NaN, ``-99``, ``-999``) are left
out of the tonnage-weighted grades: the flow carries, for each grade with gaps, the
grade with gaps as 0 and an indicator attribute (1 where the grade is known), so a
report's grade is ``sum(t g) / sum(t known)`` over the tonnes drawn and the tonnes
of unknown grade are ``sum(t (1 - known))``. This stage depends only on the
scenario (:mod:`._scenario`) and :mod:`jaxcave.io`.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np

from .. import io

__all__ = [
    "KNOWN_SUFFIX",
    "SparseFill",
    "fill_absent",
    "grade_attributes",
    "known_name",
]

KNOWN_SUFFIX = "__known"
RULES = ("air", "rock")


def known_name(grade: str) -> str:
    """The indicator attribute carried with a grade that has gaps."""
    return f"{grade}{KNOWN_SUFFIX}"


@dataclasses.dataclass(frozen=True, eq=False)
class SparseFill:
    """The absent cells of a block model and what they became.

    Attributes:
        table: the block model with every cell filled (absent cells hold the
            filling material's values, NaN grades).
        source: the block model as read (absent cells NaN / -1).
        air: ``(nx, ny, nz)`` cells that are air.
        rock: ``(nx, ny, nz)`` cells that are solid rock (not caved).
        counts: JSON-ready counts for the report: ``rows``, ``cells``,
            ``present``, ``absent_above``, ``absent_below``,
            ``sub_blocked_cells``, ``partly_covered_cells`` (sub-blocks fill
            part of the cell: its density is the tonnes over the whole cell),
            ``missing`` (column -> rows with a missing value), the rules.
    """

    table: io.BlockModelTable
    source: io.BlockModelTable
    air: np.ndarray
    rock: np.ndarray
    counts: dict


def _top_mask(present: np.ndarray) -> np.ndarray:
    """Cells strictly above the highest present cell of their plan column (a column
    with no block has no top: nothing is above it)."""
    nz = present.shape[2]
    any_ = present.any(axis=2)
    top = nz - 1 - np.argmax(present[:, :, ::-1], axis=2)  # highest present k
    k = np.arange(nz)[None, None, :]
    return any_[:, :, None] & (k > top[:, :, None])


def _labels(table, column) -> list[str]:
    if column in table.codes:
        return list(table.codes[column])
    v = np.asarray(table.attributes[column])
    return sorted({str(int(x)) for x in v[np.isfinite(v)] if x == int(x)}, key=int)


def _material_id(table, column, label: str) -> int | None:
    if column in table.codes:
        return table.codes[column].get(label)
    return int(label) if label in _labels(table, column) else None


def fill_absent(
    table: io.BlockModelTable,
    material_column: str,
    *,
    above: str = "air",
    below: str = "rock",
    grades: tuple[str, ...] = (),
    error=ValueError,
) -> SparseFill:
    """Fill the absent cells of ``table`` by the rules ``above`` and ``below``.

    Args:
        table: the block model as read.
        material_column: its material column (text codes or integer ids).
        above, below: ``"air"``, ``"rock"`` or a material label (a text code of
            the material column, or an integer id of a numeric one).
        grades: the grade columns: unknown (NaN) in filled cells; every other
            numeric column (density, d50, UCS, ...) gets the median over the
            filling material's blocks (air and rock: over all blocks).
        error: called as ``error(field, problem, value)`` to make the exception.
    """
    present = (
        np.ones(table.shape, bool) if table.present is None else table.present.copy()
    )
    up = _top_mask(present) & ~present
    down = ~present & ~up
    air = np.zeros(table.shape, bool)
    rock = np.zeros(table.shape, bool)
    attrs = {k: np.array(v) for k, v in table.attributes.items()}
    mat = attrs[material_column]
    numeric = [k for k in attrs if k not in table.codes and k != material_column]
    for field, rule in (
        ("block_model.absent_above", above),
        ("block_model.absent_below", below),
    ):  # checked even where no block is absent: a typo is a typo
        if rule not in RULES and _material_id(table, material_column, rule) is None:
            known = ", ".join(_labels(table, material_column))
            raise error(
                field,
                f"expected 'air', 'rock' or a material of column "
                f"{material_column!r} ({known})",
                rule,
            )
    for field, rule, cells in (
        ("block_model.absent_above", above, up),
        ("block_model.absent_below", below, down),
    ):
        if not cells.any():
            continue
        if rule == "air":
            air |= cells
            own = present
        elif rule == "rock":
            rock |= cells
            own = present
        else:
            m = _material_id(table, material_column, rule)
            if m is None:
                known = ", ".join(_labels(table, material_column))
                raise error(
                    field,
                    f"expected 'air', 'rock' or a material of column "
                    f"{material_column!r} ({known})",
                    rule,
                )
            own = present & (mat == m)
            if not own.any():
                raise error(
                    field,
                    f"material {rule!r} has no block in the model to take its "
                    "density and d50 from",
                    rule,
                )
        mat[cells] = 0 if rule in RULES else m
        # the filling material's median properties; grades stay unknown (NaN).
        # Air and rock cells are never drawn: their numbers only need to be
        # finite for the models' checks.
        for k in numeric:
            if k in grades:
                continue
            v = attrs[k][own]
            v = v[np.isfinite(v)]
            attrs[k][cells] = float(np.median(v)) if v.size else 0.0
    filled = dataclasses.replace(
        table, attributes=types.MappingProxyType(attrs), present=None
    )
    counts = {
        "rows": table.n_rows,
        "cells": int(present.size),
        "present": int(present.sum()),
        "absent_above": int(up.sum()),
        "absent_below": int(down.sum()),
        "absent_above_rule": above,
        "absent_below_rule": below,
        "sub_blocked_cells": table.n_subblocked,
        "partly_covered_cells": (
            0
            if table.coverage is None
            else int(((table.coverage > 0) & (table.coverage < 1 - 1e-9)).sum())
        ),
        "missing_values": dict(table.missing),
        "bearing_deg": table.bearing_deg,
        "resampled": table.resampled,
    }
    return SparseFill(filled, table, air, rock, counts)


def grade_attributes(
    table: io.BlockModelTable,
    grades: tuple[str, ...],
    granular: np.ndarray,
) -> tuple[dict[str, np.ndarray], tuple[str, ...]]:
    """The flow attributes of the grades: each grade with NaN as 0 and, for a grade
    with gaps in the cells that can flow, its indicator (``known_name``).

    Returns ``(attributes, grades_with_gaps)``."""
    out, gaps = {}, []
    for g in grades:
        a = np.asarray(table.attributes[g], float)
        known = np.isfinite(a)
        out[g] = np.where(known, a, 0.0)
        if not known[granular].all():
            gaps.append(g)
    for g in gaps:
        out[known_name(g)] = np.isfinite(np.asarray(table.attributes[g])).astype(float)
    return out, tuple(gaps)
