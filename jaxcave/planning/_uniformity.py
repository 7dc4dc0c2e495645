"""Uniformity of draw: the Uniformity Index and Specific Uniformity Index (thesis
Eq. 2.8) and Table 1's relation of the tonnes drawn in isolation to the dilution
entry.

Eq. 2.8 (Susaeta), for a drawpoint p in a period::

    UI = Delta + Gamma (t_p - t_min) / (t_max^2 n) * sum_i (t_max - t_i)

with Delta the inactive drawpoints around p, Gamma = 99/89, t_p the tonnes of p,
t_min / t_max the least / most tonnes of a neighbour of p, t_i the tonnes of
neighbour i and n the number of drawpoints including p. The second term is the
SUI, 0 for absolutely uniform and 1 for isolated draw.

Interpretation (the thesis's wording leaves it open; ours is stated here and in
``docs/planning.md``): the sum, t_min and t_max run over the *group* of p and its
*active* neighbours (n of them, p included); inactive neighbours are counted in
Delta only. Then ``t_min <= t_p <= t_max`` and the SUI lies in
``[0, Gamma (n - 1) / n]``, i.e. in [0, 0.989] for the eight neighbours of a
regular layout, matching the thesis's "varies from 0 to 1". A drawpoint that does
not draw in the period has no UI (NaN).
"""

from __future__ import annotations

import dataclasses
from importlib import resources
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import Array
from jax.typing import ArrayLike

from .._validate import check
from ..data._table import Column, read_comments, read_table

__all__ = [
    "GAMMA",
    "uniformity_index",
    "neighbours_within",
    "default_neighbour_radius",
    "UniformityDERow",
    "load_uniformity_table",
    "uniformity_table_provenance",
    "table1_fit",
    "dilution_entry_from_isolation",
    "isolated_tonnage_pct",
]

#: Gamma of Eq. 2.8.
GAMMA = 99.0 / 89.0


def uniformity_index(
    tonnes: ArrayLike, neighbours: ArrayLike
) -> tuple[Array, Array, Array]:
    """UI, SUI and Delta of every drawpoint in a period, thesis Eq. 2.8.

    Args:
        tonnes: tonnes drawn per drawpoint in the period, ``(..., D)`` (>= 0);
            leading axes (periods, replicates) are batched.
        neighbours: ``(D, D)`` boolean adjacency, ``neighbours[p, i]`` true when
            i is a neighbour of p (the diagonal is ignored).

    Returns:
        ``(ui, sui, delta)``, each ``(..., D)``; ``ui`` and ``sui`` are NaN where
        the drawpoint does not draw (``tonnes <= 0``), ``delta`` is the count of
        inactive neighbours (float).
    """
    t = jnp.asarray(check(tonnes, lambda v: ~(v >= 0), "tonnes", ">= 0 t"))
    nb = jnp.asarray(neighbours, bool)
    D = t.shape[-1]
    if nb.shape != (D, D):
        raise ValueError(
            f"neighbours: expected a ({D}, {D}) adjacency for {D} drawpoints, got "
            f"{nb.shape}"
        )
    return _ui_core(t, nb)


@jax.jit
def _ui_core(t, nb):
    D = t.shape[-1]
    nb = nb & ~jnp.eye(D, dtype=bool)
    active = t > 0
    tp = t[..., :, None]  # (..., p, 1)
    ti = t[..., None, :]  # (..., 1, i)
    act_i = active[..., None, :]
    delta = jnp.sum(nb & ~act_i, axis=-1).astype(t.dtype)
    # the group of p: p itself and its active neighbours
    group = (nb & act_i) | jnp.eye(D, dtype=bool)
    big = jnp.asarray(jnp.inf, t.dtype)
    t_max = jnp.max(jnp.where(group, ti, -big), axis=-1)
    t_min = jnp.min(jnp.where(group, ti, big), axis=-1)
    n = jnp.sum(group, axis=-1).astype(t.dtype)
    s = jnp.sum(jnp.where(group, t_max[..., None] - ti, 0.0), axis=-1)
    safe = jnp.where(active, t_max, 1.0)
    sui = GAMMA * (tp[..., 0] - t_min) / (safe**2 * n) * s
    sui = jnp.where(active, sui, jnp.nan)
    ui = jnp.where(active, delta + sui, jnp.nan)
    return ui, sui, delta


def neighbours_within(xy_m: ArrayLike, radius_m: float) -> np.ndarray:
    """Boolean ``(D, D)`` adjacency of drawpoints closer than ``radius_m`` in plan
    (no self-neighbours)."""
    xy = np.asarray(xy_m, float)
    if xy.ndim != 2 or xy.shape[1] != 2:
        raise ValueError(f"xy_m: expected (D, 2) plan coordinates, got {xy.shape}")
    if not radius_m > 0:
        raise ValueError(f"radius_m: expected > 0 m, got {radius_m!r}")
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    return (d <= radius_m) & ~np.eye(len(xy), dtype=bool)


def default_neighbour_radius(xy_m: ArrayLike) -> float:
    """1.65 x the median distance to the nearest drawpoint: on a regular layout
    with spacings s_x <= s_y <= 1.3 s_x this takes the eight surrounding
    drawpoints (diagonals included) and not the next ring. Our choice; the thesis
    does not define the neighbourhood of Eq. 2.8."""
    xy = np.asarray(xy_m, float)
    if len(xy) < 2:
        return 1.0
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    np.fill_diagonal(d, np.inf)
    return 1.65 * float(np.median(d.min(axis=1)))


@dataclasses.dataclass(frozen=True)
class UniformityDERow:
    """One mine sector of thesis Table 1 (UI vs dilution entry, Susaeta)."""

    mine: str
    sector: str
    pct_tonnes_isolation: float
    pct_tonnes_uniform_semi: float
    dilution_entry_pct: float


_TABLE = "uniformity_dilution_entry.csv"
_COLUMNS = [
    Column("mine", "str"),
    Column("sector", "str"),
    Column("pct_tonnes_isolation", nonnegative=True),
    Column("pct_tonnes_uniform_semi", nonnegative=True),
    Column("dilution_entry_pct", positive=True),
]


def _table_path() -> Path:
    return Path(str(resources.files("jaxcave.data").joinpath(_TABLE)))


def load_uniformity_table(path=None) -> list[UniformityDERow]:
    """Thesis Table 1 (bundled as ``jaxcave/data/uniformity_dilution_entry.csv``
    with its provenance lines), or a table of the same columns at ``path``."""
    return read_table(path or _table_path(), _COLUMNS, UniformityDERow)


def uniformity_table_provenance() -> list[str]:
    """The provenance comment lines of the bundled Table 1."""
    return read_comments(_table_path())


def table1_fit() -> tuple[float, float]:
    """Least-squares line ``DE = a + b * pct_isolation`` through the four sectors
    of thesis Table 1: ``(a, b)`` in % and %/%. The thesis gives the table, not
    an equation: the line is our fit of its four rows (``a = 73.74``,
    ``b = -0.5623``)."""
    rows = load_uniformity_table()
    x = np.asarray([r.pct_tonnes_isolation for r in rows])
    y = np.asarray([r.dilution_entry_pct for r in rows])
    b = float(np.sum((x - x.mean()) * (y - y.mean())) / np.sum((x - x.mean()) ** 2))
    return float(y.mean() - b * x.mean()), b


def dilution_entry_from_isolation(pct_isolation: ArrayLike) -> Array:
    """Dilution entry predicted from the share of tonnes drawn in isolation, by
    the least-squares line through thesis Table 1 (:func:`table1_fit`).

    Args:
        pct_isolation: % of the tonnes drawn under isolated draw, within Table 1's
            range [19, 57] % (the line is not extrapolated).

    Returns:
        DE, % of the draw column.
    """
    rows = load_uniformity_table()
    lo = min(r.pct_tonnes_isolation for r in rows)
    hi = max(r.pct_tonnes_isolation for r in rows)
    x = jnp.asarray(
        check(
            pct_isolation,
            lambda v: ~((v >= lo) & (v <= hi)),
            "pct_isolation",
            f"in [{lo:g}, {hi:g}] % (the range of thesis Table 1)",
        )
    )
    a, b = table1_fit()
    return a + b * x


def isolated_tonnage_pct(tonnes: ArrayLike, ui: ArrayLike, isolated_ui: float):
    """% of the tonnes drawn while the drawpoint's UI was >= ``isolated_ui``.

    The thesis does not give the UI value that separates isolated from uniform
    and semi-uniform draw (Table 1's classification); the caller states it.

    Args:
        tonnes: tonnes ``(..., P, D)``.
        ui: UI of the same shape (NaN where nothing was drawn).
        isolated_ui: the UI from which draw counts as isolated (> 0).

    Returns:
        The % over the last two axes (NaN if nothing was drawn).
    """
    if not isolated_ui > 0:
        raise ValueError(f"isolated_ui: expected a UI > 0, got {isolated_ui!r}")
    t = jnp.asarray(tonnes)
    iso = jnp.where(jnp.nan_to_num(jnp.asarray(ui), nan=-1.0) >= isolated_ui, t, 0.0)
    tot = jnp.sum(t, axis=(-2, -1))
    return jnp.where(
        tot > 0,
        100.0 * jnp.sum(iso, axis=(-2, -1)) / jnp.where(tot > 0, tot, 1.0),
        jnp.nan,
    )
