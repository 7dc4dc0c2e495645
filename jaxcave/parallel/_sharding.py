"""Replicate ensembles sharded across devices (and hosts) with JAX's own sharding.

A Monte Carlo ensemble is ``vmap`` of a one-replicate function over a batch of keys.
:func:`sharded_vmap` runs the same function with the key batch split over a 1-D device
mesh (axis ``"replicate"``) through ``jax.shard_map``: each device runs ``vmap`` on its
own slice, with no communication, and the outputs come back as one array sharded the
same way. Every replicate depends only on its own key, so random draws and discrete
results (cell moves, markers, counts) are identical to the unsharded ``vmap``; floating
point results agree to the last bit or two, because XLA may vectorise a batch of 2 on
each device differently from a batch of 8 on one (measured: 1e-16 relative).

Across hosts, call ``jax.distributed.initialize()`` first: ``jax.devices()`` then lists
every device of the job, the mesh spans them all, and the global key batch is assembled
from per-host pieces with ``jax.make_array_from_callback`` (each host builds the full
batch of keys from the same seed, so nothing random crosses the network).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

#: The mesh axis name for replicates.
REPLICATE_AXIS = "replicate"


def replicate_mesh(devices: Sequence[jax.Device] | None = None) -> Mesh:
    """A 1-D mesh, axis ``replicate``, over ``devices`` (default: all in the job)."""
    devices = jax.devices() if devices is None else list(devices)
    if not devices:
        raise ValueError("devices: expected at least one device, got none")
    return Mesh(np.asarray(devices), (REPLICATE_AXIS,))


def _is_key(x) -> bool:
    return isinstance(x, jax.Array) and jnp.issubdtype(x.dtype, jax.dtypes.prng_key)


def _global_batch(x, sharding: NamedSharding) -> jax.Array:
    """``x`` as a global array laid out by ``sharding`` (each host fills its shards)."""
    if _is_key(x):
        impl = jax.random.key_impl(x)
        data = _global_batch(jax.random.key_data(x), sharding)
        return jax.random.wrap_key_data(data, impl=impl)
    host = np.asarray(jax.device_get(x))
    return jax.make_array_from_callback(host.shape, sharding, lambda idx: host[idx])


def pad_batch(keys: jax.Array, n_devices: int) -> tuple[jax.Array, int]:
    """``keys`` padded to a multiple of ``n_devices`` by repeating its first
    entries; returns the padded batch and the number of entries added."""
    n = keys.shape[0]
    pad = (-n) % n_devices
    if pad:
        reps = -(-pad // n)
        keys = jnp.concatenate([keys] * (reps + 1))[: n + pad]
    return keys, pad


def sharded_vmap(
    fn: Callable,
    *,
    mesh: Mesh | None = None,
) -> Callable:
    """Shard ``vmap(fn)`` over its first argument's leading (replicate) axis.

    Args:
        fn: ``fn(key, *args) -> pytree`` for one replicate; ``args`` are shared by all
            replicates (replicated on every device).
        mesh: a 1-D mesh with axis ``"replicate"`` (default :func:`replicate_mesh`).

    Returns:
        ``run(keys, *args)`` where ``keys`` has a leading axis of n replicates; returns
        the pytree of outputs with leading axis n, equal to ``jax.vmap(fn,
        in_axes=(0,) + (None,) * len(args))(keys, *args)``. When n is not a multiple
        of the number of devices, the batch is padded by repeating its first keys and
        the padding is dropped from the outputs.
    """

    def run(keys, *args):
        m = replicate_mesh() if mesh is None else mesh
        if m.axis_names != (REPLICATE_AXIS,):
            raise ValueError(
                f"mesh: expected one axis named {REPLICATE_AXIS!r}, got {m.axis_names}"
            )
        n = keys.shape[0]
        if n < 1:
            raise ValueError(
                f"keys: expected at least one replicate, got shape {keys.shape}"
            )
        keys, pad = pad_batch(keys, m.devices.size)
        batch = NamedSharding(m, PartitionSpec(REPLICATE_AXIS))
        keys = _global_batch(keys, batch)
        body = jax.vmap(fn, in_axes=(0,) + (None,) * len(args))
        sharded = jax.shard_map(
            body,
            mesh=m,
            in_specs=(PartitionSpec(REPLICATE_AXIS),) + (PartitionSpec(),) * len(args),
            out_specs=PartitionSpec(REPLICATE_AXIS),
            check_vma=False,
        )
        out = jax.jit(sharded)(keys, *args)
        return jax.tree_util.tree_map(lambda x: x[:n], out) if pad else out

    return run
