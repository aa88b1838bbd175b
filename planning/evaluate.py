"""Batch plan evaluation: thousands of target placements rolled out as one program.

:func:`rollout_plans` is the compiled kernel: the world's integrator, with the
physical targets' pull as the external force of every step, the metric
accumulators (:class:`~planning.metrics.Monitor`) and the target switching
sampled every ``sim.sample_steps`` steps, the batch axis innermost (the
layout ``mass_net`` measured fastest on a CPU) and sharded over the devices.

:class:`Evaluator` streams placements through it in fixed-size chunks (the
last one padded, so one compiled program serves them all) and returns one
metrics dict per plan. The command line (:mod:`planning.cli`) adds the
files, the progress bar and resuming on top.
"""

from __future__ import annotations

import time
from functools import partial

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mass_net import network as network_lib
from mass_net import parallel
from mass_net.integrate import _kernel_params, _to_kernel
from planning import targets as targets_lib
from planning.metrics import Monitor, _mean_rows

__all__ = ["Evaluator", "PlanRecords", "rollout_plans"]


class PlanRecords:
    """Recorded vehicle positions of a batch of plans.

    Attributes:
      time: ``(n_records,)`` s.
      positions: ``(batch, n_records, n_vehicle_masses, dim)`` m, the vehicle's masses in order.
      masses: indices of those masses in the network.
    """

    def __init__(self, time, positions, masses):
        self.time = np.asarray(time)
        self.positions = np.asarray(positions)
        self.masses = np.asarray(masses)


def _pull_external(world, placements_k, weights, x, v):
    """External force ``(dim, n, *batch)`` of the active targets on the vehicle's pull masses (N)."""
    ref = _mean_rows(x, world.vehicle.reference)
    vref = _mean_rows(v, world.vehicle.reference)
    fx, fy = targets_lib.pull_force(world.targets, placements_k, weights, ref[:2], vref[:2])
    return _spread_pull(world, fx, fy, x)


def _spread_pull(world, fx, fy, x):
    """A horizontal force ``(fx, fy)`` on the reference point, shared by the pull masses: ``(dim, n, *batch)``."""
    pull = np.asarray(world.vehicle.pull)
    share = 1.0 / len(pull)
    rows = [fx * share, fy * share] + [jnp.zeros_like(fx)] * (x.shape[0] - 2)
    per_mass = jnp.broadcast_to(jnp.stack(rows)[:, None], (x.shape[0], len(pull), *fx.shape))
    return network_lib.row_scatter(pull, x.shape[1])(per_mass)


def rollout_plans(world, start, placements, *, n_samples, record_every=None, checkpoint=False):
    """Run a batch of plans (traceable; jit it with the static arguments).

    Args:
      world: the :class:`~planning.world.World` (static).
      start: ``(batch, n_masses, dim)`` start positions (m), at rest.
      placements: ``(batch, n_subgoals, 2)`` target placements (m).
      n_samples: samples of ``sim.sample_steps`` steps each (static).
      record_every: record the vehicle's positions every this many samples (static), or ``None``.
      checkpoint: rematerialise each sample's steps in a gradient (memory like the number of samples).

    Returns:
      ``(carry, acc, records)``: the final integrator carry ``(x, d, step,
      first_bad_step, flags)`` in the kernel layout (``Verlet.kernel_step``), the metric accumulators,
      and ``(n_records, dim, n_vehicle, batch)`` positions or ``None``.
    """
    integ = world.integ
    mon = Monitor(world)
    steps = world.scenario.sim.sample_steps
    x = _to_kernel(start)
    carry = integ.kernel_init(x)
    pk = _kernel_params(world.net.params, None, x.ndim - 2)
    placements_k = jnp.moveaxis(placements, 0, -1)  # (S, 2, *batch)
    acc = mon.init(x)

    def one_step(c, weights):
        ext = _pull_external(world, placements_k, weights, c[0], integ.kernel_velocity(c))
        return integ.kernel_step(c, pk, ext)

    def sample(state, _):
        c, a = state
        weights = targets_lib.mixture(a["q"])
        c = lax.scan(lambda cc, _: (one_step(cc, weights), None), c, None, length=steps)[0]
        a = mon.update(a, c[0], integ.kernel_velocity(c))
        return (c, a), None

    if checkpoint:
        sample = jax.checkpoint(sample)
    vehicle = np.asarray(world.vehicle.masses)
    if record_every is None:
        (carry, acc), _ = lax.scan(sample, (carry, acc), None, length=n_samples)
        return carry, acc, None

    def record(state, _):
        state = lax.scan(sample, state, None, length=record_every)[0]
        return state, jnp.take(state[0][0], vehicle, axis=1)

    n_records = n_samples // record_every
    (carry, acc), recs = lax.scan(record, (carry, acc), None, length=n_records)
    rest = n_samples - n_records * record_every
    if rest:
        (carry, acc), _ = lax.scan(sample, (carry, acc), None, length=rest)
    return carry, acc, recs


@partial(jax.jit, static_argnames=("world", "n_samples", "record_every"))
def _run(world, start, placements, n_samples, record_every):
    def block(start, placements):
        carry, acc, recs = rollout_plans(world, start, placements, n_samples=n_samples, record_every=record_every)
        x, _, _, bad, flags = carry
        return x, bad, flags, acc, recs

    # one block of plans per device (mass_net.parallel.over_batch); results keep the kernel layout
    acc_axes = Monitor(world).batch_axes(_to_kernel(start[:1]))
    out_axes = (-1, 0, 0, acc_axes, -1)
    return parallel.over_batch(block, in_axes=0, out_axes=out_axes)(start, placements)


class Evaluator:
    """Evaluate batches of placements of one world.

    A plan's metrics are bitwise the same whatever the chunk it ran in, its
    position there and the number of devices: the compiled program runs
    ``lanes`` rollouts, ``batch_size`` rounded up to a whole number of
    :data:`mass_net.parallel.LANES` per device, the rest padding.

    Args:
      world: the :class:`~planning.world.World` (exact laws for evaluation).
      batch_size: plans per chunk (at least 1).
      record_every: seconds between recorded frames of the vehicle (``None``: no records).
    """

    def __init__(self, world, *, batch_size=256, record_every=None):
        self.world = world
        self.batch_size = max(1, int(batch_size))
        self.lanes = parallel.padded_batch(self.batch_size)
        sim = world.scenario.sim
        self.n_samples = max(1, sim.steps // sim.sample_steps)
        self.sample_dt = sim.sample_steps * sim.dt
        self.record_every = None
        if record_every is not None:
            self.record_every = max(1, int(round(record_every / self.sample_dt)))
        self.compile_s = None
        self._compiled = None
        self.monitor = Monitor(world)

    @property
    def simulated_seconds(self) -> float:
        """Seconds simulated per plan (whole samples)."""
        return self.n_samples * self.sample_dt

    def memory_estimate(self) -> int:
        """Bytes a chunk holds beyond the compiled program: state, accumulators, records."""
        w = self.world
        item = np.dtype(w.dtype).itemsize
        state = 4 * w.net.n_masses * w.dim * item
        records = 0
        if self.record_every:
            records = (self.n_samples // self.record_every) * len(w.vehicle.masses) * w.dim * item
        return self.lanes * (state + records + 64 * item)

    def chunk(self, placements):
        """Metrics (list of dicts) and records of up to ``batch_size`` placements ``(k, n_subgoals, 2)``."""
        placements = np.asarray(placements, np.float64)
        k = placements.shape[0]
        if not 0 < k <= self.batch_size:
            raise ValueError(f"a chunk holds 1 to {self.batch_size} placements, got {k}")
        padded = np.concatenate([placements, np.repeat(placements[-1:], self.lanes - k, axis=0)])
        dtype = self.world.dtype
        start = np.broadcast_to(self.world.start, (self.lanes, *self.world.start.shape))
        start = parallel.shard_batch(jnp.asarray(start, dtype), self.lanes)
        pl = parallel.shard_batch(jnp.asarray(padded, dtype), self.lanes)
        if self._compiled is None:
            t0 = time.perf_counter()
            self._compiled = _run.lower(self.world, start, pl, self.n_samples, self.record_every).compile()
            self.compile_s = time.perf_counter() - t0
        x, bad, flags, acc, recs = jax.block_until_ready(self._compiled(start, pl))
        metrics = self.monitor.finalize(acc, x, bad, flags, self.world.dt)[:k]
        for m, p in zip(metrics, placements):
            m["placement"] = p.tolist()
        records = None
        if recs is not None:
            pos = np.transpose(np.asarray(recs), (3, 0, 2, 1))[:k]  # (k, R, n_v, dim)
            times = (np.arange(pos.shape[1]) + 1) * self.record_every * self.sample_dt
            records = PlanRecords(times, pos, self.world.vehicle.masses)
        return metrics, records

    def evaluate(self, placements, *, progress=None):
        """Metrics of every placement ``(n_plans, n_subgoals, 2)``, in order; ``progress(n_done)`` per chunk."""
        placements = np.asarray(placements, np.float64)
        out, recs = [], []
        for lo in range(0, placements.shape[0], self.batch_size):
            metrics, records = self.chunk(placements[lo : lo + self.batch_size])
            out += metrics
            recs.append(records)
            if progress is not None:
                progress(len(out))
        return out, recs
