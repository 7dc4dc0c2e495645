"""A mine-scale scenario in the spirit of El Salvador, Inca Central Este (Paper 5 §5).

What the thesis gives (Paper 5 §5, ``jaxcave/data/README.md``): a block model of
290 m x 410 m x 800 m (145 x 205 x 400 cells of 2 m), 107 drawpoints, draw from 2003
to 2007, ore d50 0.7 m with d10 0.35 m and Cu 3.1, a shale diluent of d50 about
0.1 m, n = 3.4 and m = 0.4.

What is RECONSTRUCTED here (the thesis has no tables for it; say so wherever the
results are shown):

- drawpoint layout: a regular 9 x 12 grid on a 16 m x 20 m spacing (8 x 10 cells),
  one corner drawpoint left out (107), centred in plan, one cell each at level 0;
- ore column: ore from the extraction level to 200 m, shale above it to the top of
  the model (the shale is the diluent and the geological tracer);
- densities 2.7 t/m^3 for both (Paper 5's synthetic tests use 2,700 kg/m^3);
- UCS: ore 100 MPa, shale 50 MPa (the Paper 1 mine cases are 100-130 MPa);
- schedule: 20 quarterly periods (5 years); rows of drawpoints open one after the
  other over the first 40 % of the periods (a caving front across the layout) and
  each drawpoint then draws at a constant rate until it has drawn ``draw_fraction``
  (default 1.5) times the ore tonnes of its column (ore height x spacing area);
- the shale PSD: d10 = d50 / 2 (the ore's d50/d10 ratio).

``scale`` in (0, 1] multiplies every length of the model (plan and height, and the
ore column height), keeping 2 m cells and the 16 m x 20 m spacing: the cut holds the
drawpoints of the full layout that fit in the centred, smaller plan. ``scale=1`` is
the full grid.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from ..flow import BlockModel, Drawpoints, FlowParams

__all__ = [
    "EL_SALVADOR",
    "MineScenario",
    "el_salvador_scenario",
    "mine_coupling",
    "run_mine_scale",
]

EL_SALVADOR = dict(
    # given (Paper 5 §5)
    shape=(145, 205, 400),
    cell_size_m=2.0,
    n_drawpoints=107,
    d50_ore_m=0.7,
    d10_ore_m=0.35,
    Cu_ore=3.1,
    d50_shale_m=0.1,
    n=3.4,
    m=0.4,
    years=5.0,
    # chosen (see MineScenario.flow_params): one-cell drawpoints need threshold 1;
    # the sequential order is the one every calibration of n was made in
    threshold=1,
    order="sequential",
    # reconstructed (see the module docstring)
    layout=(9, 12),
    spacing_cells=(8, 10),
    ore_height_m=200.0,
    density_kg_m3=2700.0,
    ucs_ore_MPa=100.0,
    ucs_shale_MPa=50.0,
    d10_shale_m=0.05,
    periods=20,
    open_fraction=0.4,
    draw_fraction=1.5,
)

ORE, SHALE = 0, 1


@dataclasses.dataclass(frozen=True)
class MineScenario:
    """A built scenario: everything :func:`jaxcave.coupled.simulate_coupled` needs.

    Attributes:
        block_model: the block model (attribute ``ucs_MPa``).
        drawpoints: the drawpoints.
        schedule: tonnes (periods, drawpoints).
        period_days: length of each period, days.
        flow_params: n = 3.4, m = 0.4 (Paper 5 §5), threshold 1 (one-cell
            drawpoints), order "sequential" (the order the flow calibrations were
            made in), all given explicitly.
        column_tonnes: ore tonnes of each drawpoint's column (spacing area x ore
            height), the denominator of the dilution entry, t.
        ore_top_k: first shale level.
        scale: the scale the scenario was built at.
        notes: what is given and what is reconstructed.
    """

    block_model: BlockModel
    drawpoints: Drawpoints
    schedule: np.ndarray
    period_days: float
    flow_params: FlowParams
    column_tonnes: np.ndarray
    ore_top_k: int
    scale: float
    notes: str


def _layout(shape, spacing, layout):
    nx, ny = shape[0], shape[1]
    sx, sy = spacing
    gx, gy = layout
    # the full layout's centred positions, then those inside the (cut) plan
    xs = (np.arange(gx) - (gx - 1) / 2) * sx
    ys = (np.arange(gy) - (gy - 1) / 2) * sy
    cells, names = [], []
    for b, y in enumerate(ys):
        for a, x in enumerate(xs):
            if a == gx - 1 and b == gy - 1:
                continue  # 9 x 12 = 108: one corner left out -> 107
            i, j = int(round(nx / 2 - 0.5 + x)), int(round(ny / 2 - 0.5 + y))
            # keep a drawpoint only if its tributary area lies inside the plan
            if sx // 2 <= i < nx - sx // 2 and sy // 2 <= j < ny - sy // 2:
                cells.append((i, j, 0))
                names.append(f"R{b + 1:02d}C{a + 1}")
    if not cells:  # the smallest cuts: one central drawpoint
        cells, names = [(nx // 2, ny // 2, 0)], ["R01C1"]
    return names, cells


def el_salvador_scenario(
    scale: float = 1.0,
    *,
    periods: int | None = None,
    draw_fraction: float | None = None,
    m: float | None = None,
) -> MineScenario:
    """Build the El Salvador-like scenario at ``scale`` (1 = 145 x 205 x 400 cells).

    Args:
        scale: length factor in (0, 1] on the model's plan, height and ore column
            (2 m cells and the drawpoint spacing are kept).
        periods: number of quarterly-length periods of the 5-year schedule
            (default 20); the period length is 5 years / periods.
        draw_fraction: tonnes drawn per drawpoint over its ore column tonnes
            (default 1.5).
        m: migration exponent (default 0.4, Paper 5).

    Returns:
        A :class:`MineScenario`. The layout, ore height and schedule are
        reconstructions (module docstring).
    """
    if not 0 < scale <= 1:
        raise ValueError(f"scale={scale!r}: expected a length factor in (0, 1]")
    E = EL_SALVADOR
    P = int(E["periods"] if periods is None else periods)
    if P < 1:
        raise ValueError(f"periods={periods!r}: expected an integer >= 1")
    frac = float(E["draw_fraction"] if draw_fraction is None else draw_fraction)
    if not frac > 0:
        raise ValueError(f"draw_fraction={draw_fraction!r}: expected > 0")
    cs = E["cell_size_m"]
    shape = tuple(max(4, int(round(n * scale))) for n in E["shape"])
    nx, ny, nz = shape
    ore_k = max(2, int(round(E["ore_height_m"] * scale / cs)))
    ore_k = min(ore_k, nz - 2)
    mat = np.full(shape, ORE, np.int32)
    mat[:, :, ore_k:] = SHALE
    d50 = np.where(mat == SHALE, E["d50_shale_m"], E["d50_ore_m"])
    ucs = np.where(mat == SHALE, E["ucs_shale_MPa"], E["ucs_ore_MPa"])
    # float dtype: JAX's default (float64 with x64 enabled)
    bm = BlockModel(
        mat,
        E["density_kg_m3"],
        d50,
        attributes={"ucs_MPa": ucs},
        cell_size=cs,
        n_materials=2,
    )
    names, cells = _layout(shape, E["spacing_cells"], E["layout"])
    dps = Drawpoints(names, cells)
    sx, sy = E["spacing_cells"]
    col_t = ore_k * sx * sy * cs**3 * E["density_kg_m3"] / 1000.0
    column = np.full(len(dps), col_t)
    # the caving front: rows open one after the other over the first periods
    rows = np.asarray([c[1] for c in cells])
    order = np.unique(rows)
    n_open = max(1, int(round(E["open_fraction"] * P)))
    start = {r: int(np.floor(q * n_open / len(order))) for q, r in enumerate(order)}
    sched = np.zeros((P, len(dps)))
    for d, r in enumerate(rows):
        s0 = min(start[r], P - 1)
        sched[s0:, d] = frac * col_t / (P - s0)
    days = E["years"] * 365.25 / P
    # n and m are Paper 5's for this mine, not our lab calibration (flow.scale_n of
    # the lab n gives 3.57 here, a check); threshold 1 because each reconstructed
    # drawpoint is one cell (a larger threshold could not start flow there); the
    # sequential order, given explicitly, is the order of every calibration of n
    params = FlowParams(
        E["n"], E["m"] if m is None else m, E["threshold"], order=E["order"]
    )
    given = (
        "given (Paper 5 s5): 145 x 205 x 400 cells of 2 m, 107 drawpoints, ore d50 "
        "0.7 m, d10 0.35 m, Cu 3.1, shale d50 0.1 m, n 3.4, m 0.4, 2003-2007"
    )
    recon = (
        "chosen: threshold 1 (one-cell drawpoints), sequential order (that of the "
        "flow calibrations); "
        "reconstructed: 9 x 12 layout at 16 x 20 m (one corner out), ore column "
        f"{E['ore_height_m']:.0f} m (x scale), shale above, 2.7 t/m3, UCS 100/50 "
        "MPa, row-by-row opening, draw 1.5 x column over 5 years"
    )
    return MineScenario(
        block_model=bm,
        drawpoints=dps,
        schedule=sched,
        period_days=days,
        flow_params=params,
        column_tonnes=column,
        ore_top_k=ore_k,
        scale=float(scale),
        notes=f"{given}; {recon}; built at scale {scale:g}: {shape} cells, "
        f"{len(dps)} drawpoints, ore to {ore_k * cs:.0f} m",
    )


# --- the coupled ensemble run ---------------------------------------------------


def mine_coupling(dtype=None):
    """Stress and fragmentation models of the scenario (both partly reconstructed).

    - stress: the project's own calibration of the 1:200 physical model (E =
      98.95 % of Paper 4 Table 5 on its 2 cm cells, s ~ N(4, 3), R and E_min(h)
      fitted on the isolated draw with the calibrated flow,
      ``CALIBRATED_STRESS``), moved to the mine's 2 m cells by the cell-size rule
      of :func:`jaxcave.stress.scale_coupling` with the model's geometric scale
      200 (E -> 99.47 %, E_min knots 0-500 m); moving = displaced in the last
      period. The flow keeps the mine's own n = 3.4 and m = 0.4 (Paper 5 §5;
      ``flow.scale_n`` of our lab n gives 3.57 for these cells and d50, a check,
      not used) and threshold 1 (the reconstructed drawpoints are one cell);
    - fragmentation: :class:`jaxcave.coupled.TravelDistanceFragmentation` with
      alpha and beta of the Paper 2 tube-test fit (``comminution.fit_r50``, fitted
      now, in mm/m and converted to m/m: applied to mine fragments it is an
      extrapolation), a d50 floor of 0.05 m, and the BCCM of rock type A (Paper 1
      Appendix A used it for mine cases) applied to Rosin-Rammler PSDs
      reconstructed from d10/d50 (ore 0.35/0.7 m; shale 0.05/0.1 m) at 2.5 % of the
      accumulated stress-time (Paper 1 Appendix A: 1.5-3.7 % of the residence time
      fitted the mine cases).

    Returns:
        ``(stress, fragmentation, info)`` with ``info`` the fitted alpha, beta.
    """
    import jax.numpy as jnp

    from .. import comminution as cm
    from ..comminution._travel import fit_r50, travel_data
    from ..coupled import (
        BCCMReport,
        StressCoupling,
        TravelDistanceFragmentation,
        psd_from_percentiles,
        sieve_series,
    )
    from ..stress import PiecewiseLinear, scale_coupling
    from ._flow_calibration import CALIBRATED_STRESS
    from ._stress_physical_model import PHYSICAL_MODEL

    dt = jnp.asarray(1.0).dtype if dtype is None else dtype
    cal = CALIBRATED_STRESS
    lab = StressCoupling(
        jnp.asarray(PHYSICAL_MODEL["E"], dt),
        jnp.asarray(PHYSICAL_MODEL["mu_s"], dt),
        jnp.asarray(PHYSICAL_MODEL["sigma_s"], dt),
        jnp.asarray(cal["R"], dt),
        PiecewiseLinear(
            jnp.asarray(cal["E_min_knots_m"], dt), jnp.asarray(cal["E_min_values"], dt)
        ),
        window=1,
        interval=1,
    )
    stress = scale_coupling(
        lab, PHYSICAL_MODEL["cell_size_m"], EL_SALVADOR["cell_size_m"], 200.0
    )
    r50, fit = fit_r50(travel_data())
    E = EL_SALVADOR
    sizes = jnp.asarray(sieve_series(4000.0 * E["d50_ore_m"], 16), dt)
    feeds = [
        psd_from_percentiles(sizes, E["d10_ore_m"], E["d50_ore_m"]),
        psd_from_percentiles(sizes, E["d10_shale_m"], E["d50_shale_m"]),
    ]
    report = BCCMReport(feeds, cm.bccm_preset("A", dtype=dt), time_scale=0.025)
    frag = TravelDistanceFragmentation(
        jnp.asarray(float(r50.alpha) / 1000.0, dt),
        jnp.asarray(float(r50.beta), dt),
        jnp.asarray(0.05, dt),
        report,
    )
    info = dict(
        alpha_m_per_m=float(r50.alpha) / 1000.0,
        beta=float(r50.beta),
        r50_fit=fit.report(),
        ore_psd_Cu=float(feeds[0].uniformity()),
    )
    return stress, frag, info


def _probes(sc: MineScenario):
    from ..coupled import LoadCellProbe

    nx, ny, _ = sc.block_model.shape
    sx, sy = EL_SALVADOR["spacing_cells"]
    dp = [(i, j) for ((i, j, _),) in sc.drawpoints.cells]
    pil = sorted(
        {
            (i + sx // 2, j + sy // 2)
            for i, j in dp
            if i + sx // 2 < nx and j + sy // 2 < ny
        }
    )
    out = [LoadCellProbe("drawpoints", dp)]
    if pil:
        # caved cells midway between drawpoints (where a mine has pillars; in
        # the model they are broken rock like the rest of the level)
        out.append(LoadCellProbe("between_drawpoints", pil))
    ii, jj = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    out.append(LoadCellProbe("level", list(zip(ii.ravel(), jj.ravel(), strict=True))))
    return out


def run_mine_scale(
    scale: float = 0.25,
    replicates: int = 3,
    key: int = 0,
    out_dir="results/mine_scale",
    *,
    periods: int | None = None,
    compare_uncoupled: bool = True,
    progress: bool | None = False,
    verbose: bool = True,
    workers: int | None = None,
    force: bool = False,
) -> dict:
    """The El Salvador-like scenario with stress and fragmentation coupled, as an
    ensemble of ``replicates`` keys; writes tables and figures to ``out_dir``.

    Args:
        scale: :func:`el_salvador_scenario` scale (0.25: the small cut, 15-30 s
            on 2 cores with 3 replicates; 1: the full 145 x 205 x 400 grid).
        replicates: number of keys (``split(PRNGKey(key), replicates)``).
        key: integer seed or a ``jax.random`` key.
        out_dir: output folder (created).
        periods: schedule periods (default 20 quarters).
        compare_uncoupled: also run flow alone (same keys) for the dilution entry
            with and without coupling.
        progress: tqdm bars.
        verbose: print the summary table.
        workers: replicates run at once in host threads (default: the CPU cores;
            :func:`jaxcave.coupled.simulate_coupled_ensemble`).
        force: ``out_dir`` follows the output contract of
            :class:`jaxcave._fs.OutputFolder` (locked, written whole or not at
            all, an existing folder replaced only when it is an unchanged jaxcave
            output); ``force`` moves any other existing folder aside.

    Returns:
        A dict with the summary numbers, the paths written and the run time.
    """
    import warnings

    from .._fs import OutputFolder

    with OutputFolder(out_dir, force=force) as folder, warnings.catch_warnings():
        # NaN-aware statistics over drawpoints that have not opened yet
        warnings.filterwarnings(
            "ignore", "(Mean of empty slice|All-NaN slice)", RuntimeWarning
        )
        with folder.writing(""):
            summary = _run_mine_scale(
                scale,
                replicates,
                key,
                folder.stage,
                periods,
                compare_uncoupled,
                progress,
                verbose,
                workers,
            )
        out = folder.commit()
    # the files were written in the stage: name them at the target
    summary["paths"] = {k: str(out / Path(v).name) for k, v in summary["paths"].items()}
    return summary


def _run_mine_scale(
    scale,
    replicates,
    key,
    out_dir,
    periods,
    compare_uncoupled,
    progress,
    verbose,
    workers=None,
):
    import csv
    import pathlib
    import time

    import jax

    from .. import flow
    from ..coupled import simulate_coupled_ensemble, vertical_stress

    t_start = time.perf_counter()
    out = pathlib.Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    sc = el_salvador_scenario(scale, periods=periods)
    stress, frag, info = mine_coupling()
    probes = _probes(sc)
    base = jax.random.PRNGKey(key) if isinstance(key, int) else key
    keys = jax.random.split(base, int(replicates))
    names = sc.drawpoints.names
    D, P = len(names), sc.schedule.shape[0]
    args = (sc.block_model, sc.drawpoints, sc.schedule, sc.flow_params)
    # replicates run concurrently on the CPU cores; each depends on its key only
    runs = simulate_coupled_ensemble(
        *args,
        keys=keys,
        stress=stress,
        fragmentation=frag,
        probes=probes,
        period_days=sc.period_days,
        progress=progress,
        workers=workers,
    )
    timings = [r.timings for r in runs]
    plain = (
        simulate_coupled_ensemble(*args, keys=keys, progress=progress, workers=workers)
        if compare_uncoupled
        else []
    )
    # --- tables ---
    ton = np.stack([np.asarray(r.history.tonnes) for r in runs])  # (R, P, D)
    dil_t = np.stack(
        [np.asarray(r.history.tonnes_by_material[..., SHALE]) for r in runs]
    )
    cum_t, cum_d = np.cumsum(ton, 1), np.cumsum(dil_t, 1)
    with np.errstate(invalid="ignore", divide="ignore"):
        # dilution in % (0-100), as in every jaxcave report
        cum_dil = np.where(cum_t > 0, 100.0 * cum_d / cum_t, np.nan)
        per_dil = np.where(ton > 0, 100.0 * dil_t / ton, np.nan)
    rep = {
        k: np.stack([np.asarray(r.frag_report[k]) for r in runs])
        for k in ("d10_m", "d50_m", "d80_m", "d50_cell_m", "tonnes")
    }
    de = np.stack(
        [flow.dilution_entry(r.state, SHALE, sc.column_tonnes) for r in runs]
    )  # (R, D)
    de_plain = (
        np.stack([flow.dilution_entry(r.state, SHALE, sc.column_tonnes) for r in plain])
        if plain
        else None
    )
    ratio = np.stack([np.asarray(r.probes.ratio) for r in runs])  # (R, T, probes)
    sig = np.stack([np.asarray(r.probes.sigma_v_Pa) for r in runs])
    pnames = runs[0].probes.names
    periods_read = np.asarray(runs[0].probes.period)
    mass_read = np.stack([np.asarray(r.probes.mass_drawn_t) for r in runs])
    bands = flow.ensemble_bands(cum_dil, (10, 50, 90), axis=0)  # (P, D)
    ct_mean = cum_t.mean(0)
    RPD = [(r, p, d) for r in range(replicates) for p in range(P) for d in range(D)]
    dil_cols = "replicate period drawpoint tonnes shale_tonnes cum_tonnes "
    dil_cols += "dilution_pct cum_dilution_pct d10_m d50_m d80_m d50_cell_m"
    per_cell = (ton, dil_t, cum_t, per_dil, cum_dil) + tuple(
        rep[k] for k in ("d10_m", "d50_m", "d80_m", "d50_cell_m")
    )
    tables = {
        "dilution": (
            dil_cols.split(),
            # periods numbered from 1, as the runner's schedules
            [[r, p + 1, names[d]] + [a[r, p, d] for a in per_cell] for r, p, d in RPD],
        ),
        "dilution_bands": (
            "period drawpoint cum_tonnes_mean cum_dilution_pct_mean "
            "cum_dilution_pct_p10 cum_dilution_pct_p50 cum_dilution_pct_p90".split(),
            [
                [p + 1, names[d], ct_mean[p, d]]
                + [bands[k][p, d] for k in ("mean", "p10", "p50", "p90")]
                for p in range(P)
                for d in range(D)
            ],
        ),
        "dilution_entry": (
            "replicate drawpoint dilution_entry_pct_coupled "
            "dilution_entry_pct_flow_only".split(),
            [
                [r, names[d], de[r, d], "" if de_plain is None else de_plain[r, d]]
                for r in range(replicates)
                for d in range(D)
            ],
        ),
        "extraction_level_stress": (
            "replicate period mass_drawn_t probe sigma_v_MPa sigma_ratio".split(),
            [
                [r, int(periods_read[t]), mass_read[r, t], nm]
                + [sig[r, t, q] / 1e6, ratio[r, t, q]]
                for r in range(replicates)
                for t in range(len(periods_read))
                for q, nm in enumerate(pnames)
            ],
        ),
    }
    paths = {}
    for name, (header, rows) in tables.items():
        paths[name] = out / f"{name}.csv"
        with open(paths[name], "w", newline="") as f:
            w = csv.writer(f)
            w.writerow(header)
            # floats to 15 significant digits, NaN empty: every CSV's precision
            w.writerows([[_cell(v) for v in row] for row in rows])
    # final floor-stress map of replicate 0 (one extra stress evaluation)
    from ..coupled import stress_key_for

    res0, _ = vertical_stress(runs[0].state, stress, key=stress_key_for(keys[0]))
    floor_map = np.asarray(res0.base_stress_Pa) / 1e6
    _figures(
        out,
        sc,
        cum_t,
        cum_dil,
        rep,
        de,
        de_plain,
        ratio,
        periods_read,
        pnames,
        floor_map,
        paths,
    )
    wall = time.perf_counter() - t_start
    tsum = {k: float(sum(t[k] for t in timings)) for k in timings[0]}
    summary = dict(
        scale=scale,
        shape=sc.block_model.shape,
        drawpoints=D,
        periods=P,
        replicates=replicates,
        dilution_entry_pct_mean=float(np.nanmean(de)),
        dilution_entry_pct_p10=float(np.nanpercentile(de, 10)),
        dilution_entry_pct_p90=float(np.nanpercentile(de, 90)),
        dilution_entry_pct_flow_only=(
            float(np.nanmean(de_plain)) if de_plain is not None else float("nan")
        ),
        final_cum_dilution_pct_mean=float(np.nanmean(cum_dil[:, -1])),
        d50_bccm_first_m=float(np.nanmean(rep["d50_m"][:, : max(1, P // 4)])),
        d50_bccm_last_m=float(np.nanmean(rep["d50_m"][:, -max(1, P // 4) :])),
        d50_cell_first_m=float(np.nanmean(rep["d50_cell_m"][:, : max(1, P // 4)])),
        d50_cell_last_m=float(np.nanmean(rep["d50_cell_m"][:, -max(1, P // 4) :])),
        stress_ratio_final={
            nm: float(np.nanmean(ratio[:, -1, q])) for q, nm in enumerate(pnames)
        },
        stress_MPa_initial={
            nm: float(np.nanmean(sig[:, 0, q]) / 1e6) for q, nm in enumerate(pnames)
        },
        timings_s=tsum,
        fragmentation=info,
        run_time_s=wall,
        paths={k: str(v) for k, v in paths.items()},
        notes=sc.notes,
    )
    if verbose:
        _print_summary(summary, names, de, de_plain, cum_dil, rep)
    return summary


def _print_summary(s, names, de, de_plain, cum_dil, rep):
    print(
        f"El Salvador-like scenario (reconstructed layout/column/schedule), scale "
        f"{s['scale']:g}: {s['shape']} cells, {s['drawpoints']} drawpoints, "
        f"{s['periods']} periods, {s['replicates']} replicates"
    )
    print(
        f"fragmentation: alpha = {s['fragmentation']['alpha_m_per_m']:.4g} m/m, "
        f"beta = {s['fragmentation']['beta']:.3f} (Paper 2 fit); reconstructed ore "
        f"PSD Cu = {s['fragmentation']['ore_psd_Cu']:.2f} (thesis 3.1)"
    )
    print(
        f"{'drawpoint':>10} {'DE % p10-p50-p90':>20} {'DE % flow only':>14} "
        f"{'final dil %':>13} {'d50 BCCM end m':>14}"
    )
    show = list(range(len(names)))[:: max(1, len(names) // 8)]
    for d in show:
        q = (
            np.nanpercentile(de[:, d], [10, 50, 90])
            if np.any(np.isfinite(de[:, d]))
            else [np.nan] * 3
        )
        fo = (
            np.nanmean(de_plain[:, d])
            if de_plain is not None and np.any(np.isfinite(de_plain[:, d]))
            else np.nan
        )
        print(
            f"{names[d]:>10} {q[0]:6.1f}-{q[1]:5.1f}-{q[2]:5.1f} {fo:14.1f} "
            f"{np.nanmean(cum_dil[:, -1, d]):13.1f} "
            f"{np.nanmean(rep['d50_m'][:, -1, d]):14.3f}"
        )
    print(
        f"{'all':>10} mean DE {s['dilution_entry_pct_mean']:.1f} % (flow only "
        f"{s['dilution_entry_pct_flow_only']:.1f} %); thesis: Figure 9 only, no "
        "table"
    )
    print(
        f"d50 at drawpoints, first/last quarter of the periods: BCCM "
        f"{s['d50_bccm_first_m']:.3f} -> {s['d50_bccm_last_m']:.3f} m, cell d50 "
        f"{s['d50_cell_first_m']:.3f} -> {s['d50_cell_last_m']:.3f} m"
    )
    print(
        "extraction level sigma_v/sigma_v0 at the end: "
        + ", ".join(
            f"{k} {v:.2f} (sigma_v0 {s['stress_MPa_initial'][k]:.2f} MPa)"
            for k, v in s["stress_ratio_final"].items()
        )
    )
    t = s["timings_s"]
    print(
        f"time in flow {t['flow']:.1f} s, stress {t['stress']:.1f} s, "
        f"fragmentation {t['fragmentation']:.1f} s (summed over replicates, which "
        f"run concurrently); ran {s['run_time_s']:.1f} s"
    )


def _cell(v) -> str:
    from ..io._writers import _cell as cell

    return cell(v)


def _figures(
    out,
    sc,
    cum_t,
    cum_dil,
    rep,
    de,
    de_plain,
    ratio,
    periods_read,
    pnames,
    floor_map,
    paths,
):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from .._plot_style import (
        coordinate_ticks,
        drawpoint_styles,
        legend_outside,
        period_ticks,
    )

    names = sc.drawpoints.names
    R = cum_t.shape[0]
    fig, ax = plt.subplots(2, 2, figsize=(13.5, 8.5))
    a = ax[0, 0]
    D = cum_t.shape[2]
    with np.errstate(all="ignore"):
        final = np.nanmedian(cum_dil[:, -1, :], axis=0)
    styles = drawpoint_styles(names, final)
    for d, st in enumerate(styles):
        b = np.nanpercentile(cum_dil[:, :, d], [10, 50, 90], axis=0)
        x = cum_t[:, :, d].mean(0) / 1e3
        if st["highlighted"] and R > 1:
            a.fill_between(x, b[0], b[2], alpha=0.15, color=st["color"], lw=0)
        a.plot(x, b[1], color=st["color"], lw=st["lw"], alpha=st["alpha"],
               zorder=st["zorder"], label=st["label"])  # fmt: skip
    a.set_xlabel("tonnes drawn by the drawpoint (kt)")
    a.set_ylabel("cumulative dilution (% shale in what was drawn)")
    a.set_title(
        f"dilution per drawpoint: median of {R} replicates"
        + ("; shaded: p10 to p90" if R > 1 else ""),
        fontsize=10,
    )
    a.set_ylim(bottom=0)
    legend_outside(a, title="drawpoint", fontsize=7)
    a = ax[0, 1]
    bins = np.linspace(
        0, max(100.0, float(np.nanmax(de)) if np.any(np.isfinite(de)) else 100.0), 21
    )
    a.hist(de[np.isfinite(de)], bins=bins, alpha=0.6,
           label="with stress and fragmentation")  # fmt: skip
    if de_plain is not None:
        a.hist(de_plain[np.isfinite(de_plain)], bins=bins, alpha=0.6,
               label="gravity flow alone")  # fmt: skip
    a.set_xlabel("dilution entry (% of the drawpoint's ore column drawn when shale "
                 "first reports)")  # fmt: skip
    a.set_ylabel(f"drawpoints (all {R} replicates)")
    a.set_title("when shale first reaches the drawpoints", fontsize=10)
    from matplotlib.ticker import MaxNLocator

    a.yaxis.set_major_locator(MaxNLocator(integer=True))
    legend_outside(a, fontsize=7)
    a = ax[1, 0]
    P = rep["d50_m"].shape[1]
    for k, lab, c in (
        ("d50_m", "drawn, after breakage in the cave (BCCM)", "C1"),
        ("d50_cell_m", "the same cells in the block model, before breakage", "C2"),
    ):
        v = rep[k].reshape(-1, P, D).transpose(1, 0, 2).reshape(P, -1)
        with np.errstate(all="ignore"):
            q = np.nanpercentile(v, [10, 50, 90], axis=1)
        a.fill_between(np.arange(1, P + 1), q[0], q[2], alpha=0.2, color=c, lw=0)
        a.plot(np.arange(1, P + 1), q[1], color=c, label=lab)
    a.set_xlabel("period")
    a.set_ylabel("median fragment size d50 (m)")
    a.set_title("fragment size at the drawpoints: median over drawpoints and "
                "replicates, shaded p10 to p90", fontsize=10)  # fmt: skip
    period_ticks(a, np.arange(1, P + 1), np.arange(1, P + 1))
    a.set_ylim(bottom=0)
    # under the axes: a legend to the right would push the right-hand panels away
    a.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.13), ncol=2)
    a = ax[1, 1]
    plain = {
        "drawpoints": "at the drawpoints",
        "between_drawpoints": "midway between drawpoints",
        "level": "whole extraction level",
    }
    for q, nm in enumerate(pnames):
        b = np.nanpercentile(ratio[:, :, q], [10, 50, 90], axis=0)
        a.fill_between(periods_read, b[0], b[2], alpha=0.2, color=f"C{q}", lw=0)
        a.plot(periods_read, b[1], color=f"C{q}", label=plain.get(nm, nm))
    a.axhline(1.0, color="k", lw=0.5)
    a.set_xlabel("periods completed (0: before the draw)")
    a.set_ylabel("vertical stress / vertical stress before the draw")
    a.set_title("vertical stress on the extraction level: median of "
                f"{R} replicates, shaded p10 to p90", fontsize=10)  # fmt: skip
    period_ticks(a, periods_read, [int(p) for p in periods_read])
    a.set_ylim(bottom=0)
    legend_outside(a, fontsize=7)
    fig.suptitle(
        "El Salvador-like mine (layout, ore column and schedule reconstructed, not "
        "surveyed): dilution, fragmentation and stress during the draw"
    )
    fig.tight_layout()
    paths["figure"] = out / "mine_scale.png"
    fig.savefig(paths["figure"], dpi=110, bbox_inches="tight")
    plt.close(fig)
    fig, a = plt.subplots(figsize=(7.0, 7.0))
    h = sc.block_model.cell_size
    nx, ny = floor_map.shape
    im = a.imshow(
        floor_map.T, origin="lower", cmap="viridis", extent=[0, nx * h, 0, ny * h]
    )
    xy = np.array(
        [((i + 0.5) * h, (j + 0.5) * h) for ((i, j, _),) in sc.drawpoints.cells]
    )
    a.plot(xy[:, 0], xy[:, 1], "w^", mec="k", mew=0.5, ms=5, ls="",
           label="drawpoint")  # fmt: skip
    if len(names) <= 30:  # named; a full layout is named by its rows and columns
        for (x, y), nm in zip(xy, names, strict=True):
            a.annotate(nm, (x, y), xytext=(3, 3), textcoords="offset points",
                       fontsize=6, color="w")  # fmt: skip
    # the drawpoints' area: half a drawpoint spacing around the outermost ones
    from matplotlib.patches import Rectangle

    sx, sy = (c * h for c in EL_SALVADOR["spacing_cells"])
    x0, x1 = xy[:, 0].min() - sx / 2, xy[:, 0].max() + sx / 2
    y0, y1 = xy[:, 1].min() - sy / 2, xy[:, 1].max() + sy / 2
    lab = "the drawpoints' area (half a spacing around)"
    a.add_patch(Rectangle((x0, y0), x1 - x0, y1 - y0, fill=False, ec="r", lw=1.0,
                          label=lab))  # fmt: skip
    cx = (np.arange(nx) + 0.5) * h
    cy = (np.arange(ny) + 0.5) * h
    inside = ((cx[:, None] > x0) & (cx[:, None] < x1)
              & (cy[None, :] > y0) & (cy[None, :] < y1))  # fmt: skip
    note = ""
    if inside.any() and (~inside).any():
        out_ = floor_map[~inside]
        note = (
            f"\ninside the red line: mean {np.nanmean(floor_map[inside]):.1f} MPa; "
            f"outside (away from the drawpoints): mean {np.nanmean(out_):.1f} MPa,"
            f"\nsingle cells to {np.nanmax(out_):.1f} MPa: the scatter of the stress "
            "model's random exponent s\n(a column never drawn scatters alike, at its "
            "walls no more than inside: not a wall effect)"
        )
    a.set_xlabel("local Easting (m; reconstructed layout, no survey grid)")
    a.set_ylabel("local Northing (m)")
    coordinate_ticks(a)
    legend_outside(a, fontsize=7)
    fig.colorbar(im, ax=a, shrink=0.8,
                 label="vertical stress on the extraction level (MPa)")  # fmt: skip
    a.set_title(
        "vertical stress on the extraction level after the draw (replicate 0;\n"
        f"the level is all broken rock in the model: no pillars){note}",
        fontsize=8,
    )
    paths["stress_map"] = out / "extraction_level_stress.png"
    fig.savefig(paths["stress_map"], dpi=110, bbox_inches="tight")
    plt.close(fig)
