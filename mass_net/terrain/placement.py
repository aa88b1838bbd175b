"""Direct placement of the terrain balls under a heightfield (the alternative to dynamic ball meshing)."""

from __future__ import annotations

import numpy as np

from mass_net.terrain.lattice import (
    check_law,
    hex_lattice,
    lattice_bytes,
    lattice_shape,
    make_terrain,
    radius_and_spacing,
    require_balls,
)
from mass_net.terrain.model import GroundLaw, Surface, Terrain

__all__ = ["place_on_heightfield"]


def place_on_heightfield(
    surface: Surface,
    *,
    radius=None,
    wheel_radius=0.17,
    spacing=None,
    law=GroundLaw(),
    memory_budget=None,
) -> Terrain:
    """Balls placed directly under a heightfield, their tops on the surface.

    Ball ``i`` sits at hex lattice point ``(x_i, y_i)``: with ``p`` the
    surface point above it and ``n`` the unit upward normal there
    (:meth:`~mass_net.terrain.Surface.normal`), its centre is ``p - r n``, so the ball is
    tangent to the surface at ``p`` from below. At lattice spacing ``r`` the
    dips of the balls' top envelope stay below ``r - sqrt(r^2 - r^2/3) =
    0.18 r`` on flat ground (a square lattice would dip ``0.29 r``). Only
    balls whose footprint (the disk of radius ``r`` around the lattice point)
    lies inside the heightfield are kept.

    Args:
      radius: ball radius (m); default :func:`~mass_net.terrain.choose_ball_radius`
        with ``wheel_radius`` (m).
      spacing: lattice spacing (m), default ``radius``.
      law: the :class:`~mass_net.terrain.GroundLaw`, stored on the :class:`~mass_net.terrain.Terrain`.
      memory_budget: see :mod:`mass_net.memory`: the balls (:func:`~mass_net.terrain.lattice_bytes`)
        and the radius' spectrum are refused before they are allocated.
    """
    if surface.heights is None:
        raise ValueError("place_on_heightfield needs a heightfield Surface; use ball_mesh for a mesh")
    check_law(law)
    radius, spacing = radius_and_spacing(radius, spacing, surface, wheel_radius, memory_budget)
    x0, y0, x1, y1 = surface.bounds
    box = (x0 + radius, y0 + radius, x1 - radius, y1 - radius)
    cols, rows = lattice_shape(*box, spacing)
    area = max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0)
    require_balls(memory_budget, lattice_bytes(cols * rows), "place_on_heightfield", cols * rows, area, spacing)
    xy, _ = hex_lattice(*box, spacing)
    p = np.concatenate([xy, surface.height(xy[:, 0], xy[:, 1])[:, None]], axis=1)
    centers = p - radius * surface.normal(xy[:, 0], xy[:, 1])
    return make_terrain(centers, radius, law, surface)
