"""The native kernel of the generalized obstacles (the planar train's contact) against the XLA path it replaces.

The train of ``examples/corridor_train.toml``, float32, pulled by a constant force on its lead cart from poses
around the corner, into the inner rock and the channel's walls: its hull balls press the obstacle balls through
the 1,000 steps. The kernel rounds as XLA CPU's program of the buttress law does (the hardware ``rsqrt`` estimate
and one Newton step, FMAs where LLVM contracts them; see ``mass_net/kernels/obstacles.cc``), so on an x86 CPU with
AVX2 and FMA its forces are XLA's to the bit, and a rollout's positions after 1,000 steps too: the tolerances
(1e-5 of the forces' scale, 1e-5 relative on the positions) are float32's, for machines where the kernel's
scalar code runs. A rollout's bits do not depend on its batch.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mass_net import batch_rollout, native
from planning import scenario
from planning.world import build_world

pytestmark = pytest.mark.skipif(not native.available(), reason=f"native kernel unavailable: {native.reason()}")

SCENARIO = Path(__file__).resolve().parents[1] / "examples" / "corridor_train.toml"
PULL = 150.0  # N on each of the lead cart's two pull masses (the targets' max_force is 120 N)


@pytest.fixture(scope="module")
def worlds():
    scn = scenario.load(SCENARIO)
    return {
        flag: build_world(dataclasses.replace(scn, sim=dataclasses.replace(scn.sim, native_contact=flag)))
        for flag in (False, True)
    }


def _starts(world, batch, seed=0):
    """``(positions (batch, n, 2), external force (batch, n, 2))``: the train turned and moved about the corner,
    at rest, its lead cart pulled towards the rock or a wall."""
    rng = np.random.default_rng(seed)
    x0 = np.asarray(world.start, np.float64)
    ref = x0[np.asarray(world.vehicle.reference)].mean(0)
    pos = np.empty((batch, *x0.shape))
    ext = np.zeros((batch, *x0.shape))
    pull = np.asarray(world.vehicle.pull)
    for i in range(batch):
        heading = rng.uniform(0.0, 0.5 * np.pi)
        c, s = np.cos(heading), np.sin(heading)
        centre = np.array([rng.uniform(2.0, 4.0), rng.uniform(-0.2, 0.2)])
        pos[i] = (x0 - ref) @ np.array([[c, -s], [s, c]]).T + centre
        aim = rng.uniform(0.0, 0.6 * np.pi)
        ext[i, pull] = PULL * np.array([np.cos(aim), np.sin(aim)])
    return jnp.asarray(pos, jnp.float32), jnp.asarray(ext, jnp.float32)


@pytest.fixture(scope="module")
def rollouts(worlds):
    """Both paths' states after 1,000 steps from 48 starts, and the native path's first 16 alone."""
    pos, ext = _starts(worlds[False], 48)
    out = {}
    for flag in (False, True):
        w = worlds[flag]
        state = w.integ.init(pos)
        out[flag] = batch_rollout(w.integ, state, w.net.params, 1000, every=1000, external=ext, external_axis=0)[0]
    w = worlds[True]
    out["alone"] = batch_rollout(
        w.integ, w.integ.init(pos[:16]), w.net.params, 1000, every=1000, external=ext[:16], external_axis=0
    )[0]
    return out


def test_the_kernel_runs_where_it_can_and_the_xla_path_elsewhere(worlds):
    x = jnp.zeros((2, 28, 16), jnp.float32)
    assert worlds[True].obstacles.runs_native(x) and not worlds[False].obstacles.runs_native(x)
    assert not worlds[True].obstacles.runs_native(np.zeros((2, 28, 16)))  # float64: the XLA path
    bound = worlds[True].bind(worlds[True].parameters())  # the evaluator's world: its numbers as data
    assert bound.obstacles.runs_native(x)


@pytest.fixture(scope="module")
def pressed(worlds, rollouts):
    """Kernel positions and velocities of the XLA path's 48 rollouts after the 1,000 steps: pressed, moving."""
    integ = worlds[False].integ
    ks = integ.kernel_state(rollouts[False])
    return ks.position, integ.kernel_velocity(ks)


def test_forces_match_the_xla_path_from_the_same_states(worlds, pressed):
    x, v = pressed
    (fx_a, fy_a), flags_a = jax.jit(worlds[False].obstacles.forces)(x, v)
    (fx_b, fy_b), flags_b = jax.jit(worlds[True].obstacles.forces)(x, v)
    a, b = np.stack([fx_a, fy_a]), np.stack([fx_b, fy_b])
    scale = float(np.max(np.abs(a)))
    assert scale > 100.0 and np.count_nonzero(a) > 20  # the hull presses the obstacles: real contact forces
    assert float(np.max(np.abs(b - a))) <= 1e-5 * scale
    np.testing.assert_array_equal(np.asarray(flags_b), np.asarray(flags_a))


def test_positions_after_1000_steps_match_and_the_bits_do_not_depend_on_the_batch(rollouts):
    a, b = np.asarray(rollouts[False].position), np.asarray(rollouts[True].position)
    assert np.max(np.abs(b - a)) <= 1e-5 * np.max(np.abs(a))
    np.testing.assert_array_equal(np.asarray(rollouts[True].flags), np.asarray(rollouts[False].flags))
    # 16 rollouts, a block of 16 lanes (a batch of whole lanes, parallel.LANES: the XLA path's own batch
    # invariance holds for those)
    np.testing.assert_array_equal(np.asarray(rollouts["alone"].position), b[:16])


def test_the_gradient_is_the_xla_paths(worlds, pressed):
    """The kernel's VJP is the XLA path's: the gradient of a weighted sum of the hull forces, from pressed
    states, within 1e-4 of its scale on both paths."""
    x, v = (a[..., :16] for a in pressed)
    weights = jnp.asarray(np.random.default_rng(1).standard_normal((2, 16, 1)), jnp.float32)

    def loss(x, v, obstacles):
        (fx, fy), _ = obstacles.forces(x, v)
        return jnp.sum(weights * jnp.stack([fx, fy]))

    grads = {
        flag: jax.jit(jax.grad(loss, argnums=(0, 1)), static_argnums=2)(x, v, worlds[flag].obstacles)
        for flag in (False, True)
    }
    for g_nat, g_xla in zip(grads[True], grads[False]):
        scale = float(jnp.max(jnp.abs(g_xla)))
        assert scale > 0 and np.all(np.isfinite(np.asarray(g_nat)))
        assert float(jnp.max(jnp.abs(g_nat - g_xla))) <= 1e-4 * scale
