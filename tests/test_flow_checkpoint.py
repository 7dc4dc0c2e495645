"""flow.save_checkpoint / load_checkpoint: the runner's file format, bit-for-bit
round trips (one state, a batch), resuming, and what is refused (a user's file, a
link, damaged or foreign files, a `like` of another shape or problem)."""

import dataclasses
import functools
import hashlib
import json
import os
import struct

import jax
import numpy as np
import pytest
import test_flow_simulate as sim

from jaxcave import _checkpoint_file, flow
from jaxcave.runner._checkpoint import Checkpoint

P = flow.FlowParams(4.0, 1.0)


@pytest.fixture(scope="module")
def run():
    """A model, the full run of its 4-period schedule, and the state after 2."""
    bm, dps, sched = sim._random_model(4)
    key = jax.random.key(5)
    full, hist = flow.simulate(bm, dps, sched, P, key=key)
    L = full.geometry.log_capacity
    half, _ = flow.simulate(bm, dps, sched[:2], P, key=key,
                            state=flow.init_state(bm, dps, log_capacity=L))  # fmt: skip
    assert int(half.log_count) > 0 and int(np.sum(np.asarray(half.slot_active))) >= 0
    return bm, dps, sched, key, full, hist, half, L


def _like(run):
    bm, dps, *_, L = run
    return flow.init_state(bm, dps, log_capacity=L)


def _assert_same(a, b):
    assert a.geometry == b.geometry
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b), strict=True):
        x, y = np.asarray(x), np.asarray(y)
        assert x.dtype == y.dtype and x.shape == y.shape
        assert x.tobytes() == y.tobytes()  # bit for bit (NaN payloads included)


def _names(folder):
    return sorted(os.listdir(folder))


def test_round_trip_is_bit_for_bit_and_the_runner_format(run, tmp_path):
    half = run[6]
    path = tmp_path / "half.jxc"
    flow.save_checkpoint(path, half)
    assert _names(tmp_path) == ["half.jxc"]  # no temporary file left
    _assert_same(flow.load_checkpoint(path, _like(run)), half)
    # the runner's layout, read independently of the loader
    raw = path.read_bytes()
    M = _checkpoint_file.MAGIC
    assert raw.startswith(M) and hashlib.sha256(raw[:-32]).digest() == raw[-32:]
    (n,) = struct.unpack("<Q", raw[len(M) : len(M) + 8])
    h = json.loads(raw[len(M) + 8 : len(M) + 8 + n])
    assert (h["format"], h["kind"]) == (2, "flow-state")
    assert h["geometry"]["log_capacity"] == half.geometry.log_capacity
    leaves = jax.tree.leaves(half)
    assert [x["path"] for x in h["leaves"]][:2] == [".grid", ".parcel_material"]
    assert len(raw) == len(M) + 8 + n + sum(np.asarray(x).nbytes for x in leaves) + 32


def test_resumed_run_equals_the_uninterrupted_run(run, tmp_path):
    bm, dps, sched, key, full, hist, half, L = run
    path = tmp_path / "half.jxc"
    flow.save_checkpoint(path, half)
    resumed = flow.load_checkpoint(path, _like(run))
    end, h2 = flow.simulate(bm, dps, sched[2:], P, key=key, state=resumed)
    _assert_same(end, full)
    np.testing.assert_array_equal(np.asarray(hist.tonnes)[2:], np.asarray(h2.tonnes))


def test_batch_round_trip_and_resume(run, tmp_path):
    bm, dps, sched, *_, L = run
    keys = jax.random.split(jax.random.key(1), 3)
    # the native kernel when built (the JAX ensemble's compile was 20 s of this test;
    # the checkpoint is the same pytree either way)
    ens = functools.partial(flow.simulate_ensemble, backend="auto")
    full, _ = ens(bm, dps, sched, P, keys=keys)
    half, _ = ens(bm, dps, sched[:2], P, keys=keys)
    # the parcel tables every replicate shares are kept as one copy
    assert np.ndim(half.parcel_density) == 1 and np.ndim(half.grid) == 2
    path = tmp_path / "batch.jxc"
    flow.save_checkpoint(path, half)
    like = flow.batch_states(
        flow.init_state(bm, dps, log_capacity=half.geometry.log_capacity), 3
    )
    got = flow.load_checkpoint(path, like)
    _assert_same(got, half)
    end, _ = ens(bm, dps, sched[2:], P, keys=keys, states=got)
    for r in range(3):
        np.testing.assert_array_equal(np.asarray(end.grid[r]), np.asarray(full.grid[r]))
    # a batch is not loaded into one state, nor into a batch of another size
    one = flow.init_state(bm, dps, log_capacity=half.geometry.log_capacity)
    with pytest.raises(ValueError, match=f"{path}.*do not fit `like`"):
        flow.load_checkpoint(path, one)
    with pytest.raises(ValueError, match=f"{path}.*do not fit `like`"):
        flow.load_checkpoint(path, flow.batch_states(one, 2))


def test_a_users_file_is_never_overwritten(run, tmp_path):
    half = run[6]
    path = tmp_path / "notes.txt"
    path.write_text("my notes")
    for overwrite in (False, True):
        with pytest.raises(FileExistsError, match=str(path)):
            flow.save_checkpoint(path, half, overwrite=overwrite)
        assert path.read_text() == "my notes"
    # a folder there neither
    (tmp_path / "d").mkdir()
    with pytest.raises(FileExistsError, match="not a file"):
        flow.save_checkpoint(tmp_path / "d", half, overwrite=True)
    assert _names(tmp_path) == ["d", "notes.txt"]


def test_an_earlier_checkpoint_is_replaced_only_with_overwrite(run, tmp_path):
    bm, dps, sched, key, full, hist, half, L = run
    path = tmp_path / "c.jxc"
    flow.save_checkpoint(path, half)
    before = path.read_bytes()
    with pytest.raises(FileExistsError, match=f"{path}: exists; not overwritten"):
        flow.save_checkpoint(path, full)
    assert path.read_bytes() == before
    flow.save_checkpoint(path, full, overwrite=True)
    _assert_same(flow.load_checkpoint(path, _like(run)), full)
    assert _names(tmp_path) == ["c.jxc"]


@pytest.mark.parametrize("overwrite", [False, True])
def test_a_link_at_the_path_is_refused_and_its_target_untouched(run, tmp_path,
                                                                overwrite):  # fmt: skip
    half = run[6]
    target = tmp_path / "target.jxc"
    flow.save_checkpoint(target, half)  # even a link to a checkpoint is refused
    before = target.read_bytes()
    link = tmp_path / "link.jxc"
    link.symlink_to(target)
    with pytest.raises(FileExistsError, match=f"{link}: is a symbolic link"):
        flow.save_checkpoint(link, run[4], overwrite=overwrite)
    assert target.read_bytes() == before and link.is_symlink()
    dangling = tmp_path / "dangling.jxc"
    dangling.symlink_to(tmp_path / "nowhere")
    with pytest.raises(FileExistsError, match="symbolic link"):
        flow.save_checkpoint(dangling, half, overwrite=overwrite)
    assert not (tmp_path / "nowhere").exists()
    # and a link is not read either
    with pytest.raises(ValueError, match=f"{link}: is a symbolic link"):
        flow.load_checkpoint(link, _like(run))
    assert _names(tmp_path) == ["dangling.jxc", "link.jxc", "target.jxc"]


def _damage(raw: bytes, how: str) -> bytes:
    if how == "truncated":
        return raw[: len(raw) // 2]
    if how == "flipped byte":
        i = len(raw) - 100  # in the leaves
        return raw[:i] + bytes([raw[i] ^ 0x10]) + raw[i + 1 :]
    if how == "zero bytes":
        return b""
    if how == "random bytes":
        return np.random.default_rng(0).bytes(len(raw))
    if how == "magic only":
        return _checkpoint_file.MAGIC
    raise AssertionError(how)


@pytest.mark.parametrize(
    "how", ["truncated", "flipped byte", "zero bytes", "random bytes", "magic only"]
)
def test_a_damaged_file_is_refused_naming_it(run, tmp_path, how):
    path = tmp_path / "c.jxc"
    flow.save_checkpoint(path, run[6])
    path.write_bytes(_damage(path.read_bytes(), how))
    with pytest.raises(ValueError, match=f"^{path}: damaged checkpoint") as e:
        flow.load_checkpoint(path, _like(run))
    assert "\n" not in str(e.value)


def _rewrite(path, edit_header=None, edit_leaves=None):
    """Rewrite a checkpoint with a valid checksum after editing it: a file that
    passes the checksum and must still be refused on its contents."""
    raw = path.read_bytes()
    M = _checkpoint_file.MAGIC
    (n,) = struct.unpack("<Q", raw[len(M) : len(M) + 8])
    h = json.loads(raw[len(M) + 8 : len(M) + 8 + n])
    off, leaves = len(M) + 8 + n, []
    for spec in h["leaves"]:
        dt, shape = np.dtype(spec["dtype"]), tuple(spec["shape"])
        k = int(np.prod(shape)) * dt.itemsize
        leaves.append(np.frombuffer(raw[off : off + k], dt).reshape(shape).copy())
        off += k
    if edit_header:
        edit_header(h)
    if edit_leaves:
        edit_leaves({s["path"]: x for s, x in zip(h["leaves"], leaves, strict=True)})
    blob = json.dumps(h, sort_keys=True).encode()
    body = (
        M + struct.pack("<Q", len(blob)) + blob + b"".join(x.tobytes() for x in leaves)
    )
    path.write_bytes(body + hashlib.sha256(body).digest())


def _grid_dup(x):
    g = x[".grid"]
    m = np.flatnonzero(g >= 0)
    g[m[0]] = g[m[1]]


def _nan(x):
    x[".owed"][0] = np.nan


def _emit(x):
    x[".emit_count"][0] += 1


def _void(x):
    x[".slot_active"][:] = True


def _pad(x):
    x[".grid"][0] = 0


@pytest.mark.parametrize(
    "edit, match",
    [
        (_grid_dup, "parcels not conserved"),
        (_nan, "owed: not finite"),
        (_emit, "emit_count: does not match the log"),
        (_void, "voids in flight"),
        (_pad, "padding"),
    ],
)
def test_contents_that_are_no_flow_state_are_refused(run, tmp_path, edit, match):
    path = tmp_path / "c.jxc"
    flow.save_checkpoint(path, run[6])
    _rewrite(path, edit_leaves=edit)
    with pytest.raises(ValueError, match=f"^{path}: not a valid flow state .*{match}"):
        flow.load_checkpoint(path, _like(run))


def test_a_lost_parcel_is_refused_against_an_initial_like(run, tmp_path):
    path = tmp_path / "c.jxc"
    flow.save_checkpoint(path, run[6])

    def lose(x):  # a parcel in the grid turned into air
        g = x[".grid"]
        g[np.flatnonzero(g >= 0)[0]] = flow.AIR

    _rewrite(path, edit_leaves=lose)
    with pytest.raises(ValueError, match="neither in the grid nor in the extraction"):
        flow.load_checkpoint(path, _like(run))


def test_a_like_of_another_shape_or_problem_is_refused(run, tmp_path):
    bm, dps, *_, half, L = run
    path = tmp_path / "c.jxc"
    flow.save_checkpoint(path, half)
    # another log capacity: the arrays do not fit
    with pytest.raises(ValueError, match=f"^{path}: written for another problem "
                       r"\(geometry log_capacity"):  # fmt: skip
        flow.load_checkpoint(path, flow.init_state(bm, dps, log_capacity=L + 1))
    # the same geometry but the arrays of another shape
    _rewrite(path, edit_leaves=lambda x: None,
             edit_header=lambda h: h["leaves"][0].update(shape=[1]))  # fmt: skip
    with pytest.raises(ValueError, match=f"^{path}: .*do not fit `like` .*grid"):
        flow.load_checkpoint(path, _like(run))
    # another dtype in `like`
    flow.save_checkpoint(path, half, overwrite=True)
    like = _like(run)
    like32 = dataclasses.replace(like, owed=like.owed.astype(np.float32))
    with pytest.raises(ValueError, match=f"^{path}: .*do not fit `like` .*owed"):
        flow.load_checkpoint(path, like32)
    # other drawpoints of the same sizes
    other = dataclasses.replace(like, dp_cells=like.dp_cells[::-1])
    with pytest.raises(ValueError, match="dp_cells: not those of `like`"):
        flow.load_checkpoint(path, other)


def test_the_runner_and_the_library_refuse_each_others_files(run, tmp_path):
    ck = Checkpoint(tmp_path / "out", 1, {"periods": 3})
    ck.save([np.arange(3)], 1)
    with pytest.raises(ValueError, match=f"{ck.path}: not a flow-state checkpoint"):
        flow.load_checkpoint(ck.path, _like(run))
    # a runner checkpoint is a jaxcave checkpoint: overwrite=True replaces it
    flow.save_checkpoint(ck.path, run[6], overwrite=True)
    with pytest.raises(ValueError, match="damaged checkpoint"):
        ck.load([np.arange(3)])


def test_a_write_error_names_the_file_and_leaves_nothing(run, tmp_path, monkeypatch):
    import errno

    def full(*a, **k):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    monkeypatch.setattr(os, "fsync", full)
    path = tmp_path / "c.jxc"
    with pytest.raises(OSError, match=f"{path}: cannot write the checkpoint: No space"):
        flow.save_checkpoint(path, run[6])
    assert _names(tmp_path) == []


def test_a_missing_file_or_folder(run, tmp_path):
    with pytest.raises(FileNotFoundError, match="nope.jxc: cannot read"):
        flow.load_checkpoint(tmp_path / "nope.jxc", _like(run))
    with pytest.raises(FileNotFoundError, match="cannot write here"):
        flow.save_checkpoint(tmp_path / "no" / "c.jxc", run[6])


def test_a_grown_cave_round_trips_and_passes_the_checks(tmp_path):
    # cave growth turns solid rock into parcels: the checks allow it, against an
    # initial `like` too (the state is a reachable one)
    from jaxcave.flow import _cave as C

    nx, ny, nz = 7, 7, 14
    cave = np.zeros((nx, ny, nz), bool)
    cave[:, :, :5] = True
    bm = flow.BlockModel(np.zeros((nx, ny, nz), int), 2000.0, 0.3, cave=cave)
    dps = flow.Drawpoints(["a", "b"], [(2, 3, 0), (4, 3, 0)])
    shapes = np.zeros((3, nx, ny, nz), bool)
    for p, top in enumerate((5, 8, 11)):
        shapes[p, :, :, :top] = True
    sched = np.full((3, 2), 12 * 16.0)
    spec = C.CaveSpec(swell=1.1, repose_deg=38.0)
    key = jax.random.key(0)
    run = C.simulate_cave(bm, dps, sched, flow.FlowParams(4.0), spec, key=key,
                          shapes=shapes, progress=False)  # fmt: skip
    st = run.state
    assert int(np.sum(np.asarray(st.grid) >= 0)) + int(st.log_count) > int(cave.sum())
    path = tmp_path / "cave.jxc"
    flow.save_checkpoint(path, st)
    like = flow.init_state(bm, dps, log_capacity=st.geometry.log_capacity)
    _assert_same(flow.load_checkpoint(path, like), st)
    # and the initial state itself
    flow.save_checkpoint(path, like, overwrite=True)
    _assert_same(flow.load_checkpoint(path, like), like)
