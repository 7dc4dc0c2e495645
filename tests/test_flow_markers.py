"""Marker trials: readers with one-line errors, the simulated recovery against the
extraction log, and recovery metrics on a synthetic mine with a known n."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from jaxcave import flow, io
from jaxcave.flow import _markers as M

NX, NY, NZ = 9, 5, 12
CELLS = [(i, j, k) for i in range(NX) for j in (1, 2, 3) for k in (2, 5, 8)]
CID = np.array([(i * NY + j) * NZ + k for i, j, k in CELLS])


def _mine():
    bm = flow.BlockModel(np.zeros((NX, NY, NZ), int), 2000.0, 0.3, cell_size=1.0)
    dps = flow.Drawpoints(["a", "b"], [(2, 2, 0), (6, 2, 0)])
    return bm, dps, np.full((4, 2), 60.0)


def SWEEP(n):  # noqa: N802
    """The sweep order, which these metrics were designed and checked on: in the
    default sequential order the marker metrics of this small mine did not resolve
    n (the marker fit's slope, docs/cave.md, 2026-12-22), an open question."""
    return flow.FlowParams(n, order="sweep")


@pytest.fixture(scope="module")
def truth():
    bm, dps, sched = _mine()
    st, _ = flow.simulate(
        bm, dps, sched, SWEEP(4.0), key=jax.random.key(100), progress=False
    )
    return st


def test_simulated_recovery_matches_the_extraction_log(truth):
    r = M.marker_recovery(truth, jnp.asarray(CID))
    log = flow.extraction_log(truth)
    cum, ref = {}, {}
    for mk, d, t in zip(log["marker"], log["drawpoint"], log["tonnes"], strict=True):
        cum[d] = cum.get(d, 0.0) + t
        ref[int(mk)] = (int(d), cum[d])
    assert 0 < int(np.asarray(r["recovered"]).sum()) < len(CID)
    for q, c in enumerate(CID):
        if c in ref:
            assert bool(r["recovered"][q]) and int(r["drawpoint"][q]) == ref[c][0]
            np.testing.assert_allclose(float(r["tonnes"][q]), ref[c][1], rtol=1e-12)
        else:
            assert not bool(r["recovered"][q]) and int(r["drawpoint"][q]) == -1


def test_synthetic_mine_metrics_single_out_the_true_n(truth):
    # markers produced by the model itself with n = 4 (one run); ensembles at the
    # true n reproduce the recovered fraction within 4 standard errors, and beat
    # n = 12 (narrow flow) on every metric by far more than their errors
    bm, dps, sched = _mine()
    obs = M.synthetic_recoveries(truth, CID)
    keys = jax.random.split(jax.random.key(7), 24)

    def vm(sts):  # the shared parcel tables have no replicate axis
        one = lambda s: M.marker_recovery(s, jnp.asarray(CID))  # noqa: E731
        return jax.vmap(one, in_axes=(flow.replicate_axes(sts),))(sts)

    out = {}
    for n in (4.0, 12.0):
        sts, _ = flow.simulate_ensemble(
            bm, dps, sched, SWEEP(n), keys=keys, progress=False
        )
        out[n] = M.recovery_metrics(vm(sts), obs)
    good, bad = out[4.0], out[12.0]
    gap = abs(
        good["recovered_fraction_simulated"] - good["recovered_fraction_observed"]
    )
    assert gap < 4 * good["recovered_fraction_simulated_se"]
    gap12 = bad["recovered_fraction_observed"] - bad["recovered_fraction_simulated"]
    assert gap12 > 10 * bad["recovered_fraction_simulated_se"]
    se = good["drawpoint_match_rate_se"] + bad["drawpoint_match_rate_se"]
    assert good["drawpoint_match_rate"] - bad["drawpoint_match_rate"] > 10 * se
    assert good["tonnage_error_mae_t"] < bad["tonnage_error_mae_t"]
    assert good["tonnage_pairs"] > bad["tonnage_pairs"]
    assert good["p_match"].shape == (len(CID),)


def test_metrics_of_a_hand_built_trial():
    """Two replicates against three observed markers, every metric worked out by
    hand: marker 0 observed at drawpoint 1 after 10 t; marker 1 at drawpoint 0
    after 4 t; marker 2 not recovered."""
    obs = M._Observed(
        np.array([True, True, False]),
        np.array([1, 0, -1]),
        np.array([10.0, 4.0, np.nan]),
    )
    sim = {  # replicate 0: markers 0 and 1 where observed; 1: 0 elsewhere, 2 drawn
        "recovered": np.array([[True, True, False], [True, False, True]]),
        "drawpoint": np.array([[1, 0, -1], [0, -1, 1]]),
        "tonnes": np.array([[13.0, 3.0, np.nan], [9.0, np.nan, 5.0]]),
    }
    m = M.recovery_metrics(sim, obs)
    assert m["recovered_fraction_observed"] == pytest.approx(2 / 3)
    assert m["recovered_fraction_simulated"] == pytest.approx(2 / 3)  # 2/3, 2/3
    assert m["recovered_fraction_simulated_se"] == 0.0
    # per replicate, matched / observed recoveries: 2/2 and 0/2
    assert m["drawpoint_match_rate"] == pytest.approx(0.5)
    assert m["drawpoint_match_rate_se"] == pytest.approx(
        np.std([1, 0], ddof=1) / 2**0.5
    )
    # the matched pairs: (0, 0) +3 t and (0, 1) -1 t
    assert m["tonnage_pairs"] == 2
    assert m["tonnage_error_mae_t"] == pytest.approx(2.0)
    assert m["tonnage_error_rmse_t"] == pytest.approx(np.sqrt(5.0))
    assert m["tonnage_error_bias_t"] == pytest.approx(1.0)
    np.testing.assert_allclose(m["p_match"], [0.5, 0.5, 0.0])
    np.testing.assert_allclose(m["p_recovered"], [1.0, 0.5, 0.5])


# --- readers --------------------------------------------------------------------


def _grid(tmp_path):
    lines = ["Easting,Northing,Elevation,Density"]
    for i in range(4):
        for j in range(3):
            for k in range(5):
                lines.append(f"{1 + 2 * i},{1 + 2 * j},{1 + 2 * k},2.7")
    p = tmp_path / "bm.csv"
    p.write_text("\n".join(lines) + "\n")
    return io.read_block_model_csv(p)


def test_markers_and_recoveries_read_and_align(tmp_path):
    bm = _grid(tmp_path)
    m = tmp_path / "markers.csv"
    m.write_text(
        "Marker_ID,Easting,Northing,Elevation\nA1,1.2,1.0,1.9\nB7,6.9,5.0,9.5\nC3,3,3,3\n"
    )
    mk = io.read_markers_csv(m, bm)
    assert mk.ids == ("A1", "B7", "C3")
    np.testing.assert_array_equal(mk.cells, [[0, 0, 0], [3, 2, 4], [1, 1, 1]])
    np.testing.assert_array_equal(
        mk.cell_ids, [0, (3 * 3 + 2) * 5 + 4, (1 * 3 + 1) * 5 + 1]
    )
    r = tmp_path / "rec.csv"
    r.write_text("id,DPName,tonnes_drawn\nB7,DP2,1520.5\nA1,DP1,80\n")
    rec = io.read_recoveries_csv(r, mk, ["DP1", "DP2"])
    np.testing.assert_array_equal(rec.recovered, [True, True, False])
    np.testing.assert_array_equal(rec.drawpoint, [0, 1, -1])
    np.testing.assert_array_equal(rec.tonnes[:2], [80.0, 1520.5])
    assert np.isnan(rec.tonnes[2])


@pytest.mark.parametrize(
    "text, msg",
    [
        (
            "id,Easting,Northing,Elevation\nA,1,1,1\nA,3,1,1\n",
            "duplicate marker id (also on line 2)",
        ),
        ("id,Easting,Northing,Elevation\nA,1,1,99\n", "outside the grid"),
        ("id,Easting,Northing,Elevation\nA,1,x,1\n", "Northing"),
        ("id,Easting,Northing\nA,1,1\n", "missing column(s): elevation"),
        ("id,Easting,Northing,Elevation\n", "no rows"),
    ],
)
def test_malformed_markers_are_one_line_errors(tmp_path, text, msg):
    bm = _grid(tmp_path)
    p = tmp_path / "m.csv"
    p.write_text(text)
    with pytest.raises(io.InputError) as e:
        io.read_markers_csv(p, bm)
    assert msg in str(e.value) and "\n" not in str(e.value)
    assert "m.csv" in str(e.value)


@pytest.mark.parametrize(
    "text, msg",
    [
        ("id,drawpoint,tonnes\nZ,DP1,5\n", "not an installed marker"),
        ("id,drawpoint,tonnes\nA,DP9,5\n", "unknown drawpoint"),
        ("id,drawpoint,tonnes\nA,DP1,-5\n", "expected tonnes drawn >= 0"),
        ("id,drawpoint,tonnes\nA,DP1,5\nA,DP1,6\n", "recovered twice (also on line 2)"),
        ("id,drawpoint\nA,DP1\n", "tonnes"),
    ],
)
def test_malformed_recoveries_are_one_line_errors(tmp_path, text, msg):
    bm = _grid(tmp_path)
    m = tmp_path / "markers.csv"
    m.write_text("id,Easting,Northing,Elevation\nA,1,1,1\n")
    mk = io.read_markers_csv(m, bm)
    p = tmp_path / "r.csv"
    p.write_text(text)
    with pytest.raises(io.InputError) as e:
        io.read_recoveries_csv(p, mk, ["DP1"])
    assert msg in str(e.value) and "\n" not in str(e.value)
    assert "r.csv" in str(e.value)
