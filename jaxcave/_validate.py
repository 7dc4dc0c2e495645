"""Input checks shared by the constructors and closed forms.

Concrete values (Python numbers, NumPy arrays, concrete JAX arrays) are checked
eagerly and raise ``ValueError`` naming the field, the value and what was
expected. Traced values (inside ``jit``/``vmap``/``grad``) cannot be inspected,
so the same check becomes an ``equinox.error_if`` on the returned value (use the
returned value, or the check is dropped).

The checks inside ``jit`` cost a little (one reduction and a branch per checked
value). They are on by default; :func:`set_jit_checks` (``jaxcave.set_jit_checks``;
or the environment variable ``JAXCAVE_JIT_CHECKS=0`` at import) turns them off for
speed, for functions traced afterwards (already compiled functions keep what they
were traced with). Eager checks of concrete values always run.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import Callable

import equinox as eqx
import jax
import numpy as np

_JIT_CHECKS = os.environ.get("JAXCAVE_JIT_CHECKS", "1") not in ("0", "false", "no")


def set_jit_checks(enabled: bool) -> bool:
    """Switch the ``equinox.error_if`` checks of traced values on or off (for
    functions traced from now on); returns the previous setting."""
    global _JIT_CHECKS
    old, _JIT_CHECKS = _JIT_CHECKS, bool(enabled)
    return old


def jit_checks_enabled() -> bool:
    """Whether traced values are checked (:func:`set_jit_checks`)."""
    return _JIT_CHECKS


@contextlib.contextmanager
def jit_checks(enabled: bool):
    """Context manager form of :func:`set_jit_checks`."""
    old = set_jit_checks(enabled)
    try:
        yield
    finally:
        set_jit_checks(old)


def is_traced(x) -> bool:
    """True when ``x`` is a JAX tracer (inside a transformation)."""
    return isinstance(x, jax.core.Tracer)


def is_concrete(x) -> bool:
    """True when ``x`` can be inspected now (not a tracer)."""
    return not is_traced(x)


def check(x, bad: Callable, name: str, expected: str):
    """Return ``x`` after checking that no element satisfies ``bad``.

    Args:
        x: the value (scalar or array).
        bad: elementwise predicate, written with operators that work on both
            NumPy and JAX arrays (e.g. ``lambda v: ~(v > 0)``, which is also
            true for NaN).
        name: the field name used in the message.
        expected: what was expected, e.g. ``"> 0"``.
    """
    if is_traced(x):
        if not _JIT_CHECKS:
            return x
        return eqx.error_if(x, bad(x), f"{name}: expected {expected}")
    arr = np.asarray(x)
    flags = np.asarray(bad(arr))
    if np.any(flags):
        offending = arr[flags] if arr.ndim else arr
        shown = np.array2string(np.ravel(offending)[:5], precision=6)
        raise ValueError(f"{name}: expected {expected}, got {shown}")
    return x


def check_positive(x, name: str):
    """``x > 0`` everywhere (NaN fails)."""
    return check(x, lambda v: ~((v > 0) & (v < float("inf"))), name,
                 "a finite value > 0")  # fmt: skip


def check_nonnegative(x, name: str):
    """``x >= 0`` everywhere (NaN fails)."""
    return check(x, lambda v: ~((v >= 0) & (v < float("inf"))), name,
                 "a finite value >= 0")  # fmt: skip


def check_open_interval(x, lo: float, hi: float, name: str, unit: str = ""):
    """``lo < x < hi`` everywhere (NaN fails)."""
    return check(x, lambda v: ~((v > lo) & (v < hi)), name, f"in ({lo}, {hi}){unit}")


def check_closed_interval(x, lo: float, hi: float, name: str, unit: str = ""):
    """``lo <= x <= hi`` everywhere (NaN fails)."""
    return check(x, lambda v: ~((v >= lo) & (v <= hi)), name, f"in [{lo}, {hi}]{unit}")


def check_finite(x, name: str):
    """No NaN or infinity."""
    return check(x, lambda v: ~((v == v) & (abs(v) < float("inf"))), name, "finite")
