"""What every figure of every command shares, so that a mine team reads them alike.

- :func:`coordinate_ticks`: mine coordinates in full whole metres (``15010``, not
  ``1.501e4`` or an offset ``+1.5e4``), at most four ticks an axis, so that the
  five-digit labels of a narrow panel never run into each other.
- :func:`period_ticks`: periods at whole-number ticks (never 2.5), labelled as the
  schedule labels them, thinned to at most 12 labels.
- :func:`drawpoint_styles`: drawpoints told apart: up to :data:`MAX_COLOURED`
  each with its own colour (no colour repeats); more than that, a few
  highlighted (the highest, the median and the lowest of a chosen quantity, each
  in its own colour, named in the legend and at the line's end) and the others
  thin grey under one legend entry.
- :func:`legend_outside`: the legend to the right of the axes, off the data.

matplotlib is imported inside the functions: only figure-making code pays for it.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

__all__ = [
    "MAX_COLOURED",
    "coordinate_ticks",
    "drawpoint_styles",
    "legend_outside",
    "period_ticks",
]

# distinct colours (tab10 without its grey, which marks "the other drawpoints")
_COLOURS = ("C0", "C1", "C2", "C3", "C4", "C5", "C6", "C8", "C9")
MAX_COLOURED = len(_COLOURS)
_HIGHLIGHT = ("C3", "C0", "C2", "C1", "C4")  # highest, median, lowest, ...


def coordinate_ticks(ax, x: bool = True, y: bool = True, n: int = 4) -> None:
    """At most ``n`` ticks at whole metres, written in full (no offset, no
    scientific notation)."""
    from matplotlib.ticker import FuncFormatter, MaxNLocator

    axes = ([ax.xaxis] if x else []) + ([ax.yaxis] if y else [])
    for axis in axes:
        axis.set_major_locator(MaxNLocator(n, integer=True, steps=[1, 2, 2.5, 5, 10]))
        axis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:.0f}"))


def period_ticks(ax, positions: Sequence[float], labels: Sequence, axis="x") -> None:
    """Ticks at the periods' ``positions`` with their ``labels``: every period
    up to 12, else every 2nd, 5th, 10th, ... from the first (at most 12)."""
    positions = list(positions)
    labels = [str(v) for v in labels]
    n = len(positions)
    step = next(s for s in (1, 2, 5, 10, 20, 50, 100, 10**9) if n <= 12 * s)
    keep = list(range(0, n, step))
    pos = [positions[i] for i in keep]
    lab = [labels[i] for i in keep]
    if axis == "x":
        ax.set_xticks(pos, lab)
    else:
        ax.set_yticks(pos, lab)
    from matplotlib.ticker import NullLocator

    (ax.xaxis if axis == "x" else ax.yaxis).set_minor_locator(NullLocator())


def drawpoint_styles(names: Sequence[str], score=None, highlight: int = 3) -> list:
    """Line styles per drawpoint: ``{"color", "lw", "alpha", "zorder", "label",
    "highlighted"}``.

    Args:
        names: the drawpoints' names.
        score: ``(D,)`` a quantity that ranks them (e.g. the final dilution); with
            more than :data:`MAX_COLOURED` drawpoints, those with the highest,
            the median and the lowest score are highlighted (NaN: never). None:
            the first, middle and last in file order.
        highlight: how many to highlight (3: highest, median, lowest).
    """
    D = len(names)
    if D <= MAX_COLOURED:
        return [
            {"color": _COLOURS[d], "lw": 1.5, "alpha": 1.0, "zorder": 3,
             "label": str(names[d]), "highlighted": True}
            for d in range(D)
        ]  # fmt: skip
    s = np.arange(D, dtype=float) if score is None else np.asarray(score, float)
    ok = np.nonzero(np.isfinite(s))[0]
    order = ok[np.argsort(s[ok], kind="stable")]
    picks: list[int] = []
    if order.size:
        cand = [order[-1], order[order.size // 2], order[0]]
        cand += list(order[np.linspace(0, order.size - 1, highlight).astype(int)])
        for c in cand:
            if int(c) not in picks and len(picks) < highlight:
                picks.append(int(c))
    out = []
    first_grey = True
    for d in range(D):
        if d in picks:
            role = ("highest", "median", "lowest")[picks.index(d)] if (
                highlight == 3 and score is not None) else None  # fmt: skip
            label = str(names[d]) + (f" ({role})" if role else "")
            out.append({"color": _HIGHLIGHT[picks.index(d) % len(_HIGHLIGHT)],
                        "lw": 1.8, "alpha": 1.0, "zorder": 3, "label": label,
                        "highlighted": True})  # fmt: skip
        else:
            label = f"other drawpoints ({D - len(picks)})" if first_grey else None
            first_grey = False
            out.append({"color": "0.65", "lw": 0.7, "alpha": 0.8, "zorder": 1,
                        "label": label, "highlighted": False})  # fmt: skip
    return out


def legend_outside(ax, fontsize: float = 8, **kw):
    """The legend to the right of the axes (off the data); None if nothing is
    labelled."""
    h, lab = ax.get_legend_handles_labels()
    if not h:
        return None
    # the grey "other drawpoints" entry after the named ones
    order = sorted(range(len(lab)), key=lambda i: lab[i].startswith("other "))
    h, lab = [h[i] for i in order], [lab[i] for i in order]
    return ax.legend(
        h, lab, fontsize=fontsize, loc="upper left", bbox_to_anchor=(1.02, 1.0),
        borderaxespad=0.0, **kw,
    )  # fmt: skip
