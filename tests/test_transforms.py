"""Rollouts under jit, vmap, grad and checkpoint; dtypes; divergence flags."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mass_net import NetworkBuilder, batch_rollout, integrate, rollout, verlet
from tests.helpers import assert_trees_close, counting_compiles
from tests.worlds import mixed_world

GRAVITY = (0.0, 0.0, -9.81)


def _start(sim, net, seed=1, scale=0.05):
    rng = np.random.default_rng(seed)
    v = scale * rng.normal(size=net.positions.shape)
    return sim.init(net.positions, v)


def test_jit_equals_eager(x64):
    net = mixed_world()
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY, drag=0.1)
    state = _start(sim, net)
    final, traj = rollout(sim, state, net.params, 40, every=10)
    eager = state
    frames = []
    with jax.disable_jit():
        for n in range(40):
            eager = sim.step(eager, net.params)
            if (n + 1) % 10 == 0:
                frames.append(eager.position)
    assert_trees_close(final, eager, rtol=1e-12, atol=1e-12)
    assert_trees_close(traj.position, jnp.stack(frames), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("layout", ["batch_inner", "vmap"])
def test_batch_equals_python_loop(layout, x64):
    net = mixed_world()
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY)
    batch = 6
    states = [_start(sim, net, seed=s) for s in range(batch)]
    stiffness = jnp.linspace(1e3, 3e3, batch)
    params = [
        net.params.replace(
            links={
                **net.params.links,
                "frame": {**net.params.links["frame"], "stiffness": s * jnp.ones(net.topology.group("frame").n_links)},
            }
        )
        for s in stiffness
    ]
    stack = lambda trees: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *trees)  # noqa: E731
    final, traj = batch_rollout(sim, stack(states), stack(params), 300, every=50, params_axis=0, layout=layout)
    for i in range(batch):
        f_i, t_i = rollout(sim, states[i], params[i], 300, every=50)
        assert_trees_close(jax.tree_util.tree_map(lambda a: a[i], final), f_i, rtol=1e-12, atol=1e-12)
        assert_trees_close(traj.position[i], t_i.position, rtol=1e-12, atol=1e-12)
    assert traj.position.shape == (batch, 6, net.n_masses, 3)


def test_batch_layouts_and_sharding_agree_in_float32():
    net = mixed_world(dtype=jnp.float32)
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY)
    states = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *[_start(sim, net, seed=s) for s in range(8)])
    inner, _ = batch_rollout(sim, states, net.params, 500, layout="batch_inner")
    mapped, _ = batch_rollout(sim, states, net.params, 500, layout="vmap")
    single, _ = batch_rollout(sim, states, net.params, 500, shard=False)
    assert inner.position.dtype == jnp.float32
    # float32 round-off, amplified over 500 steps of contacts: 1e-4 m
    assert_trees_close(inner, mapped, atol=1e-4)
    assert_trees_close(inner, single, atol=1e-4)
    if len(jax.devices()) > 1:
        assert len(inner.position.sharding.device_set) == len(jax.devices())


def test_over_batch_runs_blocks_per_device_and_keeps_the_axes():
    from mass_net import parallel

    blocks = []

    def fn(a, b, c):  # a (B, 3), b shared (3,), c (4, B)
        blocks.append(a.shape[0])
        return a * b, c * 2.0, jnp.sum(b)

    mapped = parallel.over_batch(fn, in_axes=(0, None, -1), out_axes=(0, -1, None))
    a = jnp.arange(24.0).reshape(8, 3)
    b = jnp.array([1.0, 2.0, 3.0])
    c = jnp.arange(32.0).reshape(4, 8)
    out = jax.jit(mapped)(a, b, c)
    assert blocks[-1] == 8 // len(jax.devices())  # each device saw its block
    assert_trees_close(out, fn(a, b, c), rtol=0, atol=0)
    # differentiable, with the batch split
    grad = jax.grad(lambda a: jnp.sum(mapped(a, b, c)[0] ** 2))(a)
    np.testing.assert_allclose(np.asarray(grad), np.asarray(2 * a * b**2), rtol=1e-6)
    # a batch the device count does not divide runs whole
    blocks.clear()
    out = mapped(a[:7], b, c[:, :7])
    assert blocks == [7]
    assert_trees_close(out, fn(a[:7], b, c[:, :7]), rtol=0, atol=0)
    with pytest.raises(ValueError, match="one batch size"):
        mapped(a, b, c[:, :4])


def test_float32_by_default_and_float64_agree(x64):
    net32 = mixed_world(dtype=jnp.float32)
    net64 = mixed_world(dtype=jnp.float64)
    sims = [verlet(n.topology, 1e-3, gravity=GRAVITY) for n in (net32, net64)]
    finals = [rollout(s, _start(s, n), n.params, 1000)[0] for s, n in zip(sims, (net32, net64))]
    assert finals[0].position.dtype == jnp.float32
    assert finals[1].position.dtype == jnp.float64
    # float32 round-off over 1,000 steps of a stiff, contacting network: 1e-4 m
    np.testing.assert_allclose(finals[0].position, finals[1].position, atol=1e-4)

    # float32 by default: a builder told no dtype makes a float32 network from float64 inputs even
    # with x64 on (as here), and it rolls out in float32, bit for bit the explicit float32 network's
    def pendulum(builder):
        anchor = builder.add_masses(np.array([0.0, 0.0, 1.0]), fixed=True)
        bob = builder.add_masses(np.array([0.3, 0.0, 1.0]), mass=np.float64(1.5), radius=np.float64(0.05))
        builder.add_links("rod", "spring_damper", anchor, bob, stiffness=np.float64(1e3), damping=0.5)
        return builder.build()

    default, explicit = pendulum(NetworkBuilder(3)), pendulum(NetworkBuilder(3, dtype=jnp.float32))
    leaves = jax.tree_util.tree_leaves((default.positions, default.params))
    assert {leaf.dtype for leaf in leaves} == {jnp.dtype(jnp.float32)}
    sim = verlet(default.topology, 1e-3, gravity=GRAVITY)
    final = rollout(sim, sim.init(default.positions), default.params, 100)[0]
    assert final.position.dtype == final.displacement.dtype == jnp.float32
    assert_trees_close(final, rollout(sim, sim.init(explicit.positions), explicit.params, 100)[0], rtol=0, atol=0)


def _central_difference(f, x, eps):
    x = np.asarray(x, np.float64)
    grad = np.zeros_like(x)
    for idx in np.ndindex(x.shape):
        e = np.zeros_like(x)
        e[idx] = eps
        grad[idx] = (f(x + e) - f(x - e)) / (2 * eps)
    return grad


def test_gradient_equals_central_difference(x64):
    """d loss / d (initial positions, external force, law parameters) (float64, rtol 1e-5)."""
    net = mixed_world(smooth=True)
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY)
    state = _start(sim, net)
    steps = 150
    weights = jnp.asarray(np.random.default_rng(5).normal(size=net.positions.shape))

    def loss(x0, push, stiffness, damping):
        s = state.replace(position=x0)
        links = dict(net.params.links)
        links["frame"] = {**links["frame"], "stiffness": stiffness * jnp.ones(10 + 2)}
        links["wheel"] = {**links["wheel"], "damping": damping}
        params = net.params.replace(links=links)
        external = jnp.zeros_like(x0).at[6].set(push)
        final, _ = rollout(sim, s, params, steps, external=external)
        return jnp.sum(weights * final.position)

    args = (net.positions, jnp.array([1.0, -2.0, 0.5]), jnp.asarray(2e3), jnp.array([40.0]))
    grads = jax.grad(loss, argnums=(0, 1, 2, 3))(*args)
    for k, (arg, eps) in enumerate(zip(args, (1e-6, 1e-4, 1e-2, 1e-3))):

        def partial(v, k=k):
            a = list(args)
            a[k] = jnp.asarray(v)
            return float(loss(*a))

        fd = _central_difference(partial, arg, eps)
        np.testing.assert_allclose(np.asarray(grads[k]), fd, rtol=1e-5, atol=1e-9 * np.abs(fd).max())


def test_gradient_is_finite_at_zero_length_links(x64):
    b = NetworkBuilder(3, dtype=jnp.float64)
    b.add_masses([[0.0, 0.0, 0.0], [0.0, 0.0, 0.0]], mass=1.0, radius=0.1)
    b.add_links("s", "spring_damper", [0], [1], stiffness=10.0, damping=1.0, rest_length=0.0)
    b.add_links("c", "contact", [0], [1], stiffness=100.0, damping=1.0)
    net = b.build()
    sim = verlet(net.topology, 1e-3)

    def loss(x0, k):
        params = net.params.replace(links={**net.params.links, "s": {**net.params.links["s"], "stiffness": k}})
        final, _ = rollout(sim, sim.init(x0), params, 10)
        return jnp.sum(final.position**2)

    g = jax.grad(loss, argnums=(0, 1))(net.positions, jnp.array([10.0]))
    assert all(np.all(np.isfinite(np.asarray(leaf))) for leaf in g)


def test_no_recompilation_for_new_values_of_the_same_shapes():
    net = mixed_world(dtype=jnp.float32)
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY)
    with counting_compiles("_rollout_single_impl") as compiles:
        rollout(sim, _start(sim, net, seed=0), net.params, 50)
        assert compiles["n"] == 1
        other = net.params.replace(mass=net.params.mass * 1.5)
        rollout(sim, _start(sim, net, seed=3), other, 50)
        assert compiles["n"] == 1
        rollout(sim, _start(sim, net, seed=3), other, 60)  # a new step count does compile
        assert compiles["n"] == 2


def test_checkpointed_gradient_equals_plain_gradient(x64):
    net = mixed_world()
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY)
    state = _start(sim, net)

    def loss(params, checkpoint):
        final, traj = rollout(sim, state, params, 400, every=100, checkpoint=checkpoint)
        return jnp.sum(final.position[:, 2]) + jnp.sum(traj.position[:, :, 0] ** 2)

    grad = jax.jit(jax.grad(loss), static_argnums=1)  # one program each way: eagerly, grad's own ops ran one by one
    plain = grad(net.params, False)
    remat = grad(net.params, True)
    assert_trees_close(remat, plain, rtol=1e-10, atol=1e-12)


def _grad_temp_bytes(sim, state, params, steps, checkpoint):
    def loss(p):
        final, _ = rollout(sim, state, p, steps, checkpoint=checkpoint)
        return jnp.sum(final.position)

    compiled = jax.jit(jax.grad(loss)).lower(params).compile()
    return compiled.memory_analysis().temp_size_in_bytes


def test_checkpointed_gradient_memory_grows_like_sqrt_steps():
    b = NetworkBuilder(3)
    b.add_masses(np.random.default_rng(0).normal(size=(8, 3)), mass=1.0)
    b.add_links("s", "spring_damper", np.arange(7), np.arange(1, 8), stiffness=50.0, damping=0.5)
    net = b.build()
    sim = verlet(net.topology, 1e-3, gravity=GRAVITY)
    state = _start(sim, net)
    plain = [_grad_temp_bytes(sim, state, net.params, t, False) for t in (1600, 6400)]
    remat = [_grad_temp_bytes(sim, state, net.params, t, True) for t in (1600, 6400)]
    assert plain[1] / plain[0] > 3.5  # linear in steps: 4x
    assert remat[1] / remat[0] < 2.5  # like sqrt(steps): 2x
    assert remat[1] < plain[1] / 10


def test_divergence_is_flagged_per_rollout():
    b = NetworkBuilder(2)
    b.add_masses([[0.0, 0.0], [1.0, 0.0]], mass=1.0)
    b.add_links("s", "spring", [0], [1], stiffness=1.0)
    net = b.build()
    sim = verlet(net.topology, 1e-2)
    x = jnp.stack([net.positions, net.positions.at[1, 0].set(jnp.nan), net.positions])
    final, _ = batch_rollout(sim, sim.init(x), net.params, 20, shard=False)
    np.testing.assert_array_equal(np.asarray(final.diverged), [False, True, False])
    np.testing.assert_array_equal(np.asarray(final.first_bad_step), [-1, 1, -1])


def test_trajectory_memory_does_not_grow_with_steps():
    net = mixed_world(dtype=jnp.float32)
    sim = verlet(net.topology, 1e-3)
    final, traj = rollout(sim, _start(sim, net), net.params, 5000, every=1000)
    assert traj.position.shape == (5, net.n_masses, 3)
    np.testing.assert_array_equal(np.asarray(traj.step), [1000, 2000, 3000, 4000, 5000])
    assert int(final.step) == 5000
    np.testing.assert_allclose(traj.position[-1], final.position)
    energy = integrate.kinetic_energy(net.params, traj.velocity[-1], net.topology.fixed)
    assert np.isfinite(float(energy))
