"""Device meshes and sharding: the one place that lays batches over devices.

Everything batched in jaxavoid has one leading *scenario* axis; it is split over a one-dimensional mesh of the
devices (axis name ``"scenarios"``), and everything else (parameters, optimiser state) is replicated. Results do
not depend on the device count: batches are padded to a multiple of it and the padding is dropped again.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

SCENARIO_AXIS = "scenarios"


def device_list(devices=None) -> list:
    """``devices`` as a list, default every device of ``jax.devices()``."""
    return list(jax.devices() if devices is None else devices)


def scenario_mesh(devices=None) -> Mesh:
    """A one-dimensional mesh of ``devices`` whose only axis is the scenario axis."""
    return Mesh(np.asarray(device_list(devices)), (SCENARIO_AXIS,))


def shard_leading(tree, devices=None):
    """Split the leading axis of every leaf of ``tree`` over ``devices``; on one device ``tree`` is unchanged.
    The leading axis must be a multiple of the device count (see :func:`pad_to_devices`)."""
    devices = device_list(devices)
    if len(devices) == 1:
        return tree
    return jax.device_put(tree, NamedSharding(scenario_mesh(devices), PartitionSpec(SCENARIO_AXIS)))


def replicate(tree, devices=None):
    """Put ``tree`` on every device of ``devices`` (unchanged on one device), so that a sharded computation's
    replicated outputs and these inputs agree and a second call does not compile again."""
    devices = device_list(devices)
    if len(devices) == 1:
        return tree
    return jax.device_put(tree, NamedSharding(scenario_mesh(devices), PartitionSpec()))


def pad_to_devices(tree, count: int, devices=None):
    """Pad the leading axis (``count`` rows) of every leaf to a multiple of the device count with copies of the
    last row. Returns (padded tree, padded count)."""
    size = len(device_list(devices))
    padded = -(-count // size) * size
    if padded != count:
        tree = jax.tree_util.tree_map(lambda x: jnp.concatenate([x, jnp.repeat(x[-1:], padded - count, axis=0)]),
                                      tree)
    return tree, padded


def gather_rows(tree, count: int, axis: int, devices=None):
    """Rows ``:count`` along ``axis`` of every leaf, gathered onto the first device first.

    Slicing a sharded array to a length the devices do not divide compiles one small cross-device program per
    leaf, and on the CPU such collective programs, queued behind other sharded work, can deadlock the device
    threads. A copy onto one device is not a collective."""
    gathered = jax.device_put(tree, device_list(devices)[0])
    return jax.tree_util.tree_map(lambda x: jax.lax.slice_in_dim(x, 0, count, axis=axis), gathered)


def map_rows(function, rows, shared, devices=None):
    """``function(rows, shared)`` with the leading axis of every leaf of ``rows`` split over ``devices``
    (``jax.shard_map`` over :func:`scenario_mesh`): each device runs ``function`` on its own rows, with ``shared``
    whole on every device, and no device waits on another. The results' leaves have the rows' leading axis.
    On one device it is ``function(rows, shared)`` itself. Traceable; the row count must be a multiple of the
    device count (:func:`pad_to_devices`).

    For independent work that is too small to keep both cores of a CPU busy through XLA's own threads: PPO's
    training runs (one per seed and reward setting), measured 1.47× the env steps/s of the same two runs on one
    device (``sweeps/rl_throughput.py``)."""
    devices = device_list(devices)
    if len(devices) == 1:
        return function(rows, shared)
    axis = PartitionSpec(SCENARIO_AXIS)
    # check_vma=False: scans inside ``function`` start from constants that no device varies, and the rows make
    # their carries vary; each device's program is the plain function of its rows, so nothing needs the check.
    return jax.shard_map(function, mesh=scenario_mesh(devices), in_specs=(axis, PartitionSpec()), out_specs=axis,
                         check_vma=False)(rows, shared)
