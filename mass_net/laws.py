"""Interaction laws: pure functions of one pair of punctual masses.

Conventions (shared by every law, so that one law serves every layout):

* Vectors carry their components on the **first** axis: ``d`` has shape
  ``(dim, *shape)``, where ``shape`` is ``(n_links,)`` for one world or
  ``(n_links, batch)`` in the batch-innermost kernel layout. Scalars and
  per-link parameters have shape ``shape`` or broadcast to it.
* ``d = x_j - x_i`` is the separation of the two ends, ``dv = v_j - v_i`` their
  relative velocity, ``r = |d|``, ``u = d / r`` and ``w = dv . u``.
* Every law returns the force **on end i**; end j receives the opposite force,
  so momentum is conserved exactly.
* ``smooth=False`` is the exact law (``max``, ``min``, piecewise); ``smooth=True``
  replaces each kink by a smooth function (softplus, sigmoid, tanh) of width
  ``smoothing`` so that gradients exist everywhere. Evaluation uses the exact
  laws, tuning the smooth ones.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax

__all__ = [
    "attraction",
    "buttress",
    "contact",
    "damper",
    "friction",
    "rolling",
    "safe_norm",
    "spring",
    "spring_damper",
]


def safe_norm(v, axis=0, keepdims=False):
    """Euclidean norm along ``axis`` whose gradient is finite (zero) at ``v = 0``.

    The double ``where`` keeps ``sqrt`` away from 0 in both the forward and the
    backward pass.
    """
    sq = jnp.sum(v * v, axis=axis, keepdims=keepdims)
    positive = sq > 0
    return jnp.where(positive, jnp.sqrt(jnp.where(positive, sq, 1.0)), 0.0)


# Vectors inside the laws are tuples of components: an ``(L, B)`` array per
# axis. Dot products are then sums of products, and broadcasting a scalar over
# the components never turns, in the backward pass, into a reduction over a
# leading axis, which XLA CPU runs about 13x slower than the elementwise work
# (measured on a (3, 120, 256) block).


def _split(v):
    return tuple(v[k] for k in range(v.shape[0]))


def _join(components):
    return jnp.stack(components)


def _dot(a, b):
    total = a[0] * b[0]
    for ak, bk in zip(a[1:], b[1:]):
        total = total + ak * bk
    return total


def _scale(s, a):
    return tuple(s * ak for ak in a)


def _sub(a, b):
    return tuple(ak - bk for ak, bk in zip(a, b))


def _add(*vectors):
    return tuple(sum(parts[1:], parts[0]) for parts in zip(*vectors))


def _direction(d):
    """``(r, u)``: length and unit vector of the tuple-vector ``d`` (``u = 0`` at ``r = 0``).

    One ``rsqrt`` of a guarded square length: finite values and gradients at 0.
    """
    sq = _dot(d, d)
    positive = sq > 0
    inv = jnp.where(positive, lax.rsqrt(jnp.where(positive, sq, 1.0)), 0.0)
    return sq * inv, _scale(inv, d)


def _relu(x, smooth, width):
    """``max(x, 0)``, or ``width * softplus(x / width)`` when smooth."""
    if smooth:
        return width * jax.nn.softplus(x / width)
    return jnp.maximum(x, 0.0)


def _step(x, smooth, width):
    """Heaviside ``x > 0``, or ``sigmoid(x / width)`` when smooth."""
    if smooth:
        return jax.nn.sigmoid(x / width)
    return (x > 0).astype(x.dtype)


def _coulomb(speed, slip_velocity, smooth):
    """Fraction of the Coulomb bound mobilised at a sliding ``speed``.

    Exact: ``min(speed / v_eps, 1)``, the Coulomb cone with a linear viscous core
    of width ``v_eps`` (a pure sign law chatters in an explicit scheme; the limit
    ``v_eps -> 0`` is Coulomb's). Smooth: ``tanh(speed / v_eps)``.
    """
    ratio = speed / slip_velocity
    if smooth:
        return jnp.tanh(ratio)
    return jnp.minimum(ratio, 1.0)


def _tangential(dv, u):
    """Tangential part of ``dv`` (perpendicular to ``u``), its length and direction."""
    vt = _sub(dv, _scale(_dot(dv, u), u))
    speed, t = _direction(vt)
    return vt, speed, t


def spring(d, dv, *, stiffness, rest_length):
    """Linear spring: ``f_i = k (r - l0) u``.

    Args:
      d: ``(dim, ...)`` separation ``x_j - x_i`` (m).
      dv: relative velocity (m/s), unused.
      stiffness: ``k`` (N/m).
      rest_length: ``l0`` (m). With ``l0 = 0`` the law is linear in positions.
    """
    del dv
    r, u = _direction(_split(d))
    return _join(_scale(stiffness * (r - rest_length), u))


def damper(d, dv, *, damping):
    """Linear damper along the link: ``f_i = z w u``, ``w = (v_j - v_i) . u``.

    Args:
      damping: ``z`` (N*s/m).
    """
    _, u = _direction(_split(d))
    return _join(_scale(damping * _dot(_split(dv), u), u))


def spring_damper(d, dv, *, stiffness, damping, rest_length):
    """CORDIS-ANIMA REF link: ``f_i = (k (r - l0) + z w) u``.

    Pulls i toward j when stretched or separating. ``k`` (N/m), ``z`` (N*s/m),
    ``l0`` (m).
    """
    r, u = _direction(_split(d))
    w = _dot(_split(dv), u)
    return _join(_scale(stiffness * (r - rest_length) + damping * w, u))


def _buttress_magnitude(d, dv, stiffness, damping, distance, exponent, smooth, smoothing):
    """Repulsive magnitude ``g >= 0`` of the BUT law, with ``r`` and ``u`` (tuple-vectors in)."""
    r, u = _direction(d)
    w = _dot(dv, u)
    overlap = distance - r
    penetration = _relu(overlap, smooth, smoothing)
    if exponent == 1:
        elastic = stiffness * penetration
    else:
        elastic = stiffness * penetration**exponent
    force_scale = stiffness * smoothing**exponent
    magnitude = _relu(elastic - damping * w, smooth, force_scale)
    return magnitude * _step(overlap, smooth, smoothing), r, u


def buttress(
    d,
    dv,
    *,
    stiffness,
    damping,
    distance,
    exponent=1,
    smooth=False,
    smoothing=1e-3,
):
    """Conditional non-penetration (BUT): repulsion while ``r < l_c``.

    ``g = max(0, k delta^p - z w) * [delta > 0]``, ``delta = l_c - r``,
    ``f_i = -g u``: the contact pushes the ends apart and never pulls.

    Args:
      stiffness: ``k`` in N/m^p (N/m for the linear law).
      damping: ``z`` (N*s/m), acts only during contact.
      distance: interaction distance ``l_c = r_i + r_j`` (+ a safety distance
        for generalized obstacles) (m).
      exponent: ``p``: 1 linear, 1.5 Hertz-like, 3 cubic stiffening (static).
      smooth: softplus/sigmoid instead of max/step (static).
      smoothing: width of the smooth kinks (m); the force one width outside
        contact is ``~ e^-1`` of the force one width inside.
    """
    g, _, u = _buttress_magnitude(_split(d), _split(dv), stiffness, damping, distance, exponent, smooth, smoothing)
    return _join(_scale(-g, u))


def friction(d, dv, normal_force, *, coefficient, slip_velocity, smooth=False):
    """Coulomb-bounded friction on the tangential relative velocity.

    ``f_i = mu F_n c(|v_t|) v_t / |v_t|`` with ``v_t`` the part of ``v_j - v_i``
    perpendicular to ``d`` and ``c`` the mobilised fraction: ``min(|v_t|/v_eps,
    1)`` exact, ``tanh(|v_t|/v_eps)`` smooth. End j (sliding along i) is braked
    by ``-f_i``.

    Args:
      normal_force: ``F_n >= 0`` (N), typically the buttress magnitude.
      coefficient: ``mu`` (-).
      slip_velocity: ``v_eps`` (m/s).
    """
    _, u = _direction(_split(d))
    _, speed, t = _tangential(_split(dv), u)
    return _join(_scale(coefficient * normal_force * _coulomb(speed, slip_velocity, smooth), t))


def contact(
    d,
    dv,
    *,
    stiffness,
    damping,
    distance,
    friction_coefficient,
    slip_velocity,
    exponent=1,
    smooth=False,
    smoothing=1e-3,
):
    """Non-penetration plus isotropic Coulomb friction (ball against ball).

    ``f_i = -g u + mu g c(|v_t|) t``: :func:`buttress` for ``g`` and
    :func:`friction` with ``F_n = g``. Units as in those laws.
    """
    dv = _split(dv)
    g, _, u = _buttress_magnitude(_split(d), dv, stiffness, damping, distance, exponent, smooth, smoothing)
    _, speed, t = _tangential(dv, u)
    slide = friction_coefficient * g * _coulomb(speed, slip_velocity, smooth)
    return _join(_add(_scale(-g, u), _scale(slide, t)))


def rolling(
    d,
    dv,
    axle,
    *,
    stiffness,
    damping,
    distance,
    lateral_friction,
    rolling_resistance,
    slip_velocity,
    exponent=1,
    smooth=False,
    smoothing=1e-3,
):
    """Anisotropic contact of a point-mass wheel j on a ground ball i.

    The wheel rolls in its plane and skids across it. With ``a`` the axle
    direction projected onto the contact's tangent plane, ``v_t`` the tangential
    relative velocity, ``v_lat = (v_t . a) a`` and ``v_lon = v_t - v_lat``:

    ``f_i = -g u + mu_lat g c(|v_lat|) v_lat/|v_lat| + c_rr g c(|v_lon|) v_lon/|v_lon|``

    Args:
      axle: ``(dim, ...)`` axle direction (any length; typically the
        difference of the wheel's two axle masses).
      lateral_friction: ``mu_lat``, Coulomb coefficient across the wheel plane.
      rolling_resistance: ``c_rr``, rolling resistance coefficient along it.
      Other arguments as in :func:`contact`.
    """
    dv, axle = _split(dv), _split(axle)
    g, _, u = _buttress_magnitude(_split(d), dv, stiffness, damping, distance, exponent, smooth, smoothing)
    vt, _, _ = _tangential(dv, u)
    _, a = _direction(_sub(axle, _scale(_dot(axle, u), u)))
    v_lat = _scale(_dot(vt, a), a)
    v_lon = _sub(vt, v_lat)
    s_lat, t_lat = _direction(v_lat)
    s_lon, t_lon = _direction(v_lon)
    lateral = _scale(g * lateral_friction * _coulomb(s_lat, slip_velocity, smooth), t_lat)
    longitudinal = _scale(g * rolling_resistance * _coulomb(s_lon, slip_velocity, smooth), t_lon)
    return _join(_add(lateral, longitudinal, _scale(-g, u)))


def planar_wheel(
    dv,
    axle,
    *,
    normal_force,
    lateral_friction,
    rolling_resistance,
    slip_velocity,
    smooth=False,
):
    """A wheel j pressed onto a plane with a given normal force (planar worlds).

    In a 2-D world seen from above, gravity presses every wheel onto the
    ground plane with ``F_n = m g``; the wheel rolls along its plane and skids
    across it. With ``a`` the unit axle direction and ``v = v_j - v_i`` (``i`` a
    fixed ground point):

    ``f_i = F_n (mu_lat c(|v_lat|) v_lat/|v_lat| + c_rr c(|v_lon|) v_lon/|v_lon|)``

    Args:
      dv: ``(dim, ...)`` wheel velocity relative to the ground (m/s).
      axle: ``(dim, ...)`` axle direction (any length).
      normal_force: ``F_n`` (N).
      lateral_friction, rolling_resistance, slip_velocity: as in :func:`rolling`.
    """
    dv = _split(dv)
    _, a = _direction(_split(axle))
    v_lat = _scale(_dot(dv, a), a)
    v_lon = _sub(dv, v_lat)
    s_lat, t_lat = _direction(v_lat)
    s_lon, t_lon = _direction(v_lon)
    lateral = _scale(normal_force * lateral_friction * _coulomb(s_lat, slip_velocity, smooth), t_lat)
    longitudinal = _scale(normal_force * rolling_resistance * _coulomb(s_lon, slip_velocity, smooth), t_lon)
    return _join(_add(lateral, longitudinal))


def attraction(d, dv, *, stiffness, max_force, damping, smooth=False):
    """Saturated attraction of a physical target j on a mass i.

    ``f_i = s(k r) u + z (v_j - v_i)`` with ``s(f) = min(f, F_max)`` exact and
    ``F_max tanh(f / F_max)`` smooth: a spring of stiffness ``k`` (N/m) near the
    target whose pull never exceeds ``F_max`` (N), and a damper ``z`` (N*s/m)
    on the relative velocity that bounds the approach speed to about
    ``F_max / z``.
    """
    r, u = _direction(_split(d))
    pull = stiffness * r
    if smooth:
        pull = max_force * jnp.tanh(pull / max_force)
    else:
        pull = jnp.minimum(pull, max_force)
    return _join(_add(_scale(pull, u), _scale(damping, _split(dv))))
