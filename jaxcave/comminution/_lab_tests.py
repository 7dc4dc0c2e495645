"""Confined-flow lab tests from a CSV, and the Paper 1 calibration of both BCCMs.

A user's sieve results (one feed and several tests at constant vertical pressure,
per rock type) become :class:`BCCMTestData`; :func:`compare_bccm_models` fits the
normalized (Eq. 5) and non-normalized (Eqs. 6-7) models by least squares (Eq. 8)
and compares them with the F test (Eq. 9), as Paper 1 Tables 3-4 do. The file
format is in ``docs/formats.md``; every malformed input raises
:class:`jaxcave.io.InputError` naming the file, line, column and value.
"""

from __future__ import annotations

import dataclasses
import warnings
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ..calibration import ConvergenceWarning
from ._breakage import NonNormalizedBreakage, max_delta
from ._fit import (
    BCCMFit,
    BCCMTestData,
    FTest,
    bccm_residuals,
    f_test,
    fit_bccm,
    mse_percent2,
)
from ._model import BCCM
from ._psd import passing_to_fractions

__all__ = [
    "BCCMLabTests",
    "read_bccm_tests_csv",
    "BCCMComparison",
    "compare_bccm_models",
    "write_bccm_comparison",
]

_ROLES = {
    "rock": ("rock", "rock_type", "rocktype", "material"),
    "test": ("test", "sample", "test_id", "test_name"),
    "pressure": ("pressure_mpa", "sigma_v_mpa", "vertical_pressure_mpa", "pressure"),
    "tau": ("tau_day", "residence_time_day", "tau_d"),
    "size": ("size_mm", "sieve_mm", "sieve_size_mm", "size"),
    "passing": (
        "passing_pct",
        "pct_passing",
        "passing_percent",
        "cum_passing_pct",
        "passing",
    ),
}
#: label of the feed rows in the test column (case-insensitive)
FEED = "feed"
#: passing (%) may rise by this much towards finer sieves (rounding in lab sheets)
_PASSING_TOL = 1e-6


@dataclasses.dataclass(frozen=True, eq=False)
class BCCMLabTests:
    """One rock type's confined-flow tests as read from a file.

    Attributes:
        data: the :class:`BCCMTestData` a fit takes (retained fractions).
        test_names: the tests' labels, in file order (rows of ``data.measured``).
        feed_passing_pct: ``(n,)`` feed % passing at ``data.sizes``, as read.
        passing_pct: ``(tests, n)`` measured % passing, as read.
    """

    data: BCCMTestData
    test_names: tuple[str, ...]
    feed_passing_pct: np.ndarray
    passing_pct: np.ndarray


def read_bccm_tests_csv(
    path: str | Path, *, tau_day: float | None = None
) -> dict[str, BCCMLabTests]:
    """Read confined-flow test results: cumulative % passing per sieve and test.

    Columns (case-insensitive; aliases in ``docs/formats.md``): ``test`` (``feed``
    for the feed PSD, any other label for a test), ``pressure_MPa`` (vertical
    pressure of the test, > 0; ignored on feed rows), ``size_mm`` (sieve size),
    ``passing_pct`` (cumulative % passing that sieve), optional ``rock`` (several
    rock types in one file) and ``tau_day`` (residence time of the tests, days).

    Args:
        path: the CSV file.
        tau_day: residence time of every test (days); overrides the file's column.

    Returns:
        rock type -> :class:`BCCMLabTests` (one rock ``"rock"`` without a rock
        column), sieves in decreasing size, tests in file order. The mass above
        the top sieve (100 % minus its passing) is lumped into the top class, as
        :func:`passing_to_fractions` does. Raises
        :class:`jaxcave.io.InputError` for missing columns, non-numbers, a rock
        without a feed or tests, tests whose sieves differ from the feed's,
        passing outside 0-100 % or rising towards finer sieves, a pressure that
        changes within a test or is not > 0, and a missing or non-unique
        residence time.
    """
    from ..io._table import (
        InputError,
        find_columns,
        parse_number,
        parse_numbers,
        read_csv,
    )

    table = read_csv(path, what="BCCM lab tests")
    if not table.rows:
        raise InputError(table.path, "the file has no data rows")
    cols = find_columns(table, _ROLES, required=("test", "size", "passing"))
    tests = table.cells(cols["test"])
    rocks = table.cells(cols["rock"]) if "rock" in cols else ["rock"] * len(tests)
    size = parse_numbers(table, cols["size"])
    passing = parse_numbers(table, cols["passing"])
    is_feed = np.array([t.lower() == FEED for t in tests])
    for row in np.flatnonzero(~(size > 0)):
        raise table.error(int(row), cols["size"], "expected a sieve size > 0 mm")
    for row in np.flatnonzero((passing < 0) | (passing > 100)):
        raise table.error(
            int(row), cols["passing"], "expected a % passing between 0 and 100"
        )
    if (~is_feed).any() and "pressure" not in cols:
        raise InputError(
            table.path,
            "no pressure column (pressure_MPa) for the tests; the header is "
            f"{', '.join(table.header)}",
        )
    pressure = np.full(len(tests), np.nan)
    if "pressure" in cols:
        cells = table.cells(cols["pressure"])
        for row in np.flatnonzero(~is_feed):
            pressure[row] = parse_number(table, int(row), cols["pressure"], cells[row])
            if not pressure[row] > 0:
                raise table.error(
                    int(row),
                    cols["pressure"],
                    "expected a test pressure > 0 MPa",
                    cells[row],
                )
    tau_col = None
    if tau_day is None and "tau" in cols:
        tau_col = parse_numbers(table, cols["tau"])

    out: dict[str, BCCMLabTests] = {}
    for rock in dict.fromkeys(rocks):
        rows = [r for r in range(len(tests)) if rocks[r] == rock]
        by_test: dict[str, list[int]] = {}
        for r in rows:
            by_test.setdefault(tests[r], []).append(r)
        feeds = [t for t in by_test if t.lower() == FEED]
        label = "" if "rock" not in cols else f"rock {rock!r}: "
        if len(feeds) != 1:
            raise InputError(
                table.path,
                f"{label}expected one feed (test {FEED!r}), found "
                f"{len(feeds)}" + (f" ({', '.join(feeds)})" if feeds else ""),
                column=table.header[cols["test"]],
            )
        names = [t for t in by_test if t.lower() != FEED]
        if not names:
            raise InputError(
                table.path,
                f"{label}no tests besides the feed",
                column=table.header[cols["test"]],
            )
        sieves = _sieves(table, cols, size, by_test[feeds[0]], feeds[0])
        feed = _passing(table, cols, size, passing, by_test[feeds[0]], sieves)
        measured, p_test = [], []
        for t in names:
            rs = by_test[t]
            got = _sieves(table, cols, size, rs, t)
            if not np.array_equal(got, sieves):
                raise table.error(
                    rs[0],
                    cols["size"],
                    f"test {t!r} has sieves {_mm(got)} mm; the feed has {_mm(sieves)}",
                )
            ps = pressure[rs]
            if np.any(ps != ps[0]):
                bad = rs[int(np.flatnonzero(ps != ps[0])[0])]
                raise table.error(
                    bad,
                    cols["pressure"],
                    f"test {t!r} changes pressure (first {ps[0]:g} MPa); one "
                    "test is one pressure",
                    table.cells(cols["pressure"])[bad],
                )
            p_test.append(ps[0])
            measured.append(_passing(table, cols, size, passing, rs, sieves))
        tau = _tau(table, cols, tau_col, tau_day, rows, label)
        sizes = jnp.asarray(sieves)
        data = BCCMTestData(
            sizes,
            passing_to_fractions(jnp.asarray(feed) / 100.0),
            jnp.asarray(p_test),
            jnp.stack([passing_to_fractions(jnp.asarray(m) / 100.0) for m in measured]),
            jnp.asarray(tau),
        )
        out[rock] = BCCMLabTests(data, tuple(names), feed, np.stack(measured))
    return out


def _mm(x) -> str:
    return "[" + ", ".join(f"{v:g}" for v in x) + "]"


def _sieves(table, cols, size, rows, test) -> np.ndarray:
    s = size[rows]
    u, counts = np.unique(s, return_counts=True)
    if np.any(counts > 1):
        dup = u[np.argmax(counts > 1)]
        row = rows[int(np.flatnonzero(s == dup)[1])]
        raise table.error(
            row, cols["size"], f"sieve listed twice in test {test!r}", f"{dup:g}"
        )
    if len(s) < 3:
        raise table.error(
            rows[0], cols["size"], f"test {test!r} has {len(s)} sieves; expected >= 3"
        )
    return np.sort(s)[::-1]


def _passing(table, cols, size, passing, rows, sieves) -> np.ndarray:
    rows = np.asarray(rows)
    order = rows[np.argsort(-size[rows], kind="stable")]
    p = passing[order]
    for a in np.flatnonzero(np.diff(p) > _PASSING_TOL):
        row = int(order[a + 1])
        raise table.error(
            row,
            cols["passing"],
            f"% passing rises towards the finer sieve ({p[a]:g} % at "
            f"{sieves[a]:g} mm); expected cumulative passing",
        )
    return p


def _tau(table, cols, tau_col, tau_day, rows, label) -> float:
    from ..io._table import InputError

    if tau_day is not None:
        if not (np.isfinite(tau_day) and tau_day > 0):
            raise ValueError(f"tau_day: expected a time > 0 days, got {tau_day!r}")
        return float(tau_day)
    if tau_col is None:
        raise InputError(
            table.path,
            f"{label}no residence time: add a tau_day column or give tau_day "
            "(--tau-day on the command line)",
        )
    t = tau_col[rows]
    for r, v in zip(rows, t, strict=True):
        if not v > 0:
            raise table.error(r, cols["tau"], "expected a residence time > 0 days")
        if v != t[0]:
            raise table.error(
                r,
                cols["tau"],
                f"{label}the tests of one rock share one residence time (first "
                f"{t[0]:g} days)",
            )
    return float(t[0])


@dataclasses.dataclass(frozen=True)
class BCCMComparison:
    """Both BCCMs fitted to one rock's tests, and the F test between them.

    Attributes:
        normalized: the normalized fit (6 parameters, ``delta = 0``).
        non_normalized: the non-normalized fit (7 parameters), started from the
            normalized optimum.
        ftest: Paper 1 Eq. 9 on the two MSEs (``k = 1`` restriction).
        start_gap: MSE of the non-normalized start minus the normalized MSE
            (%^2; about 0 by construction, printed so the nesting can be seen).
        creep: what the normalized continuation stage still gained (%^2); had
            delta been freed before it, this would have been credited to delta.
    """

    normalized: BCCMFit
    non_normalized: BCCMFit
    ftest: FTest
    start_gap: float
    creep: float


def compare_bccm_models(
    data: BCCMTestData,
    start: BCCM,
    *,
    steps: tuple[int, int] = (100, 100),
    start_t: float = 1e-3,
) -> BCCMComparison:
    """Fit the normalized and the non-normalized BCCM and F-test the difference.

    The normalized model is fitted from ``start`` and then continued (so its six
    parameters have converged before delta is freed, and their late gains are not
    credited to delta); the non-normalized fit starts at that optimum with
    ``delta = start_t * max_delta(alpha1)``, a tiny interior value (``delta = 0``
    is the normalized model). Levenberg-Marquardt only accepts decreasing steps,
    so the non-normalized MSE cannot exceed its start: an increase is reported as
    a ``RuntimeError``, never clamped.

    Args:
        data: one rock's tests.
        start: starting model (a normalized or non-normalized BCCM; its
            selection and alpha parameters are used).
        steps: LM steps of each normalized stage and of the non-normalized fit.
        start_t: the non-normalized start's delta as a fraction of its maximum.

    Returns:
        A :class:`BCCMComparison`. :func:`fit_bccm`'s tolerances are strict, so a
        fit usually stops at its step budget: ``.fit.converged`` of each fit says
        whether it met them (no :class:`~jaxcave.calibration.ConvergenceWarning`
        is raised here; the flags carry the information).
    """
    n0, n1 = steps
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", ConvergenceWarning)
        f00 = fit_bccm(data, start, max_steps=n0)
        f0 = fit_bccm(data, f00.model, max_steps=n0)
        b = f0.model.breakage
        delta = start_t * max_delta(b.alpha1, data.sizes)
        start1 = BCCM(
            f0.model.selection,
            NonNormalizedBreakage(b.alpha1, b.alpha2, b.alpha3, delta),
        )
        mse_start = float(mse_percent2(bccm_residuals(start1, data)))
        f1 = fit_bccm(data, start1, normalized=False, max_steps=n1)
    if not f1.mse_percent2 <= mse_start:
        raise RuntimeError(
            f"non-normalized fit ended above its start: {f1.mse_percent2} > "
            f"{mse_start} %^2 (normalized {f0.mse_percent2})"
        )
    ft = f_test(f0.mse_percent2, f1.mse_percent2, data.n_data, 7)
    return BCCMComparison(
        f0, f1, ft, mse_start - f0.mse_percent2, f00.mse_percent2 - f0.mse_percent2
    )


_PARAMS = ("S1E", "Z1", "Z2", "alpha1", "alpha2", "alpha3", "delta")


def _parameters(model: BCCM) -> dict[str, float]:
    s, b = model.selection, model.breakage
    return {
        "S1E": float(s.S1E),
        "Z1": float(s.Z1),
        "Z2": float(s.Z2),
        "alpha1": float(b.alpha1),
        "alpha2": float(b.alpha2),
        "alpha3": float(b.alpha3),
        "delta": float(getattr(b, "delta", 0.0)),
    }


def write_bccm_comparison(
    tests: dict[str, BCCMLabTests],
    results: dict[str, BCCMComparison],
    out: str | Path,
) -> list[Path]:
    """Write ``bccm_calibration.csv`` (parameters, MSE, F test per rock and model)
    and ``bccm_calibration_psd.csv`` (measured and fitted % passing per rock,
    test and sieve) into ``out``.

    Args:
        tests: rock -> tests (:func:`read_bccm_tests_csv`).
        results: rock -> :func:`compare_bccm_models` result.
        out: the output folder (created).

    Returns:
        The two paths.
    """
    from ..io import write_csv
    from ._fit import bccm_predictions
    from ._psd import fractions_to_passing

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, list] = {
        k: []
        for k in ("rock", "model", "tau_day", *_PARAMS, "mse_pct2", "n_data",
                  "n_params", "lm_steps", "converged", "F", "F_critical_0.95",
                  "p_value")
    }  # fmt: skip
    psd: dict[str, list] = {
        k: []
        for k in ("rock", "test", "pressure_MPa", "size_mm", "measured_passing_pct",
                  "normalized_passing_pct", "non_normalized_passing_pct")
    }  # fmt: skip
    for rock, res in results.items():
        d = tests[rock].data
        for name, fit in (("normalized", res.normalized),
                          ("non_normalized", res.non_normalized)):  # fmt: skip
            rows["rock"].append(rock)
            rows["model"].append(name)
            rows["tau_day"].append(float(d.tau_day))
            for k, v in _parameters(fit.model).items():
                rows[k].append(v)
            rows["mse_pct2"].append(fit.mse_percent2)
            rows["n_data"].append(fit.n_data)
            rows["n_params"].append(fit.n_params)
            rows["lm_steps"].append(fit.fit.n_steps)
            rows["converged"].append(fit.fit.converged)
            nn = name == "non_normalized"
            rows["F"].append(res.ftest.f_value if nn else float("nan"))
            rows["F_critical_0.95"].append(res.ftest.f_critical if nn else float("nan"))
            rows["p_value"].append(res.ftest.p_value if nn else float("nan"))
        fitted = {
            name: 100.0
            * np.asarray(
                [fractions_to_passing(f) for f in bccm_predictions(fit.model, d)]
            )
            for name, fit in (("normalized", res.normalized),
                              ("non_normalized", res.non_normalized))
        }  # fmt: skip
        sizes = np.asarray(d.sizes)
        for t in range(d.measured.shape[0]):
            for i, x in enumerate(sizes):
                psd["rock"].append(rock)
                psd["test"].append(tests[rock].test_names[t])
                psd["pressure_MPa"].append(float(d.pressures_MPa[t]))
                psd["size_mm"].append(float(x))
                psd["measured_passing_pct"].append(float(tests[rock].passing_pct[t, i]))
                psd["normalized_passing_pct"].append(float(fitted["normalized"][t, i]))
                psd["non_normalized_passing_pct"].append(
                    float(fitted["non_normalized"][t, i])
                )
    return [
        write_csv(out / "bccm_calibration.csv", rows),
        write_csv(out / "bccm_calibration_psd.csv", psd),
    ]
