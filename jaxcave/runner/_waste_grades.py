"""``[dilution] waste_grades``: grades for material the block model leaves blank.

A planning export writes no grade (``-99``, empty) for waste it never assayed; read
as it is, such a cell is of *unknown* grade and is left out of the tonnage-weighted
grades (:mod:`._sparse`), so a diluted drawpoint reports the grade of its ore alone.
``waste_grades`` gives the missing values of the named materials a value (often 0):
``{CU_PCT = 0.0}`` for every ``[dilution] diluent`` material, or
``{waste = {CU_PCT = 0.0}, ...}`` per material. Only cells of that material whose
grade is missing get it (an ore block at ``-99`` stays unknown); cells of a
sub-blocked model hold the tonnage-weighted grade of the sub-blocks that have one,
so a value is given only where none of a cell's sub-blocks has one. Cells that are
air or solid rock are never drawn and keep theirs.
"""

from __future__ import annotations

import dataclasses
import types

import numpy as np

from .. import io
from ._errors import ScenarioError
from ._scenario import Scenario

__all__ = ["apply_waste_grades"]


def apply_waste_grades(
    scenario: Scenario,
    table: io.BlockModelTable,
    material: np.ndarray,
    labels: tuple[str, ...],
    diluent_ids: list[int],
    grades: tuple[str, ...],
    drawable: np.ndarray,
) -> tuple[io.BlockModelTable, list[dict]]:
    """The block model with the waste grades given to the missing values.

    Args:
        scenario: its ``waste_grades`` (material label or None, grade, value).
        table: the filled block model (:func:`._sparse.fill_absent`).
        material: material id per cell, ``(nx, ny, nz)``.
        labels: the label of each material id.
        diluent_ids: the ``[dilution] diluent`` ids (for the material-free form).
        grades: the grade columns of the run.
        drawable: cells that are neither air nor solid rock.

    Returns:
        ``(table, applied)``: ``applied`` is one JSON-ready record per material and
        grade: ``material``, ``grade``, ``value`` and ``cells`` (cells given it).
    """
    if not scenario.waste_grades:
        return table, []
    attrs = {k: np.array(v) for k, v in table.attributes.items()}
    applied = []
    for label, g, value in scenario.waste_grades:
        where = "dilution.waste_grades" + ("" if label is None else f".{label}")
        if g not in grades:
            raise ScenarioError(
                scenario.path,
                f"not a grade column of the run (grades: {', '.join(grades)})",
                field=f"{where}.{g}",
                value=g,
            )
        if label is None:
            ids = list(diluent_ids)
        elif label in labels:
            ids = [labels.index(label)]
        else:
            raise ScenarioError(
                scenario.path,
                f"not a material of the block model (materials: {', '.join(labels)})",
                field=where,
                value=label,
            )
        for m in ids:
            cells = (material == m) & ~np.isfinite(attrs[g]) & drawable
            attrs[g][cells] = value
            applied.append(
                {
                    "material": labels[m],
                    "grade": g,
                    "value": value,
                    "cells": int(cells.sum()),
                }
            )
    frozen = {}
    for k, v in attrs.items():
        v.flags.writeable = False
        frozen[k] = v
    return dataclasses.replace(
        table, attributes=types.MappingProxyType(frozen)
    ), applied


def waste_grade_note(name: str, applied: list[dict]) -> str | None:
    """The one-line note of the report (None: no waste grades)."""
    if not applied:
        return None
    parts = "; ".join(
        f"{a['grade']} = {a['value']:g} to {a['cells']} cell(s) of {a['material']}"
        for a in applied
    )
    return (
        f"{name}: waste grades ([dilution] waste_grades) given to cells whose grade "
        f"is missing: {parts}; these count in the tonnage-weighted grades"
    )
