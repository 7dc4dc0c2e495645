"""Checks at the boundary of a draw period (eager on concrete values,
``equinox.error_if`` under ``jit``; see :mod:`jaxcave._validate` for the switch).

Kept out of the sweep loop: they run once per period, on the period's inputs and
on the extraction log after it.
"""

from __future__ import annotations

import equinox as eqx
import numpy as np

from .._validate import check, is_traced, jit_checks_enabled

__all__ = ["check_period_inputs", "check_log"]


def check_period_inputs(state, tonnes, params):
    """Validate one period's inputs: ``tonnes`` finite and >= 0 with shape (D,),
    ``params.n``/``params.m`` finite and >= 0, and a state whose extraction log
    has not overflowed. Returns ``(state, tonnes, params)`` (use them: under jit
    the checks ride on the returned values)."""
    geo = state.geometry
    D = geo.n_drawpoints
    if np.shape(tonnes) != (D,):
        raise ValueError(
            f"tonnes: expected one value per drawpoint, shape ({D},), got "
            f"{np.shape(tonnes)}"
        )
    tonnes = check(
        tonnes, lambda v: ~((v >= 0) & (v < float("inf"))), "tonnes",
        "finite tonnes >= 0 per drawpoint",
    )  # fmt: skip
    n = check(params.n, lambda v: ~((v >= 0) & (v < float("inf"))), "FlowParams.n",
              "a finite value >= 0")  # fmt: skip
    m = check(params.m, lambda v: ~((v >= 0) & (v < float("inf"))), "FlowParams.m",
              "a finite value >= 0")  # fmt: skip
    if n is not params.n or m is not params.m:
        params = eqx.tree_at(lambda p: (p.n, p.m), params, (n, m))
    return check_log(state), tonnes, params


def check_log(state):
    """Raise when more cells were extracted than the log holds (the log would
    have lost them); returns ``state``."""
    L = state.geometry.log_capacity
    msg = (
        f"log_capacity {L}: the run extracted more cells than the extraction log "
        "holds; build the state with init_state(..., log_capacity=...) of at least "
        "jaxcave.flow.log_capacity_for(block_model, schedule)"
    )
    if is_traced(state.log_count):
        if not jit_checks_enabled():
            return state
        # ride on the scalar count, not the whole state (no copies of the grid)
        n = eqx.error_if(state.log_count, state.log_count > L, msg)
        return eqx.tree_at(lambda s: s.log_count, state, n)
    n = int(np.max(np.asarray(state.log_count)))
    if n > L:
        raise ValueError(f"{msg} ({n} cells extracted)")
    return state
