"""The cave over time: rilling against the angle-of-repose closed form, and marker
recovery metrics on a synthetic mine whose trial was produced by the model (n = 4).

Prints both tables (the numbers quoted in docs/cave.md) and writes
results/cave_rilling.csv and results/marker_metrics.csv; with ``--fit`` (needs
``jaxcave.flow.expected_grad``) also fits n to the trial (results/marker_fit.csv).
Run: python experiments/cave_and_markers.py [--fit] [--quick]

Both tables are also written as results/cave_rilling.json and
results/marker_metrics.json (the tables docs/cave.md includes). ``--quick`` (CI)
runs the same (seconds: the rill
is deterministic and the ensembles use fixed keys) into results/quick/ and checks
every value against docs/generated/*.json to 1e-6 (relative): a change is a change of
the model, not noise.
"""

import csv
import math
import os

import jax

jax.config.update("jax_enable_x64", True)

import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402

from jaxcave import _docs, flow  # noqa: E402
from jaxcave.flow import _cave as C, _markers as M  # noqa: E402


def rilling():
    """A 1D tower of N parcels against a wall collapses to the repose triangle."""
    rows = []
    nx, nz = 30, 24
    air = np.ones((nx, 1, nz), bool)
    air[0] = False
    bm = flow.BlockModel(
        np.zeros((nx, 1, nz), int), 2000.0, 0.3, air=air, cell_size=1.0
    )
    st = flow.init_state(bm, flow.Drawpoints(["a"], [(0, 0, 0)]), log_capacity=4)
    rill = jax.jit(C.rill)
    for deg in (26.57, 35.0, 45.0, 60.0):
        st2, moves, settled = rill(st, C.CaveSpec(repose_deg=deg))
        H = (np.asarray(flow.cell_markers(st2)) >= 0).sum(axis=2)[:, 0]
        t = math.tan(math.radians(deg))
        line = np.maximum(math.sqrt(2 * nz * t) - t * (np.arange(nx) + 0.5), 0.0)
        rows.append(
            dict(
                repose_deg=deg,
                parcels=int(H.sum()),
                moves=int(moves),
                settled=bool(settled),
                max_abs_deviation_cells=float(np.abs(H - line).max()),
            )
        )
    return rows


NX, NY, NZ = 9, 5, 12  # the synthetic marker mine (1 m cells, two drawpoints)


def _trial(cells, *, periods):
    """The synthetic mine, its schedule (60 t a period at each drawpoint), the
    marked cells' flat ids and their recoveries in a trial made at n = 4."""
    bm = flow.BlockModel(np.zeros((NX, NY, NZ), int), 2000.0, 0.3, cell_size=1.0)
    dps = flow.Drawpoints(["a", "b"], [(2, 2, 0), (6, 2, 0)])
    sched = np.full((periods, 2), 60.0)
    cid = np.array([(i * NY + j) * NZ + k for i, j, k in cells])
    truth, _ = flow.simulate(
        bm,
        dps,
        sched,
        flow.FlowParams(4.0, order="sequential"),
        key=jax.random.key(100),
        progress=False,
    )
    return bm, dps, sched, cid, M.synthetic_recoveries(truth, cid)


def markers():
    """Recovery metrics of ensembles at several n against a trial made at n = 4."""
    cells = [(i, j, k) for i in range(NX) for j in (1, 2, 3) for k in (2, 5, 8)]
    bm, dps, sched, cid, obs = _trial(cells, periods=4)
    cid = jnp.asarray(cid)
    keys = jax.random.split(jax.random.key(7), 24)

    def vm(sts):  # the shared parcel tables have no replicate axis
        one = lambda s: M.marker_recovery(s, cid)  # noqa: E731
        return jax.vmap(one, in_axes=(flow.replicate_axes(sts),))(sts)

    rows = []
    for n in (1.5, 4.0, 12.0):
        sts, _ = flow.simulate_ensemble(
            bm,
            dps,
            sched,
            flow.FlowParams(n, order="sequential"),
            keys=keys,
            progress=False,
        )
        m = M.recovery_metrics(vm(sts), obs)
        rows.append({"label": "predict", "n": n} | {
            k: v for k, v in m.items() if not k.startswith("p_")
        })  # fmt: skip
    return rows


def fit():
    """Fit n to a trial made at n = 4 (every block of k >= 1 marked, six periods)."""
    from jaxcave.flow import _marker_fit as F

    cells = [(i, j, k) for i in range(NX) for j in range(NY) for k in range(1, NZ)]
    bm, dps, sched, cid, obs = _trial(cells, periods=6)
    keys = jax.random.split(jax.random.key(7), 64)
    f = F.fit_recoveries(bm, dps, sched, cid, obs, keys=keys, n0=2.0)
    return [
        dict(label="fit", true_n=4.0, n=f.n, n_se=f.n_se, threshold=f.threshold,
             converged=f.converged, steps=len(f.history))
    ]  # fmt: skip


def _write(path, rows):
    os.makedirs(os.path.dirname(path), exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _table(name, title, rows, quick):
    cols = list(rows[0])
    head = {}
    for i, r in enumerate(rows):
        for k, v in r.items():
            if isinstance(v, float) and not isinstance(v, bool):
                head[f"row {i} {k}"] = dict(
                    value=v, tol=1e-6 * max(1.0, abs(v)), why="fixed keys"
                )
    fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)  # noqa: E731
    _docs.write_table(
        name, title, cols, [[fmt(r[c]) for c in cols] for r in rows],
        quick=quick, headline=head,
    )  # fmt: skip


if __name__ == "__main__":
    import sys

    quick = "--quick" in sys.argv
    out = "results/quick" if quick else "results"
    r = rilling()
    for row in r:
        print(row)
    _write(f"{out}/cave_rilling.csv", r)
    _table(
        "cave_rilling",
        "Rilling of a one-cell tower against the angle-of-repose "
        "closed form (30 x 24 cells); role: check against a closed form",
        r,
        quick,
    )
    m = markers()
    for row in m:
        print(row)
    _write(f"{out}/marker_metrics.csv", m)
    _table(
        "marker_metrics",
        "Marker recovery metrics of ensembles (24 replicates) "
        "against a synthetic trial made at n = 4; role: predict",
        m,
        quick,
    )
    if quick:
        _docs.finish_quick("cave_and_markers")
    if "--fit" in __import__("sys").argv:
        f = fit()
        print(f[0])
        _write("results/marker_fit.csv", f)
