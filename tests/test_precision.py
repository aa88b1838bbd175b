"""float32 far from the origin: the displacement form keeps small accelerations that the position form rounds away."""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest

from mass_net import NetworkBuilder, rollout, verlet

pytestmark = pytest.mark.usefixtures("x64")  # float64 is the reference; float32 is asked for explicitly

ACCEL, DT, STEPS, MASS = 0.1, 1e-3, 10_000, 3.0  # m/s^2, s, 10 s, kg


def _displacement(offset, dtype):
    b = NetworkBuilder(2, dtype=dtype)
    b.add_masses([offset, 0.0], mass=MASS)
    net = b.build()
    sim = verlet(net.topology, DT)
    force = jnp.asarray([[MASS * ACCEL, 0.0]], dtype)
    final, _ = rollout(sim, sim.init(jnp.asarray(net.positions, dtype)), net.params, STEPS, external=force)
    assert final.position.dtype == dtype
    return float(final.position[0, 0]) - offset


def _position_form_float32(offset):
    """The two-step position form x_(n+1) = 2 x_n - x_(n-1) + dt^2 a, in float32 (the scheme before)."""
    x = xp = np.float32(offset)
    kick = np.float32(DT * DT * ACCEL)
    for _ in range(STEPS):
        x, xp = np.float32(np.float32(2.0) * x - xp) + kick, x
    return float(x) - offset


@pytest.mark.parametrize("offset", [8.0, 1000.0])
def test_small_acceleration_far_from_the_origin_float32_within_1_percent_of_float64(offset):
    exact = 0.5 * ACCEL * (STEPS * DT) ** 2  # 5 m (the discrete scheme: 0.5 a dt^2 n (n+1) = 5.0005 m)
    wide = _displacement(offset, jnp.float64)
    assert wide == pytest.approx(0.5 * ACCEL * DT**2 * STEPS * (STEPS + 1), rel=1e-9)
    narrow = _displacement(offset, jnp.float32)
    assert narrow == pytest.approx(wide, rel=0.01)
    # the position form rounds dt^2 a = 1e-7 m away against x (ulp 9.5e-7 m at 8 m): the mass barely moves
    assert abs(_position_form_float32(offset)) < 0.5 * exact
