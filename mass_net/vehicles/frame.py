"""The vehicles' local frame, both ways: local points placed in the world, the chassis frame read back.

Local frame of every vehicle: x forward, y left, z up; ``start`` places the
local origin (on the ground, under the vehicle's centre) and ``heading``
rotates it about z. :func:`to_world` is what the builders place their masses
with; :func:`reference_point`, :func:`frame_axes` and :func:`tilt_deg` measure
a vehicle in positions of any batch shape.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

from mass_net.vehicles.vehicle import Vehicle

__all__ = ["frame_axes", "reference_point", "tilt_deg", "to_world"]


def to_world(local, start, heading, dim) -> np.ndarray:
    """Local (x fwd, y left, z up) points to the world.

    Args:
      local: ``(k, dim)`` points in the vehicle's frame (m).
      start: ``(x, y[, z])`` of the local origin in the world (m); a 3-D
        ``start`` without z leaves heights as they are.
      heading: rotation of the local frame about z (rad).
      dim: 2 or 3.

    Returns:
      ``(k, dim)`` float64 world points (m).
    """
    local = np.asarray(local, np.float64)
    c, s = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    out = local.copy()
    out[:, :2] = local[:, :2] @ rot.T + np.asarray(start, np.float64)[:2]
    if dim == 3 and len(start) > 2:
        out[:, 2] = local[:, 2] + float(start[2])
    return out


def _mean(positions, idx):
    """Mean ``(*batch, dim)`` of the masses ``idx`` in positions ``(*batch, n_masses, dim)`` (m)."""
    return jnp.mean(jnp.take(positions, np.asarray(idx), axis=-2), axis=-2)


def reference_point(positions, vehicle: Vehicle):
    """Reference point ``(*batch, dim)`` from positions ``(*batch, n_masses, dim)`` (m)."""
    return _mean(positions, vehicle.reference)


def frame_axes(positions, vehicle: Vehicle):
    """Unit ``(forward, left, up)`` of the chassis frame, each ``(*batch, 3)`` (3-D)."""
    rear, front, right, left = vehicle.frame
    fwd = _mean(positions, front) - _mean(positions, rear)
    lat = _mean(positions, left) - _mean(positions, right)
    up = jnp.cross(fwd, lat)
    unit = lambda a: a / jnp.maximum(jnp.linalg.norm(a, axis=-1, keepdims=True), 1e-12)  # noqa: E731
    return unit(fwd), unit(lat), unit(up)


def tilt_deg(positions, vehicle: Vehicle):
    """Angle between the chassis' up axis and the world's z axis (degrees)."""
    _, _, up = frame_axes(positions, vehicle)
    return jnp.degrees(jnp.arccos(jnp.clip(up[..., 2], -1.0, 1.0)))
