"""The batch (plan) axis across devices, with JAX's own sharding.

On a CPU, XLA runs one program on one core; exposing each core as a host
device lets ``jax.sharding`` split a batch across them. Call
:func:`use_host_cores` before JAX starts its backend (the CLI and the
benchmarks do), then batched rollouts shard their batch axis over
``jax.devices()`` by themselves.
"""

from __future__ import annotations

import os
import re

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = ["batch_sharding", "shard_batch", "use_host_cores"]

_FLAG = "--xla_force_host_platform_device_count"


def use_host_cores(count: int | None = None) -> int:
    """Expose ``count`` CPU cores (default: all) as JAX host devices.

    Must run before JAX initialises its backend; afterwards it only reports
    the devices JAX already has. Returns the number of devices that will be used.
    """
    count = count or os.cpu_count() or 1
    if _backends_started():
        return len(jax.devices())
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={count}".strip()
    else:
        found = re.search(_FLAG + r"=(\d+)", flags)
        count = int(found.group(1)) if found else count
    return count


def _backends_started() -> bool:
    try:
        from jax._src import xla_bridge  # no public API tells this

        return bool(xla_bridge.backends_are_initialized())
    except (ImportError, AttributeError):
        return False


def batch_sharding(batch: int):
    """A sharding that splits a leading batch axis over all devices, or ``None``.

    ``None`` when there is one device or ``batch`` does not divide evenly.
    """
    devices = jax.devices()
    if len(devices) < 2 or batch % len(devices):
        return None
    return NamedSharding(Mesh(np.array(devices), ("batch",)), PartitionSpec("batch"))


def shard_batch(tree, batch: int):
    """Place every leaf with leading axis ``batch`` split over the devices.

    Leaves without that leading axis are left alone (replicated by ``jit``);
    traced values (inside ``jit``/``grad``) are returned unchanged.
    """
    sharding = batch_sharding(batch)
    if sharding is None:
        return tree

    def put(leaf):
        if isinstance(leaf, jax.core.Tracer) or np.ndim(leaf) == 0 or np.shape(leaf)[0] != batch:
            return leaf
        return jax.device_put(leaf, sharding)

    return jax.tree_util.tree_map(put, tree)
