"""Each law against its formula, and its smooth variant against the exact one."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mass_net import NetworkBuilder, laws

pytestmark = pytest.mark.usefixtures("x64")


def _pairs(n=200, dim=3, seed=0, scale=0.3):
    rng = np.random.default_rng(seed)
    d = jnp.asarray(rng.normal(size=(dim, n)) * scale)
    dv = jnp.asarray(rng.normal(size=(dim, n)))
    return d, dv


def test_spring_damper_formula():
    d = jnp.array([[3.0], [4.0], [0.0]])
    dv = jnp.array([[1.0], [0.0], [2.0]])
    f = laws.spring_damper(d, dv, stiffness=10.0, damping=2.0, rest_length=4.0)
    # r = 5, u = (0.6, 0.8, 0), w = 0.6: f = (10 * 1 + 2 * 0.6) u
    np.testing.assert_allclose(np.asarray(f)[:, 0], 11.2 * np.array([0.6, 0.8, 0.0]), rtol=1e-14)
    np.testing.assert_allclose(laws.spring(d, dv, stiffness=10.0, rest_length=4.0)[:, 0], [6.0, 8.0, 0.0])
    np.testing.assert_allclose(laws.damper(d, dv, damping=2.0)[:, 0], 1.2 * np.array([0.6, 0.8, 0.0]))


@pytest.mark.parametrize("exponent", [1, 1.5, 3])
def test_buttress_never_pulls_and_follows_its_power(exponent):
    d, dv = _pairs()
    distance = 0.4
    f = laws.buttress(d, dv, stiffness=1e3, damping=5.0, distance=distance, exponent=exponent)
    r = np.linalg.norm(np.asarray(d), axis=0)
    along = np.sum(np.asarray(f) * np.asarray(d), axis=0) / r  # > 0 would pull i toward j
    assert np.all(along <= 1e-12)
    assert np.all(np.abs(np.asarray(f))[:, r >= distance] == 0.0)
    # without damping the magnitude is k delta^p
    f0 = laws.buttress(d, dv, stiffness=1e3, damping=0.0, distance=distance, exponent=exponent)
    inside = r < distance
    np.testing.assert_allclose(
        np.linalg.norm(np.asarray(f0), axis=0)[inside], 1e3 * (distance - r[inside]) ** exponent, rtol=1e-12
    )


def test_friction_is_bounded_by_the_coulomb_cone_and_tangential():
    d, dv = _pairs()
    fn = jnp.abs(jnp.asarray(np.random.default_rng(1).normal(size=200)))
    for smooth in (False, True):
        f = laws.friction(d, dv, fn, coefficient=0.7, slip_velocity=1e-2, smooth=smooth)
        mag = np.linalg.norm(np.asarray(f), axis=0)
        assert np.all(mag <= 0.7 * np.asarray(fn) * (1 + 1e-12))
        u = np.asarray(d) / np.linalg.norm(np.asarray(d), axis=0)
        np.testing.assert_allclose(np.sum(np.asarray(f) * u, axis=0), 0.0, atol=1e-12)
        # it drags i along j's tangential motion: f . dv >= 0
        assert np.all(np.sum(np.asarray(f) * np.asarray(dv), axis=0) >= -1e-12)
    # fast sliding mobilises the whole cone
    f = laws.friction(d, 100 * dv, fn, coefficient=0.7, slip_velocity=1e-3)
    np.testing.assert_allclose(np.linalg.norm(np.asarray(f), axis=0), 0.7 * np.asarray(fn), rtol=1e-6)


def test_rolling_wheel_skids_across_and_rolls_along():
    ground_to_wheel = jnp.array([[0.0], [0.0], [0.29]])  # wheel above, 1 cm penetration
    axle = jnp.array([[0.0], [1.0], [0.0]])  # axle along y: rolls along x
    kwargs = dict(
        stiffness=1e4, damping=0.0, distance=0.3, lateral_friction=0.8, rolling_resistance=0.02, slip_velocity=1e-3
    )
    along = laws.rolling(ground_to_wheel, jnp.array([[1.0], [0.0], [0.0]]), axle, **kwargs)
    across = laws.rolling(ground_to_wheel, jnp.array([[0.0], [1.0], [0.0]]), axle, **kwargs)
    normal = 1e4 * 0.01
    # force on the ground (end i); the wheel gets the opposite
    np.testing.assert_allclose(np.asarray(-along)[:, 0], [-0.02 * normal, 0.0, normal], rtol=1e-9)
    np.testing.assert_allclose(np.asarray(-across)[:, 0], [0.0, -0.8 * normal, normal], rtol=1e-9)


def test_attraction_saturates():
    d = jnp.array([[0.1, 10.0, 1000.0], [0.0, 0.0, 0.0]])
    dv = jnp.zeros_like(d)
    exact = laws.attraction(d, dv, stiffness=40.0, max_force=120.0, damping=0.0)
    smooth = laws.attraction(d, dv, stiffness=40.0, max_force=120.0, damping=0.0, smooth=True)
    np.testing.assert_allclose(np.asarray(exact)[0], [4.0, 120.0, 120.0])
    np.testing.assert_allclose(np.asarray(smooth)[0], 120 * np.tanh(40 * np.array([0.1, 10, 1000]) / 120))
    assert np.all(np.abs(np.asarray(smooth)) <= 120.0)


def test_smooth_variants_converge_to_exact_and_have_gradients_everywhere():
    d, dv = _pairs(seed=3)
    exact = laws.buttress(d, dv, stiffness=1e3, damping=3.0, distance=0.4)
    errors = []
    for width in (1e-3, 1e-4, 1e-5):
        smooth = laws.buttress(d, dv, stiffness=1e3, damping=3.0, distance=0.4, smooth=True, smoothing=width)
        errors.append(float(jnp.max(jnp.abs(smooth - exact))))
    # the kinks are O(k * width) wide in force
    assert errors[0] > errors[1] > errors[2]
    assert errors[2] < 1e3 * 1e-5 * 2

    def energy(dist):
        return jnp.sum(
            laws.buttress(d * dist, dv, stiffness=1e3, damping=3.0, distance=0.4, smooth=True, smoothing=1e-3)
        )

    g = jax.grad(energy)(1.0)
    assert np.isfinite(float(g)) and float(g) != 0.0


def test_builder_rejects_bad_input_with_the_value():
    b = NetworkBuilder(3)
    with pytest.raises(ValueError, match="shape"):
        b.add_masses(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="positive"):
        b.add_masses(np.zeros((1, 3)), mass=0.0)
    b.add_masses(np.zeros((2, 3)) + [[0, 0, 0], [1, 0, 0]])
    with pytest.raises(ValueError, match="unknown law 'sprung'"):
        b.add_links("g", "sprung", [0], [1])
    with pytest.raises(ValueError, match=r"out of range \[0, 2\)"):
        b.add_links("g", "spring", [0], [5], stiffness=1.0)
    with pytest.raises(ValueError, match="needs parameters \\['stiffness'\\]"):
        b.add_links("g", "spring", [0], [1])
    with pytest.raises(ValueError, match="unknown parameters \\['stifness'\\]"):
        b.add_links("g", "spring", [0], [1], stifness=1.0)
    with pytest.raises(ValueError, match="links 4 masses"):
        b.add_links("g", "rolling", [0], [1], stiffness=1.0)
    with pytest.raises(ValueError, match="to itself"):
        b.add_links("g", "spring", [0], [0], stiffness=1.0)
    b.add_links("g", "spring", [0], [1], stiffness=-1.0)
    with pytest.raises(ValueError, match="'stiffness' must be non-negative"):
        b.build()
    with pytest.raises(ValueError, match="dim must be 2 or 3"):
        NetworkBuilder(4)


def test_builder_fills_rest_lengths_and_contact_distances():
    b = NetworkBuilder(2, dtype=jnp.float64)
    b.add_masses([[0.0, 0.0], [3.0, 4.0]], mass=1.0, radius=[0.5, 0.25], label="pair")
    b.add_links("s", "spring", [0], [1], stiffness=1.0)
    b.add_links("c", "buttress", [0], [1], stiffness=1.0, safety_distance=0.1)
    net = b.build()
    assert float(net.params.links["s"]["rest_length"][0]) == pytest.approx(5.0)
    assert float(net.params.links["c"]["distance"][0]) == pytest.approx(0.75)
    np.testing.assert_array_equal(net.labels["pair"], [0, 1])
