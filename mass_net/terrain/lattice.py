"""The hex lattice of terrain balls, and what direct placement and dynamic ball meshing share.

Both ways of making Phi(T) start from the same lattice (:func:`hex_lattice`,
sized without allocating by :func:`lattice_shape`), check their options the
same way (:func:`check_law`, :func:`radius_and_spacing`), refuse the same way
what would not fit (:func:`require_balls`) and end in :func:`make_terrain`.
"""

from __future__ import annotations

import math

import numpy as np

from mass_net import memory
from mass_net.terrain.bandwidth import choose_ball_radius
from mass_net.terrain.model import GroundLaw, Surface, Terrain

__all__ = [
    "check_law",
    "hex_lattice",
    "lattice_bytes",
    "lattice_shape",
    "make_terrain",
    "no_ball_fits",
    "radius_and_spacing",
    "require_balls",
]

# Hex lattice: rows ``spacing * sqrt(3)/2`` apart, odd rows shifted by half a spacing.
_ROW_FACTOR = math.sqrt(3.0) / 2.0
# Peak host bytes per lattice point while place_on_heightfield places its balls (measured with tracemalloc:
# 318-380; a Terrain keeps 24 per ball).
_LATTICE_PEAK = 400


def lattice_bytes(n_balls) -> int:
    """Peak host bytes (estimate) of placing ``n_balls`` balls with :func:`~mass_net.terrain.place_on_heightfield`."""
    return _LATTICE_PEAK * int(n_balls)


def lattice_shape(x0, y0, x1, y1, spacing):
    """``(columns, rows)`` of the hex lattice of ``spacing`` (m) over ``[x0, x1] x [y0, y1]`` (m), not allocated."""
    if x1 < x0 or y1 < y0:
        return 0, 0
    cols = int(math.floor((x1 - x0) / spacing + 1e-9)) + 1
    rows = int(math.floor((y1 - y0) / (spacing * _ROW_FACTOR) + 1e-9)) + 1
    return cols, rows


def hex_lattice(x0, y0, x1, y1, spacing):
    """``(xy, index)``: hex lattice points ``(n, 2)`` (m) and their ``(column, row)``; odd rows shifted by half."""
    cols, rows = lattice_shape(x0, y0, x1, y1, spacing)
    col, row = np.meshgrid(np.arange(cols), np.arange(rows))
    col, row = col.ravel(), row.ravel()
    x = x0 + spacing * (col + 0.5 * (row % 2))
    y = y0 + spacing * _ROW_FACTOR * row
    keep = x <= x1 + 1e-9 * spacing
    return np.stack([x[keep], y[keep]], axis=1), np.stack([col[keep], row[keep]], axis=1)


def check_law(law):
    """Refuse a ``law`` that is not a :class:`~mass_net.terrain.GroundLaw` (``ValueError`` naming its type)."""
    if not isinstance(law, GroundLaw):
        raise ValueError(f"law must be a GroundLaw, got {type(law).__name__}")


def radius_and_spacing(radius, spacing, surface: Surface, wheel_radius, budget):
    """``(radius, spacing)`` (m) of the balls, validated.

    ``radius=None`` chooses it from the surface's spatial bandwidth and ``wheel_radius`` (m)
    (:func:`~mass_net.terrain.choose_ball_radius`, within ``budget``); ``spacing=None`` is the radius.
    """
    if radius is None:
        radius = choose_ball_radius(surface, wheel_radius, memory_budget=budget)
    radius = float(radius)
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"radius must be positive and finite, got {radius!r}")
    spacing = radius if spacing is None else float(spacing)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ValueError(f"spacing must be positive and finite, got {spacing!r}")
    return radius, spacing


def require_balls(budget, estimate, what, n_balls, area, spacing):
    """Refuse (:class:`~mass_net.memory.OverBudget`) ``estimate`` bytes for ``n_balls`` over ``area`` (m^2).

    ``what`` names the caller; the message gives the count, footprint and lattice ``spacing`` (m).
    """
    memory.as_budget(budget).require(
        estimate,
        f"{what}: {n_balls:,} balls (footprint {area:.4g} m^2, hex lattice spacing {spacing:.4g} m)",
        "use a larger radius or spacing, or a smaller surface",
    )


def no_ball_fits(surface, radius) -> ValueError:
    """The refusal of a surface on which no ball of ``radius`` (m) fits, with the surface's bounds."""
    return ValueError(f"no ball fits on the surface (bounds {surface.bounds}) at radius {radius:.4g} m")


def make_terrain(centers, radius, law, surface) -> Terrain:
    """The :class:`~mass_net.terrain.Terrain` of balls at ``centers`` ``(n_balls, 3)`` (m) of ``radius`` (m).

    Raises:
      ValueError: no ball (``n_balls == 0``), with the surface's bounds and the radius.
    """
    if centers.shape[0] == 0:
        raise no_ball_fits(surface, radius)
    return Terrain(centers=np.ascontiguousarray(centers, np.float64), radius=float(radius), law=law, surface=surface)
