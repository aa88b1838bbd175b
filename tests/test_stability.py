"""The time-step check: exact at the bound for one link, and it means what it says."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mass_net import NetworkBuilder, rollout, stability, verlet


def _link(k, m, z=0.0, dtype=jnp.float64, fixed_anchor=True, m2=None):
    b = NetworkBuilder(2, dtype=dtype)
    if fixed_anchor:
        b.add_masses([0.0, 0.0], fixed=True)
    else:
        b.add_masses([0.0, 0.0], mass=m2)
    b.add_masses([1.01, 0.0], mass=m)
    b.add_links("link", "spring_damper", [0], [1], stiffness=k, damping=z, rest_length=1.0)
    return b.build()


def test_bound_is_two_over_omega(x64):
    k, m = 2.5e4, 0.3
    net = _link(k, m)
    report = stability.analyze(net.topology, net.params, 1e-4)
    assert report.omega_max == pytest.approx(np.sqrt(k / m), rel=1e-12)
    assert report.dt_max == pytest.approx(2.0 / np.sqrt(k / m), rel=1e-12)
    two = _link(k, m, fixed_anchor=False, m2=0.7)
    omega = np.sqrt(k * (1 / m + 1 / 0.7))
    assert stability.analyze(two.topology, two.params, 1e-4).dt_max == pytest.approx(2 / omega, rel=1e-12)


def test_damped_bound_is_k_plus_2z_below_4m(x64):
    """K + 2Z < 4M with K = k dt^2, Z = z dt."""
    k, m, z = 1e4, 2.0, 30.0
    net = _link(k, m, z=z)
    dt_max = stability.analyze(net.topology, net.params, 1e-3).dt_max
    assert k * dt_max**2 + 2 * z * dt_max == pytest.approx(4 * m, rel=1e-12)


def test_accepts_below_rejects_above_and_above_really_diverges(x64):
    k, m = 1e4, 1.0
    net = _link(k, m)
    bound = 2.0 / np.sqrt(k / m)
    below, above = 0.999 * bound, 1.001 * bound

    sim_ok = verlet(net.topology, below)
    final, traj = rollout(sim_ok, sim_ok.init(net.positions), net.params, 10_000, every=100)
    assert not bool(final.diverged)
    assert np.max(np.abs(np.asarray(traj.position[:, 1, 0]) - 1.0)) < 0.011 / np.sqrt(1 - 0.999**2) + 1e-9

    sim_bad = verlet(net.topology, above)
    with pytest.raises(ValueError) as info:
        rollout(sim_bad, sim_bad.init(net.positions), net.params, 100)
    message = str(info.value)
    assert "group 'link' link 0" in message
    assert "stiffness 1e+04 N/m" in message
    assert "masses inf kg and 1 kg" in message
    assert f"{bound:.4g}" in message

    final, _ = rollout(sim_bad, sim_bad.init(net.positions), net.params, 10_000, check_stability=False)
    assert bool(final.diverged)
    assert 0 < int(final.first_bad_step) <= 10_000


def test_network_bound_uses_the_whole_network(x64):
    """A chain of equal masses between two walls is stiffer than any one of its links."""
    n, k, m = 10, 100.0, 1.0
    b = NetworkBuilder(2, dtype=jnp.float64)
    b.add_masses([[0.0, 0.0], [n + 1.0, 0.0]], fixed=True)
    free = b.add_masses(np.stack([np.arange(1, n + 1), np.zeros(n)], 1), mass=m)
    chain = np.concatenate([[0], free, [1]])
    b.add_links("chain", "spring", chain[:-1], chain[1:], stiffness=k)
    net = b.build()
    report = stability.analyze(net.topology, net.params, 1e-3)
    exact = 2 * np.sqrt(k / m) * np.sin(n * np.pi / (2 * (n + 1)))
    assert report.omega_max == pytest.approx(exact, rel=1e-10)
    assert report.link_omega == pytest.approx(np.sqrt(2 * k / m), rel=1e-12)
    # the conservative Gershgorin bound is used beyond the dense limit
    coarse = stability.analyze(net.topology, net.params, 1e-3, dense_limit=2)
    assert coarse.method == "gershgorin"
    assert exact <= coarse.omega_max <= 2 * np.sqrt(k / m) + 1e-9


def test_batched_parameters_are_checked_at_their_worst(x64):
    net = _link(1e4, 1.0)
    stiff = net.params.replace(links={"link": {**net.params.links["link"], "stiffness": jnp.array([[1e4], [4e4]])}})
    report = stability.analyze(net.topology, stiff, 1e-3)
    assert report.dt_max == pytest.approx(2 / np.sqrt(4e4), rel=1e-12)
