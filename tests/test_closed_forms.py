"""The integrator and the laws against closed forms (float64 unless stated)."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mass_net import NetworkBuilder, integrate, rollout, verlet

pytestmark = pytest.mark.usefixtures("x64")


def _anchored_oscillator(k, m, z=0.0, rest=1.0, amplitude=0.1):
    b = NetworkBuilder(3, dtype=jnp.float64)
    b.add_masses([0.0, 0.0, 0.0], fixed=True)
    b.add_masses([rest + amplitude, 0.0, 0.0], mass=m)
    b.add_links("spring", "spring_damper", [0], [1], stiffness=k, damping=z, rest_length=rest)
    return b.build()


def test_discrete_oscillator_frequency():
    """cos(omega_d dt) = 1 - k dt^2 / (2 m): the whole trajectory, 10^4 steps."""
    k, m, dt, amplitude = 50.0, 2.0, 1e-3, 0.1
    net = _anchored_oscillator(k, m, amplitude=amplitude)
    sim = verlet(net.topology, dt)
    steps = 10_000
    _, traj = rollout(sim, sim.init(net.positions), net.params, steps, every=1)
    u = np.asarray(traj.position[:, 1, 0]) - 1.0
    theta = np.arccos(1.0 - k * dt**2 / (2.0 * m))
    # u_n = a cos(n theta) + b sin(n theta) with u_0 = u_-1 = amplitude (at rest).
    a = amplitude
    b = amplitude * (np.cos(theta) - 1.0) / np.sin(theta)
    n = np.arange(1, steps + 1)
    expected = a * np.cos(n * theta) + b * np.sin(n * theta)
    np.testing.assert_allclose(u, expected, rtol=0, atol=1e-10 * amplitude)
    # ... and the discrete frequency is not the continuous one at this dt.
    assert abs(theta / dt - np.sqrt(k / m)) > 1e-6


def test_discrete_energy_of_linear_network_is_conserved():
    """E = 1/2 sum m v_n^2 + 1/2 sum k d_n.d_(n-1) - sum m g.(x_n + x_(n-1))/2 is exact.

    Zero-rest-length springs are linear in 3-D; gravity is a constant force.
    """
    rng = np.random.default_rng(3)
    b = NetworkBuilder(3, dtype=jnp.float64)
    anchors = b.add_masses(rng.uniform(-1, 1, (2, 3)), fixed=True)
    free = b.add_masses(rng.uniform(-1, 1, (6, 3)), mass=rng.uniform(0.5, 2.0, 6))
    pairs = [(int(anchors[0]), int(free[0])), (int(anchors[1]), int(free[5]))]
    pairs += [(int(free[i]), int(free[j])) for i in range(6) for j in range(i + 1, 6) if rng.random() < 0.6]
    pairs = np.array(pairs)
    k = rng.uniform(20.0, 80.0, len(pairs))
    b.add_links("springs", "spring", pairs, stiffness=k, rest_length=0.0)
    net = b.build()
    dt, g = 1e-3, np.array([0.0, 0.0, -9.81])
    sim = verlet(net.topology, dt, gravity=g)
    state = sim.init(net.positions, rng.normal(size=(8, 3)))
    _, traj = rollout(sim, state, net.params, 10_000, every=1)
    x = np.asarray(traj.position)
    v = np.asarray(traj.velocity)
    xp = x - dt * v
    m = np.asarray(net.params.mass) * ~net.topology.fixed
    d = x[:, pairs[:, 1]] - x[:, pairs[:, 0]]
    dp = xp[:, pairs[:, 1]] - xp[:, pairs[:, 0]]
    energy = (
        0.5 * np.einsum("i,tid,tid->t", m, v, v)
        + 0.5 * np.einsum("l,tld,tld->t", k, d, dp)
        - np.einsum("i,d,tid->t", m, g, 0.5 * (x + xp))
    )
    scale = 0.5 * np.einsum("i,tid,tid->t", m, v, v).max()
    assert np.max(np.abs(energy - energy[0])) < 1e-11 * scale


def test_per_sample_damping_ratio():
    """|lambda| = sqrt(1 - Z/M): u_n^2 - u_(n+1) u_(n-1) shrinks by 1 - z dt/m per step."""
    k, m, z, dt = 400.0, 1.5, 1.2, 1e-3
    net = _anchored_oscillator(k, m, z=z)
    sim = verlet(net.topology, dt)
    _, traj = rollout(sim, sim.init(net.positions), net.params, 3000, every=1)
    u = np.asarray(traj.position[:, 1, 0]) - 1.0
    casorati = u[1:-1] ** 2 - u[2:] * u[:-2]
    ratio = casorati[1:] / casorati[:-1]
    np.testing.assert_allclose(ratio, 1.0 - z * dt / m, rtol=1e-7)
    # the amplitude ratio per sample is its square root
    np.testing.assert_allclose(np.sqrt(ratio.mean()), np.sqrt(1.0 - z * dt / m), rtol=1e-9)


def test_total_momentum_is_constant():
    """Links add +f and -f: sum m v is constant over 10^4 steps (round-off)."""
    rng = np.random.default_rng(7)
    n = 16
    b = NetworkBuilder(3, dtype=jnp.float64)
    b.add_masses(rng.uniform(-1, 1, (n, 3)), mass=rng.uniform(0.5, 3.0, n), radius=0.25)
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)])
    springs = pairs[rng.random(len(pairs)) < 0.3]
    b.add_links("frame", "spring_damper", springs, stiffness=rng.uniform(10, 50, len(springs)), damping=0.3)
    b.add_links("touch", "contact", pairs, stiffness=2e3, damping=1.0, friction=0.4, slip_velocity=1e-2)
    net = b.build()
    sim = verlet(net.topology, 1e-3)
    state = sim.init(net.positions, rng.normal(size=(n, 3)))
    _, traj = rollout(sim, state, net.params, 10_000, every=100)
    p = np.asarray(integrate.momentum(net.params, traj.velocity))
    p0 = np.asarray(integrate.momentum(net.params, sim.velocity(state)))
    scale = float(np.sum(np.asarray(net.params.mass)[:, None] * np.abs(np.asarray(traj.velocity[0]))))
    assert np.max(np.abs(p - p0)) < 1e-12 * scale * 1e2


def _clipped_bounce(zeta, omega):
    """Closed form of a linear spring-dashpot contact whose force is clipped at 0."""
    wd = omega * np.sqrt(1 - zeta**2)
    t_release = (np.pi - np.arctan(2 * zeta * np.sqrt(1 - zeta**2) / (1 - 2 * zeta**2))) / wd
    decay = np.exp(-zeta * omega * t_release)
    rate = decay * (np.cos(wd * t_release) - zeta * omega / wd * np.sin(wd * t_release))
    depth = decay * np.sin(wd * t_release) / wd
    e = -rate
    penetration_time = t_release + depth / e
    return e, t_release, penetration_time


@pytest.mark.parametrize("zeta", [0.02, 0.05, 0.1])
def test_restitution_and_contact_time(zeta):
    """A ball bouncing on a fixed ball: e and contact time of the spring-dashpot contact.

    Textbook (force allowed to pull): e = exp(-zeta pi / sqrt(1 - zeta^2)),
    contact time pi / omega_d. The buttress never pulls, so it releases the
    ball early and e is higher by about 2 zeta^2 (relative); the penetration
    time stays within 0.1 % of pi / omega_d for zeta <= 0.1. Both are checked,
    and the exact closed form of the clipped contact to 0.2 %.
    """
    m, k, v0, dt = 1.0, 1e4, 1.0, 1e-5
    omega = np.sqrt(k / m)
    z = 2 * zeta * np.sqrt(k * m)
    b = NetworkBuilder(3, dtype=jnp.float64)
    b.add_masses([0.0, 0.0, 0.0], fixed=True, radius=0.2)
    b.add_masses([0.305, 0.0, 0.0], mass=m, radius=0.1)
    b.add_links("bounce", "buttress", [0], [1], stiffness=k, damping=z)
    net = b.build()
    sim = verlet(net.topology, dt)
    state = sim.init(net.positions, np.array([[0, 0, 0], [-v0, 0, 0]]))
    steps = 6000
    _, traj = rollout(sim, state, net.params, steps, every=1)
    r = np.asarray(traj.position[:, 1, 0])
    v = np.asarray(traj.velocity[:, 1, 0])
    e_sim = v[-1] / v0
    penetration_time = np.count_nonzero(r < 0.3) * dt
    accel = np.diff(v) / dt
    release_time = np.count_nonzero(np.abs(accel) > 1e-6) * dt

    e_clip, t_release, t_pen = _clipped_bounce(zeta, omega)
    e_textbook = np.exp(-zeta * np.pi / np.sqrt(1 - zeta**2))
    t_textbook = np.pi / (omega * np.sqrt(1 - zeta**2))

    assert e_sim == pytest.approx(e_clip, rel=2e-3)
    assert release_time == pytest.approx(t_release, abs=3 * dt)
    assert penetration_time == pytest.approx(t_pen, abs=3 * dt)
    assert e_sim == pytest.approx(e_textbook, rel=2.5 * zeta**2 + 2e-3)
    assert e_sim > e_textbook  # the clipped contact never pulls the ball back
    assert penetration_time == pytest.approx(t_textbook, rel=1e-3 + 3 * dt / t_textbook)


def test_sliding_stop_distance():
    """A ball sliding on flat ground stops after v0^2 / (2 mu g) (within 1 %).

    The ground is one fixed ball of radius 10 km: over the 0.4 m slide its
    surface departs from a plane by 8 um.
    """
    m, k, mu, g, v0, dt = 1.0, 1e5, 0.5, 9.81, 2.0, 1e-4
    ground_radius, radius = 1e4, 0.1
    z = 2.0 * np.sqrt(k * m)
    b = NetworkBuilder(3, dtype=jnp.float64)
    b.add_masses([0.0, 0.0, -ground_radius], fixed=True, radius=ground_radius)
    settle = m * g / k
    b.add_masses([0.0, 0.0, radius - settle], mass=m, radius=radius)
    b.add_links("ground", "contact", [0], [1], stiffness=k, damping=z, friction=mu, slip_velocity=1e-3)
    net = b.build()
    sim = verlet(net.topology, dt, gravity=(0.0, 0.0, -g))
    state = sim.init(net.positions, np.array([[0, 0, 0], [v0, 0, 0]]))
    final, _ = rollout(sim, state, net.params, 6000)
    distance = float(final.position[1, 0])
    speed = float(np.linalg.norm(sim.velocity(final)[1]))
    assert speed < 1e-3
    assert distance == pytest.approx(v0**2 / (2 * mu * g), rel=1e-2)
