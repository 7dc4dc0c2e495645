"""``grade_tonnage.csv``: tonnes drawn above a cut-off grade and their mean grades.

For each grade column ``g`` and each cut-off ``c`` (21 evenly spaced values from the
lowest to the highest ``g`` of the cells drawn in any replicate), the tonnes drawn
whose ``g`` is at or above ``c`` and the tonnage-weighted mean of every grade column
over those tonnes. Cells of unknown ``g`` (missing values, :mod:`._sparse`) are left
out of the tonnes; a mean grade is over the tonnes whose grade is known. One row per
(grade, cut-off); ensembles report the mean and percentiles over replicates of each
quantity (a replicate that drew nothing above a cut-off has no mean grade there,
and is left out of that grade's percentiles). The figure ``grade_tonnage.png``
shows replicate 0 (:mod:`._figures`).
"""

from __future__ import annotations

import warnings
from collections.abc import Mapping, Sequence

import numpy as np

from .. import flow
from ._sparse import known_name

__all__ = ["GRADE_TONNAGE", "N_CUTOFFS", "grade_tonnage_columns", "grade_tonnage_table"]

GRADE_TONNAGE = "grade_tonnage.csv"
N_CUTOFFS = 21


def grade_tonnage_table(
    replicates: Sequence[tuple[np.ndarray, Mapping[str, np.ndarray]]],
    grade_names: Sequence[str],
    percentiles: Sequence[float] = (10.0, 50.0, 90.0),
    *,
    cutoffs: Mapping[str, np.ndarray] | None = None,
) -> dict[str, list]:
    """The grade-tonnage table of the parcels drawn.

    Args:
        replicates: per replicate, ``(tonnes, grades)``: the tonnes of each parcel
            drawn ``(n,)`` and each grade of those parcels ``{g: (n,)}`` (NaN:
            unknown).
        grade_names: the grade columns, in report order.
        percentiles: reported over replicates when there are several.
        cutoffs: per grade, the cut-offs (default: :data:`N_CUTOFFS` from the
            lowest to the highest known grade drawn in any replicate).

    Returns:
        CSV columns: ``grade``, ``cutoff``, then ``tonnes`` and each grade's mean
        (``<G>``) for one replicate, or ``<quantity>_mean`` and
        ``<quantity>_p<q>`` for several.
    """
    R = len(replicates)
    cols: dict[str, list] = {"grade": [], "cutoff": []}
    per: dict[str, list] = {"tonnes": [], **{G: [] for G in grade_names}}
    for g in grade_names:
        if cutoffs is not None and g in cutoffs:
            cut = np.asarray(cutoffs[g], float)
        else:
            known = [v[g][np.isfinite(v[g])] for _, v in replicates]
            known = np.concatenate(known) if known else np.zeros(0)
            if known.size == 0:
                continue  # nothing of known grade drawn: no rows
            cut = np.linspace(known.min(), known.max(), N_CUTOFFS)
        t_rep = np.zeros((R, cut.size))
        m_rep = {G: np.full((R, cut.size), np.nan) for G in grade_names}
        for r, (t, grades) in enumerate(replicates):
            t = np.asarray(t, float)
            a = np.asarray(grades[g], float)
            ok = np.isfinite(a)
            above = ok[None, :] & (np.where(ok, a, -np.inf)[None, :] >= cut[:, None])
            t_rep[r] = (above * t[None, :]).sum(axis=1)
            for G in grade_names:
                b = np.asarray(grades[G], float)
                okb = np.isfinite(b)
                w = above & okb[None, :]
                den = (w * t[None, :]).sum(axis=1)
                num = (w * (t * np.where(okb, b, 0.0))[None, :]).sum(axis=1)
                with np.errstate(invalid="ignore", divide="ignore"):
                    m_rep[G][r] = np.where(
                        den > 0, num / np.where(den > 0, den, 1), np.nan
                    )
        cols["grade"] += [g] * cut.size
        cols["cutoff"] += list(cut)
        per["tonnes"].append(t_rep)
        for G in grade_names:
            per[G].append(m_rep[G])
    for name, blocks in per.items():
        v = np.concatenate(blocks, axis=1) if blocks else np.zeros((R, 0))
        if R == 1:
            cols[name] = list(v[0])
            continue
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN: none above
            cols[f"{name}_mean"] = list(np.nanmean(v, axis=0))
            for q in percentiles:
                cols[f"{name}_p{q:g}"] = list(np.nanpercentile(v, q, axis=0))
    return cols


def drawn_parcels(inputs, states) -> list[tuple[np.ndarray, dict[str, np.ndarray]]]:
    """Per replicate, the tonnes and grades (NaN: unknown) of every cell drawn, from
    the extraction log of the final states (batched over replicates)."""
    names = tuple(inputs.block_model.attributes)
    R = int(np.shape(states.grid)[0])
    out = []
    for r in range(R):
        st = flow.replicate(states, r)
        if int(st.log_count) > st.geometry.log_capacity:
            raise ValueError(
                f"replicate {r}: the extraction log holds {st.geometry.log_capacity} "
                f"of the {int(st.log_count)} cells drawn"
            )
        log = flow.extraction_log(st)
        attrs = np.asarray(st.parcel_attributes)
        grades = {}
        for g in inputs.grade_names:
            a = attrs[names.index(g)][log["marker"]].astype(float)
            if g in inputs.grade_gaps:
                a = np.where(
                    attrs[names.index(known_name(g))][log["marker"]] > 0, a, np.nan
                )
            grades[g] = a
        out.append((np.asarray(log["tonnes"], float), grades))
    return out


def grade_tonnage_columns(
    inputs, states, percentiles: Sequence[float]
) -> dict[str, list]:
    """``grade_tonnage.csv`` of a run (:func:`grade_tonnage_table` of the cells
    drawn in each replicate)."""
    return grade_tonnage_table(
        drawn_parcels(inputs, states), inputs.grade_names, percentiles
    )
