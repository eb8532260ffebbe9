r"""Data-parallel execution over all local JAX devices with :mod:`jax.sharding`.

Batches (points, failure states) are independent, so the batch axis is split over a 1-D device
mesh named ``"batch"`` and every jitted, vmapped kernel runs unchanged: XLA propagates the
input sharding through the elementwise kernel and each device computes its slice. On one device
this is a no-op. On CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` (set before JAX
starts) makes N host devices, which is also how the tests exercise this path. On several GPUs
the same code shards over them; on several hosts, call ``jax.distributed.initialize()`` first
and pass a mesh over ``jax.devices()`` (each process then feeds its local shard).
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["batch_mesh", "shard_batch", "pad_to"]


def batch_mesh(devices: list | None = None) -> Mesh:
    """A 1-D mesh ``("batch",)`` over ``devices`` (default: all local devices)."""
    devs = jax.local_devices() if devices is None else devices
    return Mesh(np.asarray(devs), ("batch",))


def pad_to(n: int, multiple: int) -> int:
    """Smallest multiple of ``multiple`` that is >= ``n``."""
    return -(-n // multiple) * multiple


def shard_batch(tree: Any, mesh: Mesh | None = None) -> tuple[Any, int]:
    r"""Pad the leading axis of every array leaf to a multiple of the device count (repeating
    the last row, so padded samples are valid inputs) and place it sharded over the mesh.

    Returns ``(sharded_tree, n)`` with ``n`` the original length: slice results ``[:n]``.
    """
    mesh = batch_mesh() if mesh is None else mesh
    leaves = jax.tree_util.tree_leaves(tree)
    n = leaves[0].shape[0]
    size = pad_to(n, mesh.devices.size)
    sharding = NamedSharding(mesh, PartitionSpec("batch"))

    def place(x):
        x = jnp.asarray(x)
        if size != n:
            x = jnp.concatenate([x, jnp.repeat(x[-1:], size - n, axis=0)])
        return jax.device_put(x, sharding)

    return jax.tree_util.tree_map(place, tree), n
