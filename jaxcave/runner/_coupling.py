"""The coupled models of a ``[coupling]`` table, built once the block model is read.

:func:`build_coupling` turns the parsed table (:class:`CouplingSpec`) into
:class:`jaxcave.coupled.StressCoupling` and
:class:`jaxcave.coupled.TravelDistanceFragmentation` (with a
:class:`jaxcave.coupled.BCCMReport`), reading UCS and initial PSDs from block-model
columns where the table names them. Format and units: ``docs/cli.md``.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from ._columns import column as _column
from ._coupling_spec import UCS_ATTRIBUTE, coupling_parameters
from ._errors import ScenarioError

__all__ = ["build_coupling"]


def _material_value(spec_path, table, scenario, ids, m, label, v, field):
    """A PSD number, or the (uniform) value of a column over material ``m``."""
    if v is None or isinstance(v, float):
        return v
    col = _column(table, v, scenario, field)
    vals = np.asarray(table.attributes[col], float)[ids == m]
    if col in table.codes or not np.all(np.isfinite(vals)) or np.any(vals <= 0):
        raise ScenarioError(
            spec_path, f"column {col!r} must hold sizes > 0 for material {label!r}",
            field=field, value=v)  # fmt: skip
    lo, hi = float(vals.min()), float(vals.max())
    if hi - lo > 1e-9 * hi:
        raise ScenarioError(
            spec_path,
            f"column {col!r} varies from {lo:g} to {hi:g} within material {label!r}; "
            "the BCCM report takes one initial PSD per material",
            field=field,
            value=v,
        )
    return lo


def build_coupling(scenario, table, material_ids, labels, dtype):
    """The coupled models of a scenario.

    Args:
        scenario: the :class:`Scenario` (with ``coupled`` set).
        table: the block model as read.
        material_ids: material id per block, ``(nx, ny, nz)``.
        labels: material label per id.
        dtype: float dtype of the models.

    Returns:
        ``(stress, fragmentation, ucs_attribute, ucs_values, parameters)``: the
        :class:`StressCoupling` or None, the :class:`TravelDistanceFragmentation`
        or None, the block-model attribute name of UCS and its values in MPa
        (``(nx, ny, nz)``, None when no fragmentation), and the JSON-ready
        parameters.
    """
    # the coupled models are loaded only for coupled runs (about 2 s of imports)
    from .. import comminution as cm
    from ..coupled import (
        BCCMReport,
        StressCoupling,
        TravelDistanceFragmentation,
        psd_from_percentiles,
        sieve_series,
    )
    from ..stress import PiecewiseLinear

    spec = scenario.coupled
    stress = None
    if spec.stress is not None:
        s = spec.stress
        stress = StressCoupling(
            jnp.asarray(s.E, dtype),
            jnp.asarray(s.mu_s, dtype),
            jnp.asarray(s.sigma_s, dtype),
            jnp.asarray(s.R, dtype),
            PiecewiseLinear(
                jnp.asarray(s.E_min_height_m, dtype), jnp.asarray(s.E_min, dtype)
            ),
            window=s.window,
            interval=s.interval,
        )
    if spec.fragmentation is None:
        return stress, None, None, None, coupling_parameters(spec)
    f = spec.fragmentation
    pf = "coupling.fragmentation"
    if isinstance(f.ucs, str):
        ucs_name = _column(table, f.ucs, scenario, f"{pf}.ucs")
        if ucs_name in table.codes:
            raise ScenarioError(scenario.path, "the UCS column holds text, expected "
                                "MPa", field=f"{pf}.ucs", value=f.ucs)  # fmt: skip
        ucs = np.asarray(table.attributes[ucs_name], float)
        bad = ~(ucs > 0)
        if np.any(bad):
            raise ScenarioError(
                table.path, "UCS must be > 0 MPa in every block", field=ucs_name,
                value=float(ucs[bad][0]))  # fmt: skip
    else:
        ucs_name, ucs = UCS_ATTRIBUTE, np.full(table.shape, f.ucs)
    present = [m for m in range(len(labels)) if np.any(material_ids == m)]
    missing = [labels[m] for m in present if labels[m] not in f.psd]
    if missing:
        raise ScenarioError(
            scenario.path,
            f"no initial PSD for material(s) {', '.join(missing)}; expected a "
            f"[{pf}.psd.NAME] table for each of "
            f"{', '.join(labels[m] for m in present)}",
            field=f"{pf}.psd",
        )
    extra = [k for k in f.psd if k not in labels]
    if extra:
        raise ScenarioError(
            scenario.path, f"not a material (materials: {', '.join(labels)})",
            field=f"{pf}.psd.{extra[0]}", value=extra[0])  # fmt: skip
    values = {}
    for m in present:
        lab = labels[m]
        p = f.psd[lab]
        fld = f"{pf}.psd.{lab}"
        args = [
            _material_value(
                scenario.path, table, scenario, material_ids, m, lab, v, f"{fld}.{k}"
            )  # fmt: skip
            for k, v in (("d10", p.d10), ("d50", p.d50), ("cu", p.cu))
        ]
        d10, d50, cu = args
        if not d10 < d50:
            raise ScenarioError(scenario.path, f"expected d10 < d50 = {d50:g} m",
                                field=f"{fld}.d10", value=d10)  # fmt: skip
        if cu is not None and not cu * d10 > d50:
            raise ScenarioError(
                scenario.path, f"gives d60 = Cu d10 <= d50 = {d50:g} m; expected "
                "Cu > d50/d10", field=f"{fld}.cu", value=cu)  # fmt: skip
        values[lab] = {"d10_m": d10, "d50_m": d50, "cu": cu}
    # one sieve series for every material: top at 4 x the coarsest d50 (in mm)
    top_mm = 4000.0 * max(v["d50_m"] for v in values.values())
    sizes = jnp.asarray(sieve_series(top_mm, f.sieves), dtype)
    feeds = {}
    for lab, v in values.items():
        try:
            feeds[lab] = psd_from_percentiles(sizes, v["d10_m"], v["d50_m"], v["cu"])
        except ValueError as e:
            raise ScenarioError(
                scenario.path, str(e), field=f"{pf}.psd.{lab}"
            ) from None
    first = next(iter(feeds.values()))
    # materials with no block get a placeholder feed: no parcel ever uses it
    feed_list = [feeds.get(lab, first) for lab in labels]
    report = BCCMReport(
        feed_list, cm.bccm_preset(f.bccm, f.bccm_model, dtype=dtype), f.time_scale
    )
    frag = TravelDistanceFragmentation(
        jnp.asarray(f.alpha, dtype),
        jnp.asarray(f.beta, dtype),
        jnp.asarray(f.d50_floor_m, dtype),
        report,
        ucs_attribute=ucs_name,
    )
    params = coupling_parameters(spec, values)
    params["fragmentation"]["ucs_attribute"] = ucs_name
    params["fragmentation"]["sieves_mm"] = [float(x) for x in np.asarray(sizes)]
    return stress, frag, ucs_name, ucs, params
