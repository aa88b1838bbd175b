"""The batch (plan) axis across devices.

On a CPU, XLA runs one program on one core; exposing each core as a host
device lets a batch be split across them. Call :func:`use_host_cores`
before JAX starts its backend (the CLI and the benchmarks do), then batched
rollouts split their batch axis over ``jax.devices()`` by themselves.

The split is explicit (:func:`over_batch`, ``jax.shard_map``): every device
runs the single-device program on its block of rollouts. Left to the SPMD
partitioner (inputs placed with :func:`shard_batch` and one ``jit``), an op
it cannot split along the batch, such as ``lax.top_k`` over candidates, was
computed whole on every device after an all-gather at every step (rover6 on
hills, batch 1024: 0.51 M rollout-steps/s against 0.74 M explicit).

A rollout's numbers must not depend on how many others run beside it.
XLA CPU vectorizes the innermost (batch) axis, and LLVM contracts
multiply-adds into fused multiply-adds (FMA, AVX2 and up) differently when
a loop of a few lanes is fully unrolled and packed across operations than
when it is vectorized lane by lane: blocks of 2, 4 or 8 rollouts gave
other bits than the same rollouts in a block of 512 on an AVX-512 Xeon.
:func:`padded_batch` rounds every device's block up to a whole number of
:data:`LANES`, so every block runs the same lane-by-lane code.
"""

from __future__ import annotations

import functools
import os
import re

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

__all__ = [
    "LANES",
    "backends_started",
    "batch_sharding",
    "over_batch",
    "padded_batch",
    "shard_batch",
    "use_host_cores",
]

_FLAG = "--xla_force_host_platform_device_count"

LANES = 16
"""Rollouts per vector block: 16 float32 (or 2 x 8 float64) fill one 512-bit register, the widest x86 has."""


def padded_batch(batch: int, devices: int | None = None) -> int:
    """The batch a program runs for ``batch`` rollouts: a whole number of :data:`LANES` per device.

    ``devices`` defaults to ``len(jax.devices())``. Rollouts beyond ``batch``
    are padding whose results are dropped; with them, a rollout's bits are
    the same in a chunk of 1 as in a chunk of 4,096 (see the module's doc).
    """
    if batch < 1:
        raise ValueError(f"a batch holds at least one rollout, got {batch}")
    step = LANES * (devices or len(jax.devices()))
    return -(-int(batch) // step) * step


def use_host_cores(count: int | None = None) -> int:
    """Expose ``count`` CPU cores (default: all) as JAX host devices.

    Must run before JAX initialises its backend; afterwards it only reports
    the devices JAX already has. Returns the number of devices that will be used.
    """
    count = count or os.cpu_count() or 1
    if backends_started():
        return len(jax.devices())
    flags = os.environ.get("XLA_FLAGS", "")
    if _FLAG not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {_FLAG}={count}".strip()
    else:
        found = re.search(_FLAG + r"=(\d+)", flags)
        count = int(found.group(1)) if found else count
    return count


def backends_started() -> bool:
    """Whether JAX has started its backends (after which ``XLA_FLAGS`` no longer takes effect).

    The one use of a JAX internal in physplan: no public API tells this without
    starting the backends itself (``jax.devices()``, ``jax.extend.backend.backends()``
    do; a public check is requested in jax-ml/jax#23320, open as of jax 0.10.2).
    Should the internal move, the answer is "not started", so the flag is still
    set and only a late call goes unreported.
    """
    try:
        from jax._src import xla_bridge  # noqa: PLC2701 (see the docstring)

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


def _mesh():
    return Mesh(np.array(jax.devices()), ("batch",))


def _map_axes(f, axes, tree):
    """``f(axis, leaf)`` over ``tree``, ``axes`` a prefix of it (ints or ``None``, as ``vmap``'s)."""
    return jax.tree_util.tree_map(
        lambda axis, sub: jax.tree_util.tree_map(lambda leaf: f(axis, leaf), sub),
        axes,
        tree,
        is_leaf=lambda a: a is None,
    )


def _spec(axis):
    return PartitionSpec() if axis is None else PartitionSpec("batch")


def over_batch(fn, in_axes=0, out_axes=0):
    """``fn`` run on blocks of its batch axis, one block per device (``jax.shard_map``).

    ``fn`` must treat rollouts independently (no sum or sort across the
    batch). ``in_axes`` (one per positional argument, or one for all) and
    ``out_axes`` give the batch axis of each argument and result, as
    ``jax.vmap``'s do: an int (negative counts from the end) or ``None``
    (the same for every rollout; an output with ``None`` is taken from the
    first device). With one device, or a batch the device count does not
    divide, ``fn`` runs as it is. Traceable: use it inside ``jit`` and ``grad``.
    """

    @functools.wraps(fn)
    def wrapped(*args):
        axes = in_axes if isinstance(in_axes, (tuple, list)) else (in_axes,) * len(args)
        axes = tuple(axes)
        if len(axes) != len(args):
            raise ValueError(f"in_axes has {len(axes)} entries for {len(args)} arguments")
        sizes = set()
        _map_axes(lambda a, x: sizes.add(np.shape(x)[a]) if a is not None else None, axes, args)
        if len(sizes) != 1:
            raise ValueError(f"over_batch needs one batch size across the batched arguments, got {sorted(sizes)}")
        n = len(jax.devices())
        if n < 2 or sizes.pop() % n:
            return fn(*args)
        front = _map_axes(lambda a, x: x if a is None else jnp.moveaxis(x, a, 0), axes, args)

        def block(*blocks):
            out = fn(*_map_axes(lambda a, x: x if a is None else jnp.moveaxis(x, 0, a), axes, blocks))
            return _map_axes(lambda a, y: y if a is None else jnp.moveaxis(y, a, 0), out_axes, out)

        specs_in = tuple(jax.tree_util.tree_map(_spec, a, is_leaf=lambda v: v is None) for a in axes)
        specs_out = jax.tree_util.tree_map(_spec, out_axes, is_leaf=lambda v: v is None)
        run = jax.shard_map(block, mesh=_mesh(), in_specs=specs_in, out_specs=specs_out, check_vma=False)
        return _map_axes(lambda a, y: y if a is None else jnp.moveaxis(y, 0, a), out_axes, run(*front))

    return wrapped
