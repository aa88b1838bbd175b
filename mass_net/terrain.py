"""Terrain: the surface G(T) and its physical model Phi(T), an agglomerate of balls.

Sources (all z up, SI units): a mesh file in any format trimesh reads or a
``trimesh.Trimesh`` (:func:`from_mesh`), a heightfield array
(:func:`from_heightfield`, :func:`load_heightfield`), a plane (:func:`plane`)
and generators (:func:`hills`, :func:`rocks`). Each gives a :class:`Surface`
(a triangle net). :func:`ball_mesh` turns a surface into a :class:`Terrain`
by the paper's dynamic ball meshing, and :func:`place_on_heightfield` does it
by direct placement for heightfields; both put the balls' tops on the surface.

Geometry on the host (numpy, float64): a uniform xy grid over the triangles'
bounding boxes gives candidates for vertical ray casts (:meth:`Surface.height`)
and for exact point-to-net distances (:func:`distance_to_surface`). The
settling of the thrown balls runs in JAX (:func:`ball_mesh`).

Memory: every source and meshing function takes ``memory_budget=`` (a
:class:`mass_net.memory.Budget`, bytes, or ``None``: half this machine's
memory) and refuses (:class:`~mass_net.memory.OverBudget`) before allocating
when its estimated peak does not fit: :func:`heightfield_bytes` for a
heightfield's grids and triangle net, :func:`lattice_bytes` for the balls.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import math
import os
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from mass_net import memory

__all__ = [
    "GroundLaw",
    "Surface",
    "Terrain",
    "ball_mesh",
    "choose_ball_radius",
    "distance_to_surface",
    "from_heightfield",
    "from_mesh",
    "heightfield_bytes",
    "hills",
    "lattice_bytes",
    "load_heightfield",
    "place_on_heightfield",
    "plane",
    "rocks",
]

# Hex lattice: rows ``spacing * sqrt(3)/2`` apart, odd rows shifted by half a spacing.
_ROW_FACTOR = math.sqrt(3.0) / 2.0
# Largest number of (query, triangle) pairs handled at once by the host geometry.
_PAIR_CHUNK = 2_000_000

# Peak host bytes, measured with tracemalloc (numpy 2, float64 geometry):
# per heightfield sample while a generator and from_heightfield build the Surface (hills and plane 183-185,
# rocks 209, a float32 .npz loaded 189; the Surface keeps 80: vertices 24, faces 48, heights 8);
_SURFACE_PEAK = 216
# per sample kept by a heightfield Surface once its balls are placed (80 + 24 of cached vertex normals);
_SURFACE_HELD = 104
# per sample while choose_ball_radius reads a heightfield's spectrum (320-335, on top of the Surface);
_SPECTRUM_PEAK = 344
# per lattice point while place_on_heightfield places its balls (318-380; a Terrain keeps 24 per ball);
_LATTICE_PEAK = 400
# per byte of a mesh file while trimesh reads it (obj 10, stl 15, ply 22);
_MESH_PER_FILE_BYTE = 24
# ball_mesh: per (ball, triangle) pair of its host distance queries (at most _PAIR_CHUNK pairs at once), the pairs
# per ball, and per ball besides (9,000 to 150,000 balls on 16,000 and 64,000 faces: 235 MB to 0.8 GB, 5-25 kB/ball).
_PAIR_BYTES, _PAIRS_PER_BALL, _BALL_MESH_HOST = 350, 50, 2_000


@dataclasses.dataclass(frozen=True)
class GroundLaw:
    """The ground's interaction law with contact balls (wheels, tracks).

    Attributes:
      stiffness: N/m of the non-penetration law per contact.
      damping: N*s/m per contact.
      friction: Coulomb coefficient (-), across the wheel plane for wheels.
      rolling_resistance: coefficient along the wheel plane (-).
      slip_velocity: regularisation of the Coulomb law (m/s).
    """

    stiffness: float = 3.0e4
    damping: float = 600.0
    friction: float = 0.8
    rolling_resistance: float = 0.02
    slip_velocity: float = 0.01


@dataclasses.dataclass(frozen=True, eq=False)
class Surface:
    """A rigid triangle net G(T).

    Attributes:
      vertices: ``(n_vertices, 3)`` m.
      faces: ``(n_faces, 3)`` int vertex indices, counter-clockwise seen from above.
      heights: for a heightfield, ``(rows, cols)`` z (m) with ``z[row, col]`` at
        ``x = x0 + col * spacing``, ``y = y0 + row * spacing``; else ``None``.
      spacing: heightfield grid spacing (m), or ``None``.
      origin: heightfield ``(x0, y0)`` (m), or ``None``.
      rocks: for :func:`rocks`, ``(n_rocks, 4)`` rows ``(x, y, radius, height)``
        (m) of the rock caps; else ``None``.
    """

    vertices: np.ndarray
    faces: np.ndarray
    heights: np.ndarray | None = None
    spacing: float | None = None
    origin: tuple | None = None
    rocks: np.ndarray | None = None

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the net (m)."""
        lo = self.vertices[:, :2].min(axis=0)
        hi = self.vertices[:, :2].max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @property
    def is_heightfield(self) -> bool:
        return self.heights is not None

    @property
    def nbytes(self) -> int:
        """Bytes of its arrays, counting the vertex normals (and a mesh's triangle grid) it caches on first use."""
        arrays = (self.vertices, self.faces, self.heights, self.rocks)
        held = sum(a.nbytes for a in arrays if a is not None) + self.vertices.nbytes  # + normals, (n_vertices, 3)
        return int(held + (0 if self.heights is not None else 32 * self.n_faces))

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    @functools.cached_property
    def face_normals(self) -> np.ndarray:
        """``(n_faces, 3)`` unit normals ``(b - a) x (c - a) / |.|`` (zero for degenerate faces)."""
        a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
        n = np.cross(b - a, c - a)
        length = np.linalg.norm(n, axis=1, keepdims=True)
        return np.divide(n, length, out=np.zeros_like(n), where=length > 0)

    @functools.cached_property
    def vertex_normals(self) -> np.ndarray:
        """``(n_vertices, 3)`` unit normals at the vertices.

        Heightfields: ``(-dz/dx, -dz/dy, 1) / |.|`` with central differences
        (one-sided at the border). Meshes: the area-weighted mean of the
        adjacent face normals.
        """
        if self.heights is not None:
            dz_dy, dz_dx = np.gradient(self.heights, self.spacing)
            n = np.stack([-dz_dx, -dz_dy, np.ones_like(dz_dx)], axis=-1).reshape(-1, 3)
        else:
            a, b, c = (self.vertices[self.faces[:, k]] for k in range(3))
            weighted = np.cross(b - a, c - a)  # twice the area times the unit normal
            n = np.zeros((self.vertices.shape[0], 3))
            for k in range(3):
                n[:, k] = sum(
                    np.bincount(self.faces[:, corner], weighted[:, k], self.vertices.shape[0]) for corner in range(3)
                )
            n[np.linalg.norm(n, axis=1) == 0] = (0.0, 0.0, 1.0)
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    @functools.cached_property
    def _grid(self) -> _Grid:
        return _triangle_grid(self.vertices, self.faces)

    def height(self, x, y) -> np.ndarray:
        """Surface height z (m) at ``(x, y)`` (m), any broadcastable shapes.

        Heightfields: the piecewise-linear interpolation of the triangulation
        (in cell ``(row, col)`` with local coordinates ``u, w`` in ``[0, 1]``:
        ``z00 + u (z01 - z00) + w (z11 - z01)`` where ``u >= w``, else
        ``z00 + w (z10 - z00) + u (z11 - z10)``); points outside the grid take
        the value at the nearest border point. Meshes: the top-most triangle
        under the point (vertical ray cast), ``nan`` where there is none.
        """
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if self.heights is not None:
            return _heightfield_interpolate(self, self.heights, x, y)
        z, _, _ = _vertical_hits(self, np.stack([x.ravel(), y.ravel()], axis=1))
        return z.reshape(x.shape)

    def normal(self, x, y) -> np.ndarray:
        """Unit upward normal ``(..., 3)`` at ``(x, y)``: vertex normals interpolated like :meth:`height`.

        ``nan`` where a mesh has no triangle under the point.
        """
        x, y = np.broadcast_arrays(np.asarray(x, np.float64), np.asarray(y, np.float64))
        if self.heights is not None:
            rows, cols = self.heights.shape
            n = _heightfield_interpolate(self, self.vertex_normals.reshape(rows, cols, 3), x, y)
        else:
            _, face, weights = _vertical_hits(self, np.stack([x.ravel(), y.ravel()], axis=1))
            n = _interpolate_vertex_normals(self, face, weights).reshape(x.shape + (3,))
        return n / np.linalg.norm(n, axis=-1, keepdims=True)


@dataclasses.dataclass(frozen=True, eq=False)
class Terrain:
    """Phi(T): the balls of the terrain and its ground law.

    Attributes:
      centers: ``(n_balls, 3)`` ball centres (m); the balls' tops lie on the surface.
      radius: ball radius (m), the same for every ball.
      law: the :class:`GroundLaw`.
      surface: the :class:`Surface` the balls were made from.

    The balls are frozen (SOL): static, as the contacts treat them.
    """

    centers: np.ndarray
    radius: float
    law: GroundLaw
    surface: Surface

    @property
    def n_balls(self) -> int:
        return int(self.centers.shape[0])

    @property
    def nbytes(self) -> int:
        """Bytes of its balls and of its :class:`Surface`."""
        return int(self.centers.nbytes + self.surface.nbytes)

    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """``(x_min, y_min, x_max, y_max)`` of the ball centres (m)."""
        lo = self.centers[:, :2].min(axis=0)
        hi = self.centers[:, :2].max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])


# -- sources ------------------------------------------------------------------


def from_mesh(source, *, memory_budget=None) -> Surface:
    """A :class:`Surface` from a mesh file (any format trimesh reads) or a ``trimesh.Trimesh``.

    Files are read with ``trimesh.load(path, force="mesh")`` (scenes are
    merged into one mesh). Duplicate vertices are merged (STL stores each
    triangle's corners separately), degenerate faces dropped, and every face
    whose normal points down (``n_z < 0``) is flipped so that normals point
    up: the terrain is z up. A file whose reading would not fit in
    ``memory_budget`` (:mod:`mass_net.memory`; estimated from its size) is
    refused before it is read.

    Raises:
      ValueError: a missing or unreadable file, a mesh without faces, or
        non-finite vertices, naming the file.
    """
    import trimesh

    if isinstance(source, trimesh.Trimesh):
        name = "the given trimesh.Trimesh"
        mesh = source
    elif isinstance(source, str | os.PathLike):
        path = Path(source)
        name = f"mesh file {str(path)!r}"
        if not path.is_file():
            raise ValueError(f"{name} does not exist or is not a file")
        size = path.stat().st_size
        _require(
            memory_budget,
            _MESH_PER_FILE_BYTE * size,
            f"reading {name} ({memory.format_bytes(size)})",
            "use a smaller mesh (fewer faces)",
        )
        try:
            mesh = trimesh.load(path, force="mesh", process=False)
        except Exception as error:  # trimesh raises many types on bad files
            raise ValueError(f"{name} could not be read as a mesh: {type(error).__name__}: {error}") from error
        if not isinstance(mesh, trimesh.Trimesh):
            raise ValueError(f"{name} did not give a triangle mesh (got {type(mesh).__name__})")
    else:
        raise ValueError(f"from_mesh needs a path or a trimesh.Trimesh, got {type(source).__name__}")
    vertices = np.asarray(mesh.vertices, np.float64).reshape(-1, 3)
    faces = np.asarray(mesh.faces, np.int64).reshape(-1, 3)
    if faces.shape[0] == 0:
        raise ValueError(f"{name} is empty: it has no faces ({vertices.shape[0]} vertices)")
    if faces.min() < 0 or faces.max() >= vertices.shape[0]:
        raise ValueError(f"{name}: face indices out of range [0, {vertices.shape[0]}): {faces.min()}..{faces.max()}")
    bad = ~np.all(np.isfinite(vertices), axis=1)
    if np.any(bad):
        raise ValueError(
            f"{name} has {int(bad.sum())} non-finite vertices (first: index {int(np.argmax(bad))}, "
            f"{vertices[np.argmax(bad)].tolist()})"
        )
    merged = trimesh.Trimesh(vertices, faces, process=False)
    merged.merge_vertices()
    vertices = np.asarray(merged.vertices, np.float64)
    faces = np.asarray(merged.faces, np.int64)
    a, b, c = (vertices[faces[:, k]] for k in range(3))
    n = np.cross(b - a, c - a)
    area2 = np.linalg.norm(n, axis=1)
    scale = max(float(np.ptp(vertices, axis=0).max()), 1e-300)
    keep = area2 > 1e-14 * scale * scale
    if not np.any(keep):
        raise ValueError(f"{name} has only degenerate (zero-area) faces ({faces.shape[0]} faces)")
    faces, n = faces[keep], n[keep]
    down = n[:, 2] < 0
    faces[down] = faces[down][:, [0, 2, 1]]
    used = np.unique(faces)
    remap = np.full(vertices.shape[0], -1, np.int64)
    remap[used] = np.arange(used.size)
    return Surface(vertices=vertices[used], faces=remap[faces])


def from_heightfield(z, spacing, origin=(0.0, 0.0), *, memory_budget=None) -> Surface:
    """A heightfield :class:`Surface`: ``z[row, col]`` (m) at ``x = x0 + col*spacing``, ``y = y0 + row*spacing``.

    Each grid cell becomes two triangles, both counter-clockwise seen from
    above: ``(v00, v01, v11)`` and ``(v00, v11, v10)`` (``v_rc``: row offset
    ``r``, column offset ``c``).

    Args:
      z: ``(rows, cols)`` heights (m), at least 2 x 2, finite.
      spacing: grid spacing (m), positive.
      origin: ``(x0, y0)`` (m) of ``z[0, 0]``.
      memory_budget: see :mod:`mass_net.memory`: the triangle net
        (:func:`heightfield_bytes`) is refused before it is allocated.
    """
    shape = np.shape(z)
    if len(shape) != 2:
        raise ValueError(f"a heightfield must be a 2-D array (rows, cols), got shape {shape}")
    if shape[0] < 2 or shape[1] < 2:
        raise ValueError(f"a heightfield needs at least 2 x 2 samples, got shape {shape}")
    _require(
        memory_budget,
        heightfield_bytes(*shape),
        f"a heightfield of {shape[0]:,} x {shape[1]:,} samples",
        "use a smaller or coarser heightfield",
    )
    z = np.asarray(z, np.float64)
    bad = ~np.isfinite(z)
    if np.any(bad):
        row, col = np.argwhere(bad)[0]
        raise ValueError(
            f"heightfield of shape {z.shape} has {int(bad.sum())} non-finite values (first at [{row}, {col}]: "
            f"{z[row, col]})"
        )
    spacing = float(spacing)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ValueError(f"heightfield spacing must be positive and finite, got {spacing!r}")
    origin = tuple(float(o) for o in np.asarray(origin, np.float64).ravel())
    if len(origin) != 2 or not all(math.isfinite(o) for o in origin):
        raise ValueError(f"heightfield origin must be two finite numbers (x0, y0), got {origin!r}")
    rows, cols = z.shape
    yy, xx = np.meshgrid(origin[1] + spacing * np.arange(rows), origin[0] + spacing * np.arange(cols), indexing="ij")
    vertices = np.stack([xx.ravel(), yy.ravel(), z.ravel()], axis=1)
    v00 = (np.arange(rows - 1)[:, None] * cols + np.arange(cols - 1)[None, :]).ravel()
    v01, v10, v11 = v00 + 1, v00 + cols, v00 + cols + 1
    faces = np.concatenate([np.stack([v00, v01, v11], axis=1), np.stack([v00, v11, v10], axis=1)])
    return Surface(vertices=vertices, faces=faces.astype(np.int64), heights=z.copy(), spacing=spacing, origin=origin)


def _stored_shape(path, suffix):
    """The shape of the heights in a ``.npy`` or ``.npz`` from its header, without reading them (or ``None``)."""
    import zipfile

    fmt = np.lib.format
    try:
        with contextlib.ExitStack() as stack:
            if suffix == ".npy":
                f = stack.enter_context(open(path, "rb"))
            else:
                f = stack.enter_context(stack.enter_context(zipfile.ZipFile(path)).open("z.npy"))
            version = fmt.read_magic(f)
            read = {(1, 0): fmt.read_array_header_1_0, (2, 0): fmt.read_array_header_2_0}.get(version)
            return None if read is None else tuple(read(f)[0])
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return None


def load_heightfield(path, spacing=None, *, memory_budget=None) -> Surface:
    """A heightfield :class:`Surface` from a ``.npy`` or ``.npz`` file.

    ``.npy``: the ``(rows, cols)`` height array (m); ``spacing`` (m) is then
    required. ``.npz``: arrays ``z`` and ``spacing`` (a scalar), optionally
    ``origin`` ``(x0, y0)``; an explicit ``spacing`` argument overrides the file's.
    A heightfield that would not fit in ``memory_budget`` (:mod:`mass_net.memory`)
    is refused from the array's header, before it is read.
    """
    path = Path(path)
    if not path.is_file():
        raise ValueError(f"heightfield file {str(path)!r} does not exist or is not a file")
    suffix = path.suffix.lower()
    if suffix not in (".npy", ".npz"):
        raise ValueError(f"heightfield file {str(path)!r}: unknown suffix {suffix!r}; use .npy or .npz")
    shape = _stored_shape(path, suffix)
    if shape is not None and len(shape) == 2:
        _require(
            memory_budget,
            heightfield_bytes(*shape),
            f"heightfield file {str(path)!r} of {shape[0]:,} x {shape[1]:,} samples",
            "use a smaller or coarser heightfield",
        )
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as error:
        raise ValueError(
            f"heightfield file {str(path)!r} could not be read: {type(error).__name__}: {error}"
        ) from error
    origin = (0.0, 0.0)
    if suffix == ".npy":
        z = data
        if spacing is None:
            raise ValueError(f"heightfield file {str(path)!r} is a bare array: pass spacing= (m)")
    else:
        with data:
            keys = sorted(data.files)
            if "z" not in keys:
                raise ValueError(f"heightfield file {str(path)!r} has no array 'z' (arrays: {keys})")
            z = data["z"]
            if spacing is None:
                if "spacing" not in keys:
                    raise ValueError(
                        f"heightfield file {str(path)!r} has no array 'spacing' (arrays: {keys}); pass spacing="
                    )
                spacing = data["spacing"]
            if "origin" in keys:
                origin = data["origin"]
    spacing = np.asarray(spacing, np.float64)
    if spacing.size != 1:
        raise ValueError(f"heightfield file {str(path)!r}: 'spacing' must be a scalar, got shape {spacing.shape}")
    try:
        return from_heightfield(z, float(spacing.ravel()[0]), origin, memory_budget=memory_budget)
    except ValueError as error:
        raise ValueError(f"heightfield file {str(path)!r}: {error}") from error


def heightfield_bytes(rows, cols) -> int:
    """Peak host bytes (estimate) of building a ``rows x cols`` heightfield :class:`Surface`.

    What a generator (:func:`plane`, :func:`hills`, :func:`rocks`) or
    :func:`from_heightfield` allocates: the height grid and its temporaries,
    the vertices ``(rows cols, 3)`` and the two triangles per cell
    ``(2 (rows - 1) (cols - 1), 3)``; within 20 % of the measured peak.
    """
    return _SURFACE_PEAK * int(rows) * int(cols)


def lattice_bytes(n_balls) -> int:
    """Peak host bytes (estimate) of placing ``n_balls`` terrain balls with :func:`place_on_heightfield`."""
    return _LATTICE_PEAK * int(n_balls)


def _require(budget, estimate, what, advice):
    memory.as_budget(budget).require(estimate, what, advice)


def _grid_shape(size, spacing, what):
    """``(size, spacing, cols, rows)`` of a generated patch, validated, without allocating."""
    size = tuple(float(s) for s in np.asarray(size, np.float64).ravel())
    if len(size) != 2 or not all(s > 0 and math.isfinite(s) for s in size):
        raise ValueError(f"{what}: size must be two positive lengths (x, y) in m, got {size!r}")
    spacing = float(spacing)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ValueError(f"{what}: spacing must be positive and finite, got {spacing!r}")
    cols = max(int(round(size[0] / spacing)) + 1, 2)
    rows = max(int(round(size[1] / spacing)) + 1, 2)
    return size, spacing, cols, rows


def _require_grid(budget, size, spacing, what, *, per_sample=0, extra=0):
    """Refuse a generated patch whose grids would not fit.

    ``per_sample``: bytes per sample beyond a plain heightfield's; ``extra``: bytes besides.
    """
    size, spacing, cols, rows = _grid_shape(size, spacing, what)
    _require(
        budget,
        heightfield_bytes(rows, cols) + per_sample * rows * cols + extra,
        f"{what}: a heightfield of {rows:,} x {cols:,} samples ({size[0]:g} x {size[1]:g} m at spacing {spacing:g} m)",
        "use a smaller size or a larger spacing",
    )


def _grid_axes(size, spacing, origin, what):
    size, spacing, cols, rows = _grid_shape(size, spacing, what)
    if origin is None:
        origin = (-0.5 * (cols - 1) * spacing, -0.5 * (rows - 1) * spacing)
    origin = tuple(float(o) for o in origin)
    x = origin[0] + spacing * np.arange(cols)
    y = origin[1] + spacing * np.arange(rows)
    return size, spacing, origin, x, y


def plane(size=(20.0, 12.0), *, spacing=0.5, height=0.0, origin=None, memory_budget=None) -> Surface:
    """A flat heightfield at ``z = height`` (m).

    ``size`` ``(x, y)`` (m) is rounded to whole cells of ``spacing`` (m);
    ``origin`` ``(x0, y0)`` defaults to centring the patch on ``(0, 0)``;
    ``memory_budget``: see :mod:`mass_net.memory` (refused before allocating).
    """
    _require_grid(memory_budget, size, spacing, "plane")
    _, spacing, origin, x, y = _grid_axes(size, spacing, origin, "plane")
    return from_heightfield(np.full((y.size, x.size), float(height)), spacing, origin, memory_budget=memory_budget)


def _gaussian_bumps(x, y, size, origin, n_bumps, rng):
    """Sum of ``n_bumps`` Gaussians ``a_i exp(-|p - c_i|^2 / (2 s_i^2))`` with random signs, unnormalised."""
    typical = math.sqrt(size[0] * size[1] / n_bumps)
    sigma = rng.uniform(0.25, 0.5, n_bumps) * typical
    cx = rng.uniform(origin[0] - 0.5 * typical, origin[0] + size[0] + 0.5 * typical, n_bumps)
    cy = rng.uniform(origin[1] - 0.5 * typical, origin[1] + size[1] + 0.5 * typical, n_bumps)
    amplitude = rng.uniform(-1.0, 1.0, n_bumps)
    z = np.zeros((y.size, x.size))
    for a, s, px, py in zip(amplitude, sigma, cx, cy):
        z += a * np.exp(-((x[None, :] - px) ** 2 + (y[:, None] - py) ** 2) / (2.0 * s * s))
    return z


def hills(
    size=(20.0, 12.0), height=0.4, *, seed=1, n_bumps=None, spacing=None, origin=None, memory_budget=None
) -> Surface:
    """Smooth rolling hills: a sum of Gaussian bumps and hollows, peak to trough ``height`` (m).

    ``z = height (h - min h) / (max h - min h)`` with
    ``h = sum_i a_i exp(-|p - c_i|^2 / (2 s_i^2))``, ``a_i ~ U(-1, 1)``,
    centres uniform over the patch (plus a margin), widths
    ``s_i ~ U(0.25, 0.5) sqrt(area / n_bumps)``; drawn from
    ``numpy.random.default_rng(seed)``, so a seed always gives the same hills.

    Args:
      size: ``(x, y)`` extent (m), rounded to whole cells.
      height: peak-to-trough relief (m); the trough is at ``z = 0``.
      n_bumps: number of bumps (default ``max(1, round(area / 10 m^2))``);
        more bumps on the same area are narrower, a finer relief.
      spacing: grid spacing (m), default ``min(0.1, s_min / 5)``.
      origin: ``(x0, y0)`` (m); default centres the patch on ``(0, 0)``.
      memory_budget: see :mod:`mass_net.memory`: the grids (:func:`heightfield_bytes`)
        and the bumps' parameters are refused before they are allocated.
    """
    size_ = tuple(float(s) for s in np.asarray(size, np.float64).ravel())
    if len(size_) != 2 or not all(s > 0 and math.isfinite(s) for s in size_):
        raise ValueError(f"hills: size must be two positive lengths (x, y) in m, got {size!r}")
    if not (height >= 0 and math.isfinite(height)):
        raise ValueError(f"hills: height must be non-negative and finite, got {height!r}")
    if n_bumps is None:
        n_bumps = max(1, int(round(size_[0] * size_[1] / 10.0)))
    if int(n_bumps) < 1:
        raise ValueError(f"hills: n_bumps must be at least 1, got {n_bumps!r}")
    n_bumps = int(n_bumps)
    if spacing is None:
        spacing = min(0.1, 0.25 * math.sqrt(size_[0] * size_[1] / n_bumps) / 5.0)
    _require_grid(memory_budget, size_, spacing, "hills", extra=5 * 8 * n_bumps)  # 5 draws of n_bumps floats
    size_, spacing, origin, x, y = _grid_axes(size_, spacing, origin, "hills")
    rng = np.random.default_rng(seed)
    z = _gaussian_bumps(x, y, size_, origin, n_bumps, rng)
    relief = z.max() - z.min()
    z = (z - z.min()) * (height / relief) if relief > 0 else np.zeros_like(z)
    return from_heightfield(z, spacing, origin, memory_budget=memory_budget)


def rocks(
    size=(20.0, 12.0),
    *,
    n_rocks=10,
    seed=1,
    radius_range=(0.1, 0.3),
    base_height=0.0,
    spacing=None,
    origin=None,
    memory_budget=None,
) -> Surface:
    """Rock caps on flat (``base_height = 0``) or gently hilly ground.

    Each rock ``i`` is a smooth cap ``h_i (1 - d^2 / rho_i^2)^2`` for ``d < rho_i``
    (``d`` the horizontal distance to its centre; the slope vanishes at its
    foot), ``rho_i ~ U(radius_range)``, ``h_i ~ U(0.3, 0.6) rho_i``; the ground
    is ``base + max_i cap_i`` with ``base`` :func:`hills` of relief
    ``base_height`` (same seed). The rocks are recorded in
    :attr:`Surface.rocks` as rows ``(x, y, radius, height)`` (m).

    Args:
      spacing: grid spacing (m), default ``min(0.1, radius_range[0] / 4)``.
      Others as in :func:`hills`.
    """
    lo, hi = (float(v) for v in radius_range)
    if not (0 < lo <= hi and math.isfinite(hi)):
        raise ValueError(f"rocks: radius_range must satisfy 0 < min <= max, got {radius_range!r}")
    if int(n_rocks) < 0:
        raise ValueError(f"rocks: n_rocks must be non-negative, got {n_rocks!r}")
    if not (base_height >= 0 and math.isfinite(base_height)):
        raise ValueError(f"rocks: base_height must be non-negative and finite, got {base_height!r}")
    if spacing is None:
        spacing = min(0.1, lo / 4.0)
    size_, _, _, _ = _grid_shape(size, spacing, "rocks")
    n_bumps = max(1, int(round(size_[0] * size_[1] / 10.0))) if base_height > 0 else 0
    _require_grid(memory_budget, size_, spacing, "rocks", extra=40 * (n_bumps + int(n_rocks)))
    size_, spacing, origin, x, y = _grid_axes(size, spacing, origin, "rocks")
    rng = np.random.default_rng(seed)
    if base_height > 0:
        base = _gaussian_bumps(x, y, size_, origin, n_bumps, rng)
        base = (base - base.min()) * (base_height / max(np.ptp(base), 1e-300))
    else:
        base = np.zeros((y.size, x.size))
    n_rocks = int(n_rocks)
    radius = rng.uniform(lo, hi, n_rocks)
    cx = rng.uniform(origin[0] + radius, origin[0] + size_[0] - radius)
    cy = rng.uniform(origin[1] + radius, origin[1] + size_[1] - radius)
    cap_height = rng.uniform(0.3, 0.6, n_rocks) * radius
    caps = np.zeros_like(base)
    for px, py, rho, h in zip(cx, cy, radius, cap_height):
        d2 = ((x[None, :] - px) ** 2 + (y[:, None] - py) ** 2) / (rho * rho)
        caps = np.maximum(caps, h * np.clip(1.0 - d2, 0.0, None) ** 2)
    surface = from_heightfield(base + caps, spacing, origin, memory_budget=memory_budget)
    table = np.stack([cx, cy, radius, cap_height], axis=1) if n_rocks else np.zeros((0, 4))
    return dataclasses.replace(surface, rocks=table)


# -- host geometry: grid, ray casts, exact distances ----------------------------


@dataclasses.dataclass(frozen=True, eq=False)
class _Grid:
    """Uniform xy grid of boxes (CSR): ``items[start[c]:start[c + 1]]`` overlap cell ``c = ix * ny + iy``."""

    origin: np.ndarray
    cell: float
    shape: tuple[int, int]
    start: np.ndarray
    items: np.ndarray


def _cell_range(lo, hi, origin, cell, shape):
    i0 = np.floor((lo - origin) / cell).astype(np.int64)
    i1 = np.floor((hi - origin) / cell).astype(np.int64)
    outside = np.any((i1 < 0) | (i0 >= np.asarray(shape)), axis=1)
    i0 = np.clip(i0, 0, np.asarray(shape) - 1)
    i1 = np.clip(i1, 0, np.asarray(shape) - 1)
    return i0, i1, outside


def _expand_ranges(i0, i1, valid):
    """``(owner, ix, iy)`` for every cell of every box ``[i0, i1]`` (inclusive) with ``valid``."""
    width = np.where(valid, i1[:, 0] - i0[:, 0] + 1, 0)
    count = width * np.where(valid, i1[:, 1] - i0[:, 1] + 1, 0)
    owner = np.repeat(np.arange(i0.shape[0]), count)
    local = np.arange(owner.size) - np.repeat(np.cumsum(count) - count, count)
    w = width[owner]
    return owner, i0[owner, 0] + local % w, i0[owner, 1] + local // w


def _build_grid(lo, hi, cell) -> _Grid:
    origin = lo.min(axis=0)
    extent = hi.max(axis=0) - origin
    shape = tuple(int(s) for s in np.floor(extent / cell).astype(np.int64) + 1)
    i0, i1, _ = _cell_range(lo, hi, origin, cell, shape)
    owner, ix, iy = _expand_ranges(i0, i1, np.ones(lo.shape[0], bool))
    cell_id = ix * shape[1] + iy
    order = np.argsort(cell_id, kind="stable")
    start = np.concatenate([[0], np.cumsum(np.bincount(cell_id, minlength=shape[0] * shape[1]))])
    return _Grid(origin, float(cell), shape, start, owner[order])


def _triangle_grid(vertices, faces) -> _Grid:
    tri = vertices[faces][:, :, :2]
    lo, hi = tri.min(axis=1), tri.max(axis=1)
    extent = np.median((hi - lo).max(axis=1))
    span = (hi.max(axis=0) - lo.min(axis=0)).max()
    area = np.prod(np.maximum(hi.max(axis=0) - lo.min(axis=0), 1e-12))
    # no more cells than triangles, and cells about one triangle wide
    cell = max(float(extent), math.sqrt(area / faces.shape[0]), 1e-9 * max(span, 1.0))
    return _build_grid(lo, hi, cell)


def _query_pairs(grid, lo, hi):
    """Chunks of ``(query, item)`` pairs: items in the cells overlapped by the boxes ``[lo, hi]`` (query order)."""
    n = lo.shape[0]
    i0, i1, outside = _cell_range(lo, hi, grid.origin, grid.cell, grid.shape)
    cells = np.where(outside, 0, (i1[:, 0] - i0[:, 0] + 1) * (i1[:, 1] - i0[:, 1] + 1))
    # bound the pairs per chunk by the cells' mean occupancy
    per_cell = max(grid.items.size / max(grid.start.size - 1, 1), 1.0)
    cost = np.cumsum(cells * per_cell + 1)
    begin = 0
    while begin < n:
        end = int(np.searchsorted(cost, (cost[begin - 1] if begin else 0) + _PAIR_CHUNK, side="right"))
        end = min(max(end, begin + 1), n)
        sl = slice(begin, end)
        owner, ix, iy = _expand_ranges(i0[sl], i1[sl], ~outside[sl])
        cell_id = ix * grid.shape[1] + iy
        first = grid.start[cell_id]
        count = grid.start[cell_id + 1] - first
        query = np.repeat(owner, count)
        local = np.arange(query.size) - np.repeat(np.cumsum(count) - count, count)
        yield query + begin, grid.items[np.repeat(first, count) + local]
        begin = end


def _closest_weights(p, a, ab, ac, xp):
    """Barycentric ``(v, w)`` of the point of triangle ``(a, a + ab, a + ac)`` closest to ``p``.

    Ericson, *Real-Time Collision Detection* 5.1.5, vectorised: the Voronoi
    regions (vertices, edges, interior) are tested with dot products only, and
    the closest point is ``a + v ab + w ac``. Vectors are tuples of 3 arrays;
    ``xp`` is ``numpy`` or ``jax.numpy``.
    """
    ap = tuple(pk - ak for pk, ak in zip(p, a))
    d1 = ab[0] * ap[0] + ab[1] * ap[1] + ab[2] * ap[2]
    d2 = ac[0] * ap[0] + ac[1] * ap[1] + ac[2] * ap[2]
    abab = ab[0] * ab[0] + ab[1] * ab[1] + ab[2] * ab[2]
    acac = ac[0] * ac[0] + ac[1] * ac[1] + ac[2] * ac[2]
    abac = ab[0] * ac[0] + ab[1] * ac[1] + ab[2] * ac[2]
    d3, d4 = d1 - abab, d2 - abac  # ab.bp, ac.bp with bp = ap - ab
    d5, d6 = d1 - abac, d2 - acac  # ab.cp, ac.cp with cp = ap - ac
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2

    def ratio(num, den):
        ok = den != 0
        return xp.where(ok, num / xp.where(ok, den, 1.0), 0.0)

    zero = xp.zeros_like(d1)
    one = xp.ones_like(d1)
    den = va + vb + vc
    v, w = ratio(vb, den), ratio(vc, den)  # interior
    # regions in reverse order of Ericson's tests, so that the first test wins
    t = ratio(d4 - d3, (d4 - d3) + (d5 - d6))
    edge_bc = (va <= 0) & (d4 - d3 >= 0) & (d5 - d6 >= 0)
    v, w = xp.where(edge_bc, 1.0 - t, v), xp.where(edge_bc, t, w)
    t = ratio(d2, d2 - d6)
    edge_ac = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    v, w = xp.where(edge_ac, zero, v), xp.where(edge_ac, t, w)
    vertex_c = (d6 >= 0) & (d5 <= d6)
    v, w = xp.where(vertex_c, zero, v), xp.where(vertex_c, one, w)
    t = ratio(d1, d1 - d3)
    edge_ab = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    v, w = xp.where(edge_ab, t, v), xp.where(edge_ab, zero, w)
    vertex_b = (d3 >= 0) & (d4 <= d3)
    v, w = xp.where(vertex_b, one, v), xp.where(vertex_b, zero, w)
    vertex_a = (d1 <= 0) & (d2 <= 0)
    v, w = xp.where(vertex_a, zero, v), xp.where(vertex_a, zero, w)
    return v, w


def _pair_distances(vertices, faces, points, query, tri):
    """Squared distance from ``points[query]`` to triangles ``tri`` (numpy, float64)."""
    a = vertices[faces[tri, 0]]
    ab = vertices[faces[tri, 1]] - a
    ac = vertices[faces[tri, 2]] - a
    p = points[query]
    v, w = _closest_weights(tuple(p.T), tuple(a.T), tuple(ab.T), tuple(ac.T), np)
    diff = a + v[:, None] * ab + w[:, None] * ac - p
    return np.einsum("ij,ij->i", diff, diff)


def _segment_min(query, values, n, fill):
    """``out[q] = min(values[query == q])``, ``fill`` where none; ``query`` sorted."""
    out = np.full(n, fill, np.float64)
    if query.size:
        starts = np.flatnonzero(np.concatenate([[True], query[1:] != query[:-1]]))
        out[query[starts]] = np.minimum.reduceat(values, starts)
    return out


def _distances(surface, points):
    """Exact distance (m) from ``(n, 3)`` points to the triangle net.

    An upper bound ``U`` comes from the triangles around each point's grid
    cell (or from the nearest vertex when that is empty); every triangle
    within ``U`` has its xy box within ``U`` of the point, so the triangles of
    the cells overlapping ``[p - U, p + U]`` contain the nearest one.
    """
    points = np.asarray(points, np.float64).reshape(-1, 3)
    n = points.shape[0]
    grid = surface._grid
    vertices, faces = surface.vertices, surface.faces
    xy = points[:, :2]
    best = np.full(n, np.inf)
    for query, tri in _query_pairs(grid, xy - grid.cell, xy + grid.cell):
        best = np.minimum(best, _segment_min(query, _pair_distances(vertices, faces, points, query, tri), n, np.inf))
    far = np.flatnonzero(~np.isfinite(best))
    chunk = max(1, _PAIR_CHUNK // max(vertices.shape[0], 1))
    for begin in range(0, far.size, chunk):
        idx = far[begin : begin + chunk]
        d = points[idx, None, :] - vertices[None, :, :]
        best[idx] = np.einsum("ijk,ijk->ij", d, d).min(axis=1)
    bound = np.sqrt(best) * (1.0 + 1e-9) + 1e-12
    for query, tri in _query_pairs(grid, xy - bound[:, None], xy + bound[:, None]):
        best = np.minimum(best, _segment_min(query, _pair_distances(vertices, faces, points, query, tri), n, np.inf))
    return np.sqrt(best)


def distance_to_surface(surface: Surface, points) -> np.ndarray:
    """Exact Euclidean distance ``(n,)`` (m) from ``(n, 3)`` points (m) to the triangle net.

    ``min_t |p - q_t(p)|`` over the triangles ``t``, ``q_t`` the closest
    point of ``t`` (Ericson's algorithm); candidates come from a uniform xy
    grid over the triangles, so the cost per point does not grow with the
    surface's area.
    """
    points = np.asarray(points, np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must have shape (n, 3), got {points.shape}")
    if not np.all(np.isfinite(points)):
        raise ValueError("points must be finite")
    return _distances(surface, points)


def _vertical_hits(surface, xy):
    """Top-most triangle under each ``(n, 2)`` point: ``(z, face, weights)``.

    ``weights``: ``(n, 3)`` barycentric weights of the hit on the face's
    vertices; ``z = nan``, ``face = -1`` where no triangle covers the point.
    """
    xy = np.asarray(xy, np.float64).reshape(-1, 2)
    n = xy.shape[0]
    vertices, faces = surface.vertices, surface.faces
    z = np.full(n, np.nan)
    face = np.full(n, -1, np.int64)
    weights = np.zeros((n, 3))
    if n == 0:
        return z, face, weights
    scale = max(float(np.ptp(vertices[:, :2], axis=0).max()), 1.0)
    for query, tri in _query_pairs(surface._grid, xy, xy):
        a = vertices[faces[tri, 0]]
        b = vertices[faces[tri, 1]]
        c = vertices[faces[tri, 2]]
        p = xy[query]
        # 2-D barycentric coordinates (sign-independent of the winding)
        det = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])
        ok = np.abs(det) > 1e-14 * scale * scale
        inv = np.where(ok, 1.0 / np.where(ok, det, 1.0), 0.0)
        wb = ((p[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (c[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1])) * inv
        wc = ((b[:, 0] - a[:, 0]) * (p[:, 1] - a[:, 1]) - (p[:, 0] - a[:, 0]) * (b[:, 1] - a[:, 1])) * inv
        wa = 1.0 - wb - wc
        eps = 1e-9
        inside = ok & (wa >= -eps) & (wb >= -eps) & (wc >= -eps)
        if not np.any(inside):
            continue
        q, t = query[inside], tri[inside]
        w = np.clip(np.stack([wa[inside], wb[inside], wc[inside]], axis=1), 0.0, None)
        w /= w.sum(axis=1, keepdims=True)
        zt = np.einsum("ij,ij->i", w, vertices[faces[t], 2])
        order = np.lexsort((-zt, q))
        q, t, w, zt = q[order], t[order], w[order], zt[order]
        first = np.concatenate([[True], q[1:] != q[:-1]])
        q, t, w, zt = q[first], t[first], w[first], zt[first]
        better = ~(zt <= z[q])  # nan (no hit yet) compares false
        z[q[better]], face[q[better]], weights[q[better]] = zt[better], t[better], w[better]
    return z, face, weights


def _interpolate_vertex_normals(surface, face, weights):
    """``sum_k w_k n_k`` over the face's vertex normals (not normalised; ``nan`` where ``face < 0``)."""
    normals = surface.vertex_normals
    f = np.maximum(face, 0)
    n = np.einsum("ij,ijk->ik", weights, normals[surface.faces[f]])
    n[face < 0] = np.nan
    return n


def _heightfield_interpolate(surface, values, x, y):
    """Piecewise-linear interpolation of per-node ``values`` ``(rows, cols, ...)`` on the triangulation."""
    rows, cols = surface.heights.shape
    u = np.clip((x - surface.origin[0]) / surface.spacing, 0.0, cols - 1)
    w = np.clip((y - surface.origin[1]) / surface.spacing, 0.0, rows - 1)
    c = np.clip(np.floor(u).astype(np.int64), 0, cols - 2)
    r = np.clip(np.floor(w).astype(np.int64), 0, rows - 2)
    fu, fw = u - c, w - r
    extra = (None,) * (values.ndim - 2)
    fu_, fw_ = fu[(...,) + extra], fw[(...,) + extra]
    z00, z01, z10, z11 = values[r, c], values[r, c + 1], values[r + 1, c], values[r + 1, c + 1]
    lower = z00 + fu_ * (z01 - z00) + fw_ * (z11 - z01)  # triangle (v00, v01, v11): u >= w
    upper = z00 + fw_ * (z10 - z00) + fu_ * (z11 - z10)  # triangle (v00, v11, v10): w > u
    return np.where((fu >= fw)[(...,) + extra], lower, upper)


# -- ball radius --------------------------------------------------------------


def _sampled_shape(surface):
    """``(rows, cols, spacing)`` of :func:`_sampled_heights`' grid, without rasterising."""
    if surface.heights is not None:
        return (*surface.heights.shape, float(surface.spacing))
    x0, y0, x1, y1 = surface.bounds
    edges = surface.vertices[surface.faces[:, [1, 2, 0]], :2] - surface.vertices[surface.faces, :2]
    spacing = float(np.median(np.linalg.norm(edges, axis=-1)))
    spacing = max(spacing, math.sqrt((x1 - x0) * (y1 - y0) / 1_000_000), 1e-9)
    return max(int((y1 - y0) / spacing) + 1, 2), max(int((x1 - x0) / spacing) + 1, 2), spacing


def _sampled_heights(surface):
    """``(z, spacing)``: the heightfield, or the mesh rasterised by vertical ray casts (holes at the mean)."""
    if surface.heights is not None:
        return surface.heights, float(surface.spacing)
    x0, y0, _, _ = surface.bounds
    rows, cols, spacing = _sampled_shape(surface)
    yy, xx = np.meshgrid(y0 + spacing * np.arange(rows), x0 + spacing * np.arange(cols), indexing="ij")
    z = surface.height(xx, yy)
    finite = np.isfinite(z)
    z = np.where(finite, z, z[finite].mean() if np.any(finite) else 0.0)
    return z, spacing


def _relief_scales(z, spacing, tolerance):
    """``(lambda_min, kappa_convex, kappa_concave)`` of a heightfield (m, 1/m, 1/m).

    The relief (``z`` less its best-fit plane) is mirrored into a periodic
    field (no edge leakage) and Fourier transformed; ``L_k`` keeps its
    components of radial frequency at most ``k`` (cycles/m).
    ``lambda_min = 1 / k*`` with ``k*`` the smallest cutoff (on a geometric
    grid of ratio 1.1, by bisection) such that ``max |z - L_k z| <= tolerance``
    everywhere: what is finer than ``lambda_min`` is nowhere taller than the
    tolerance, so a few rocks count even on a large flat patch (judged a
    wavelength ``1 / k`` away from the border, where the mirror's kinks ring).
    ``inf`` for a plane. The curvatures are the largest principal curvatures
    (``-min eig H`` on hill tops, ``max eig H`` in hollows, ``H`` the Hessian)
    of the relief smoothed by ``exp(-k^2 / (2 k*^2))``.
    """
    rows, cols = z.shape
    yy, xx = np.mgrid[0:rows, 0:cols]
    design = np.stack([xx.ravel(), yy.ravel(), np.ones(z.size)], axis=1)
    coef, *_ = np.linalg.lstsq(design, z.ravel(), rcond=None)
    relief = z - (design @ coef).reshape(z.shape)
    if np.abs(relief).max() <= tolerance:
        return math.inf, 0.0, 0.0
    mirrored = np.concatenate([relief, relief[:, ::-1]], axis=1)
    mirrored = np.concatenate([mirrored, mirrored[::-1]], axis=0)
    spectrum = np.fft.rfft2(mirrored)
    kx = np.fft.rfftfreq(mirrored.shape[1], spacing)
    ky = np.fft.fftfreq(mirrored.shape[0], spacing)
    k = np.hypot(kx[None, :], ky[:, None])

    def residual(cutoff):
        low = np.fft.irfft2(np.where(k <= cutoff, spectrum, 0.0), s=mirrored.shape)[:rows, :cols]
        # the mirror's slope kinks at the border ring for about a wavelength: judge the interior
        margin = min(int(math.ceil(1.0 / (cutoff * spacing))), (rows - 1) // 4, (cols - 1) // 4)
        return np.abs(relief - low)[margin : rows - margin, margin : cols - margin].max()

    k_low = 1.0 / (spacing * max(mirrored.shape))
    cutoffs = k_low * 1.1 ** np.arange(int(np.ceil(np.log(k.max() / k_low) / np.log(1.1))) + 1)
    lo, hi = -1, cutoffs.size - 1  # residual(cutoffs[hi]) ~ 0: every component kept
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (lo, mid) if residual(cutoffs[mid]) <= tolerance else (mid, hi)
    k_star = float(cutoffs[hi])
    smooth = spectrum * np.exp(-0.5 * (k / k_star) ** 2)
    wx, wy = 2.0 * np.pi * kx[None, :], 2.0 * np.pi * ky[:, None]
    second = [np.fft.irfft2(-a * b * smooth, s=mirrored.shape)[:rows, :cols] for a, b in ((wx, wx), (wy, wy), (wx, wy))]
    zxx, zyy, zxy = second
    mean, spread = 0.5 * (zxx + zyy), np.sqrt(0.25 * (zxx - zyy) ** 2 + zxy**2)
    return 1.0 / k_star, float(max(0.0, -(mean - spread).min())), float(max(0.0, (mean + spread).max()))


def choose_ball_radius(
    surface: Surface, wheel_radius=0.17, *, tolerance=0.005, min_radius=None, memory_budget=None
) -> float:
    """The terrain balls' radius (m) from the surface's spatial bandwidth and the wheel size (paper 3.2).

    ``r = max(r_floor, min(wheel_radius, lambda_min / 4, 1 / (2 kappa_top), 1 / (4 kappa_hollow)))``

    * ``wheel_radius``: a ball no larger than the wheel, so the wheel feels
      every ball's relief and cannot bridge what the balls model.
    * ``lambda_min / 4``: ``lambda_min`` (m) is the shortest wavelength
      carrying significant relief, from the heightfield's spectrum (a mesh is
      first rasterised at its median edge length): the relief finer than
      ``lambda_min`` is nowhere taller than ``tolerance`` (m). At lattice
      spacing ``r`` that is 4 balls per shortest wavelength (twice Nyquist).
    * curvatures (1/m) of that band-limited relief: a ball touching a hill
      top from below must fit well inside its curvature radius
      (``r kappa_top <= 1/2``); in a hollow the envelope's dips grow like
      ``0.18 r (1 + r kappa_hollow)``, so ``r kappa_hollow <= 1/4`` keeps them
      below ``0.23 r``.
    * ``r_floor = min_radius`` (default ``wheel_radius / 8``): relief finer
      than that is below what the wheel resolves.

    A plane gives ``wheel_radius``. Every meshing function takes an explicit
    ``radius=`` instead. The spectrum's grids (about 340 bytes a sample) are
    refused before they are allocated when they do not fit in
    ``memory_budget`` (:mod:`mass_net.memory`).
    """
    wheel_radius = float(wheel_radius)
    if not (wheel_radius > 0 and math.isfinite(wheel_radius)):
        raise ValueError(f"wheel_radius must be positive and finite, got {wheel_radius!r}")
    if not (tolerance > 0 and math.isfinite(tolerance)):
        raise ValueError(f"tolerance must be positive and finite, got {tolerance!r}")
    floor = wheel_radius / 8.0 if min_radius is None else float(min_radius)
    if not (floor > 0 and math.isfinite(floor)):
        raise ValueError(f"min_radius must be positive and finite, got {min_radius!r}")
    rows, cols, _ = _sampled_shape(surface)
    _require(
        memory_budget,
        _SPECTRUM_PEAK * rows * cols,
        f"choose_ball_radius: the spectrum of {rows:,} x {cols:,} height samples",
        "give the ball radius instead of choosing it, or use a smaller surface",
    )
    z, spacing = _sampled_heights(surface)
    wavelength, top, hollow = _relief_scales(z, spacing, tolerance)
    radius = min(
        wheel_radius,
        wavelength / 4.0,
        1.0 / (2.0 * top) if top > 0 else math.inf,
        1.0 / (4.0 * hollow) if hollow > 0 else math.inf,
    )
    return float(max(floor, radius))


# -- lattice ------------------------------------------------------------------------


def _check_radius(radius, spacing, surface, wheel_radius, budget):
    if radius is None:
        radius = choose_ball_radius(surface, wheel_radius, memory_budget=budget)
    radius = float(radius)
    if not (radius > 0 and math.isfinite(radius)):
        raise ValueError(f"radius must be positive and finite, got {radius!r}")
    spacing = radius if spacing is None else float(spacing)
    if not (spacing > 0 and math.isfinite(spacing)):
        raise ValueError(f"spacing must be positive and finite, got {spacing!r}")
    return radius, spacing


def _lattice_shape(x0, y0, x1, y1, spacing):
    """``(columns, rows)`` of the hex lattice over ``[x0, x1] x [y0, y1]``, without allocating it."""
    if x1 < x0 or y1 < y0:
        return 0, 0
    cols = int(math.floor((x1 - x0) / spacing + 1e-9)) + 1
    rows = int(math.floor((y1 - y0) / (spacing * _ROW_FACTOR) + 1e-9)) + 1
    return cols, rows


def _require_balls(budget, estimate, what, n_balls, area, spacing):
    _require(
        budget,
        estimate,
        f"{what}: {n_balls:,} balls (footprint {area:.4g} m^2, hex lattice spacing {spacing:.4g} m)",
        "use a larger radius or spacing, or a smaller surface",
    )


def _hex_lattice(x0, y0, x1, y1, spacing):
    """``(xy, index)``: hex lattice points ``(n, 2)`` (m) and their ``(column, row)``; odd rows shifted by half."""
    cols, rows = _lattice_shape(x0, y0, x1, y1, spacing)
    col, row = np.meshgrid(np.arange(cols), np.arange(rows))
    col, row = col.ravel(), row.ravel()
    x = x0 + spacing * (col + 0.5 * (row % 2))
    y = y0 + spacing * _ROW_FACTOR * row
    keep = x <= x1 + 1e-9 * spacing
    return np.stack([x[keep], y[keep]], axis=1), np.stack([col[keep], row[keep]], axis=1)


def _check_law(law):
    if not isinstance(law, GroundLaw):
        raise ValueError(f"law must be a GroundLaw, got {type(law).__name__}")


def _make_terrain(centers, radius, law, surface):
    if centers.shape[0] == 0:
        raise ValueError(f"no ball fits on the surface (bounds {surface.bounds}) at radius {radius:.4g} m")
    return Terrain(
        centers=np.ascontiguousarray(centers, np.float64),
        radius=float(radius),
        law=law,
        surface=surface,
    )


# -- direct placement -----------------------------------------------------------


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
    (:meth:`Surface.normal`), its centre is ``p - r n``, so the ball is
    tangent to the surface at ``p`` from below. At lattice spacing ``r`` the
    dips of the balls' top envelope stay below ``r - sqrt(r^2 - r^2/3) =
    0.18 r`` on flat ground (a square lattice would dip ``0.29 r``). Only
    balls whose footprint (the disk of radius ``r`` around the lattice point)
    lies inside the heightfield are kept.

    Args:
      radius: ball radius (m); default :func:`choose_ball_radius`.
      spacing: lattice spacing (m), default ``radius``.
      memory_budget: see :mod:`mass_net.memory`: the balls (:func:`lattice_bytes`)
        and the radius' spectrum are refused before they are allocated.
      law: the :class:`GroundLaw`, stored on the :class:`Terrain`.
      wheel_radius: (m) bounds the default radius.
    """
    if surface.heights is None:
        raise ValueError("place_on_heightfield needs a heightfield Surface; use ball_mesh for a mesh")
    _check_law(law)
    radius, spacing = _check_radius(radius, spacing, surface, wheel_radius, memory_budget)
    x0, y0, x1, y1 = surface.bounds
    box = (x0 + radius, y0 + radius, x1 - radius, y1 - radius)
    cols, rows = _lattice_shape(*box, spacing)
    area = max(box[2] - box[0], 0.0) * max(box[3] - box[1], 0.0)
    _require_balls(memory_budget, lattice_bytes(cols * rows), "place_on_heightfield", cols * rows, area, spacing)
    xy, _ = _hex_lattice(*box, spacing)
    p = np.concatenate([xy, surface.height(xy[:, 0], xy[:, 1])[:, None]], axis=1)
    centers = p - radius * surface.normal(xy[:, 0], xy[:, 1])
    return _make_terrain(centers, radius, law, surface)


# -- dynamic ball meshing ---------------------------------------------------------


def _lattice_neighbours(index):
    """``(n_links, 2)`` hex-lattice neighbour pairs (each once) of balls at lattice ``index`` ``(column, row)``."""
    n = index.shape[0]
    cols, rows = index[:, 0].max() + 1, index[:, 1].max() + 1
    ball = -np.ones((rows + 2, cols + 2), np.int64)  # one cell of padding on each side
    col, row = index[:, 0] + 1, index[:, 1] + 1
    ball[row, col] = np.arange(n)
    odd = (row - 1) % 2
    pairs = []
    # right, upper-left and upper-right (odd rows are shifted right by half a spacing)
    for dc_even, dc_odd, dr in ((1, 1, 0), (-1, 0, 1), (0, 1, 1)):
        other = ball[row + dr, col + np.where(odd == 1, dc_odd, dc_even)]
        ok = other >= 0
        pairs.append(np.stack([np.arange(n)[ok], other[ok]], axis=1))
    return np.concatenate(pairs)


def _offset_net(surface, radius):
    """Vertices of the rigid net: the surface offset by ``2 r`` down its vertex normals, ``v - 2 r n_v``."""
    return surface.vertices - 2.0 * radius * surface.vertex_normals


def _candidates(net_vertices, faces, lo, hi):
    """``(n, K)`` triangles whose xy box overlaps each ball's box ``[lo, hi]``, padded with ``len(faces)``."""
    tri = net_vertices[faces][:, :, :2]
    tlo, thi = tri.min(axis=1), tri.max(axis=1)
    grid = _build_grid(tlo, thi, max(float(np.median((thi - tlo).max(axis=1))), float(np.median(hi - lo))))
    keys = []
    for query, t in _query_pairs(grid, lo, hi):
        overlap = np.all((tlo[t] <= hi[query]) & (thi[t] >= lo[query]), axis=1)
        keys.append(np.unique(query[overlap] * faces.shape[0] + t[overlap]))
    keys = np.unique(np.concatenate(keys)) if keys else np.zeros(0, np.int64)
    ball, t = np.divmod(keys, faces.shape[0])
    count = np.bincount(ball, minlength=lo.shape[0])
    width = max(int(count.max()) if count.size else 0, 1)
    table = np.full((lo.shape[0], width), faces.shape[0], np.int64)
    table[ball, np.arange(ball.size) - np.repeat(np.cumsum(count) - count, count)] = t
    return table, count


def _settle_program(integ, n_steps, refresh, nearest, radius, throw, k_net, z_net):
    """The jitted settling loop: ``(x0, params, triangles, candidates) -> final State``.

    Only the integrator's public single-world API is used (``init``, ``step``,
    ``velocity``): the net's forces enter as the step's external force.
    """

    def net_force(x, v, tri):
        ax, ay, az, bx, by, bz, cx, cy, cz = tri[:9]
        p = (x[:, 0:1], x[:, 1:2], x[:, 2:3])
        wb, wc = _closest_weights(p, (ax, ay, az), (bx, by, bz), (cx, cy, cz), jnp)
        # q - p for every candidate triangle, components kept apart (no leading-axis reductions)
        gx = ax + wb * bx + wc * cx - p[0]
        gy = ay + wb * by + wc * cy - p[1]
        gz = az + wb * bz + wc * cz - p[2]
        d2 = gx * gx + gy * gy + gz * gz
        j = jnp.argmin(d2, axis=1)[:, None]
        pick = lambda g: jnp.take_along_axis(g, j, axis=1)[:, 0]  # noqa: E731
        d2, wb, wc = pick(d2), pick(wb), pick(wc)
        # the net's smooth normal at q: its vertex normals interpolated (n_a + v (n_b - n_a) + w (n_c - n_a))
        n = [pick(tri[9 + k]) + wb * pick(tri[12 + k]) + wc * pick(tri[15 + k]) for k in range(3)]
        length2 = n[0] * n[0] + n[1] * n[1] + n[2] * n[2]
        inv = lax.rsqrt(jnp.where(length2 > 0, length2, 1.0))
        nx, ny, nz = n[0] * inv, n[1] * inv, jnp.where(length2 > 0, n[2] * inv, 1.0)
        positive = d2 > 0
        distance = jnp.where(positive, jnp.sqrt(jnp.where(positive, d2, 1.0)), 0.0)
        w = v[:, 0] * nx + v[:, 1] * ny + v[:, 2] * nz
        penetration = radius - distance
        push = jnp.maximum(k_net * penetration - z_net * w, 0.0) * (penetration > 0)
        magnitude = push - throw  # the throw pulls toward the net, the contact pushes out
        return jnp.stack([magnitude * nx, magnitude * ny, magnitude * nz], axis=1)

    def gather(arrays, idx):
        return tuple(a[idx] for a in arrays)

    @jax.jit
    def run(x0, params, triangles, candidates):
        def segment(state, _):
            x = state.position
            tri = gather(triangles[:9], candidates)
            p = (x[:, 0:1], x[:, 1:2], x[:, 2:3])
            wb, wc = _closest_weights(p, tri[0:3], tri[3:6], tri[6:9], jnp)
            g = [tri[k] + wb * tri[3 + k] + wc * tri[6 + k] - p[k] for k in range(3)]
            d2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2]
            _, top = lax.top_k(-d2, nearest)
            near = gather(triangles, jnp.take_along_axis(candidates, top, axis=1))

            def step(state, _):
                force = net_force(state.position, integ.velocity(state), near)
                return integ.step(state, params, force), None

            return lax.scan(step, state, None, length=refresh)[0], None

        return lax.scan(segment, integ.init(x0), None, length=n_steps // refresh)[0]

    return run


def ball_mesh(
    surface: Surface,
    *,
    radius=None,
    wheel_radius=0.17,
    spacing=None,
    law=GroundLaw(),
    seed=0,
    steps=300,
    jitter=0.01,
    memory_budget=None,
) -> Terrain:
    """Dynamic ball meshing (paper 3.2): balls thrown onto a rigid net settle with their tops on the surface.

    1. The rigid net is the surface offset by ``2 r`` down its vertex normals
       ``n_v``: ``v' = v - 2 r n_v``. A ball resting on it (centre at distance
       ``r``) has its top on the true surface where the relief is smooth at
       the scale ``2 r``; a sharp edge whose faces share only corner vertices
       (a box) comes out rounded, its faces' offset off by up to
       ``2 r (1 - n_v . n_f)``: refine such meshes first.
    2. The balls start on a hex lattice in xy (spacing ``s``, default ``r``),
       jittered by up to ``jitter * s`` (``numpy.random.default_rng(seed)``).
       Ball ``i`` starts one radius above the surface along the surface normal
       at its lattice point ``p_i``, at ``p_i + r n_i``, so that thrown along
       the normal it lands over its lattice point. Lattice points with no
       triangle under them (holes, outside the outline) get no ball.
    3. Each ball (mass ``m = 1 kg``) feels, with ``q`` the nearest point of
       the net (Ericson's closest point on each candidate triangle,
       vectorised), ``D = |x - q|`` and ``n`` the net's smooth normal at
       ``q`` (its vertex normals interpolated, as Phong shading does, so
       that the faceted net pushes like the smooth surface it samples and a
       ball comes down along the normal it started on):

       * the throw ``-m a n`` toward the net, ``a = 9.81 m/s^2``;
       * non-penetration ``max(0, k (r - D) - z (v . n)) n`` while ``D < r``,
         with ``k = m a / (0.005 r)`` (a resting ball sinks ``0.005 r``) and
         ``z = 2 sqrt(k m)`` (critical damping);
       * buttress links to its lattice neighbours, ``k / 4`` with damping
         ratio 0.5, active below 0.9 of the pair's natural distance (the
         smaller of its distances at the start and at the landing point,
         about ``s``; centres converge like ``1 - r kappa`` under relief of
         curvature ``kappa``): they keep the balls from bunching without
         fighting the geometry;
       * drag ``-0.05 omega m v`` (``omega = sqrt(k / m)``) so they settle.

       Each ball's candidate triangles come once from a uniform xy grid: those
       whose xy box overlaps the box of its path (from its start to the net
       point under it) widened by ``1.5 r`` (the contact's reach ``r`` plus
       half a radius of drift); every 25 steps the 8 nearest of them are kept
       for the next 25 steps. The
       integrator is :mod:`mass_net.integrate`'s, at ``dt = 0.3 / omega`` (or
       less if its stability check asks for it).
    4. Balls that end without the net under them, or not resting on it
       (``|D - r| > r / 4``: fell off the outline), are dropped. The rest are
       frozen (SOL).

    Args:
      radius: ball radius (m); default :func:`choose_ball_radius`.
      spacing: lattice spacing (m), default ``radius``.
      seed: seed of the jitter; the same seed gives the same balls.
      steps: integration steps (rounded down to a multiple of 25); the balls
        land after about 150 and are at rest by 200.
      jitter: lattice jitter as a fraction of the spacing.
      memory_budget: see :mod:`mass_net.memory`: the balls' host geometry and
        their settling program's arrays are refused before they are allocated.
      law: the :class:`GroundLaw`, stored on the :class:`Terrain`.
      wheel_radius: (m) bounds the default radius.
    """
    from mass_net import integrate, network, stability

    _check_law(law)
    radius, spacing = _check_radius(radius, spacing, surface, wheel_radius, memory_budget)
    refresh, nearest = 25, 8
    steps = int(steps)
    if steps < refresh:
        raise ValueError(f"steps must be at least {refresh}, got {steps}")
    if not (0 <= jitter < 0.5):
        raise ValueError(f"jitter must be in [0, 0.5), got {jitter!r}")
    x0, y0, x1, y1 = surface.bounds
    cols, rows = _lattice_shape(x0, y0, x1, y1, spacing)
    area = (x1 - x0) * (y1 - y0)
    # candidate triangles per ball: triangle density times the ball's path box
    per_ball = surface.n_faces / max(area, 1e-300) * (3.0 * radius + 2.0 * math.sqrt(area / surface.n_faces)) ** 2
    itemsize = 8 if jax.config.jax_enable_x64 else 4
    n = cols * rows
    device = n * int(per_ball * (8 + 24 * itemsize) + 64 * itemsize)  # the candidates' triangles, the state
    host = min(n * _PAIRS_PER_BALL, _PAIR_CHUNK) * _PAIR_BYTES + n * _BALL_MESH_HOST
    _require_balls(memory_budget, device + host, "ball_mesh", n, area, spacing)

    xy, index = _hex_lattice(x0, y0, x1, y1, spacing)
    rng = np.random.default_rng(seed)
    angle = rng.uniform(0.0, 2.0 * np.pi, xy.shape[0])
    shift = jitter * spacing * np.sqrt(rng.uniform(0.0, 1.0, xy.shape[0]))
    xy = xy + shift[:, None] * np.stack([np.cos(angle), np.sin(angle)], axis=1)
    z, face, weights = _vertical_hits(surface, xy)
    hit = face >= 0
    xy, index, z = xy[hit], index[hit], z[hit]
    normal = _interpolate_vertex_normals(surface, face[hit], weights[hit])
    top = np.concatenate([xy, z[:, None]], axis=1)
    start = top + radius * normal / np.linalg.norm(normal, axis=1, keepdims=True)
    foot = top - 2.0 * radius * normal  # the point of the net under the lattice point

    net = _offset_net(surface, radius)
    margin = 1.5 * radius
    path = np.stack([start[:, :2], foot[:, :2]])
    table, count = _candidates(net, surface.faces, path.min(axis=0) - margin, path.max(axis=0) + margin)
    keep = count > 0
    if not np.any(keep):
        raise ValueError(f"no ball fits on the surface (bounds {surface.bounds}) at radius {radius:.4g} m")
    table, index, start = table[keep], index[keep], start[keep]
    target = (top - radius * normal / np.linalg.norm(normal, axis=1, keepdims=True))[keep]

    # local coordinates: float32 keeps ~1e-7 of the patch, not of its distance to the origin
    shift_to = np.array([0.5 * (x0 + x1), 0.5 * (y0 + y1), float(np.mean(surface.vertices[:, 2]))])
    a = net[surface.faces[:, 0]] - shift_to
    ab = net[surface.faces[:, 1]] - net[surface.faces[:, 0]]
    ac = net[surface.faces[:, 2]] - net[surface.faces[:, 0]]
    far = np.array([[1e6, 1e6, 1e6]])  # padding triangle, never the nearest
    a = np.concatenate([a, far])
    ab = np.concatenate([ab, np.zeros((1, 3))])
    ac = np.concatenate([ac, np.zeros((1, 3))])
    normals = surface.vertex_normals[surface.faces]  # (n_faces, 3 corners, 3)
    n_a = np.concatenate([normals[:, 0], [[0.0, 0.0, 1.0]]])
    n_ab = np.concatenate([normals[:, 1] - normals[:, 0], np.zeros((1, 3))])
    n_ac = np.concatenate([normals[:, 2] - normals[:, 0], np.zeros((1, 3))])
    table = np.concatenate([table, np.full((table.shape[0], max(nearest - table.shape[1], 0)), surface.n_faces)], 1)

    mass, throw = 1.0, 9.81
    k_net = mass * throw / (0.005 * radius)
    omega = math.sqrt(k_net / mass)
    z_net = 2.0 * math.sqrt(k_net * mass)
    k_ball = 0.25 * k_net
    z_ball = 2.0 * 0.5 * math.sqrt(k_ball * 0.5 * mass)
    dt = 0.3 / omega
    dtype = jnp.float64 if jax.config.jax_enable_x64 else jnp.float32
    builder = network.NetworkBuilder(dim=3, dtype=dtype)
    builder.add_masses(start - shift_to, mass=mass, radius=0.5 * spacing)
    pairs = _lattice_neighbours(index)
    if pairs.shape[0]:
        # a pair repels when closer than 0.9 of its natural distance, at the start and where it lands
        natural = np.minimum(
            np.linalg.norm(start[pairs[:, 1]] - start[pairs[:, 0]], axis=1),
            np.linalg.norm(target[pairs[:, 1]] - target[pairs[:, 0]], axis=1),
        )
        builder.add_links("spread", "buttress", pairs, stiffness=k_ball, damping=z_ball, distance=0.9 * natural)
    net_world = builder.build()
    n = net_world.n_masses
    drag = 0.05 * omega * mass
    # the net acts on each ball like a spring-damper to ground; the drag is a damper to ground too
    options = dict(extra_stiffness=np.full(n, k_net), extra_damping=np.full(n, z_net + drag))
    # 0.3 / omega, or less where the network's bound (Gershgorin for large ones) asks for it
    bound = stability.analyze(net_world.topology, net_world.params, dt, **options).dt_max
    dt = min(dt, 0.9 * bound)
    integ = integrate.verlet(net_world.topology, dt, drag=drag, **options)
    integ.check(net_world.params)
    run = _settle_program(integ, steps, refresh, nearest, radius, mass * throw, k_net, z_net)
    triangles = tuple(jnp.asarray(arr[:, k], dtype) for arr in (a, ab, ac, n_a, n_ab, n_ac) for k in range(3))
    final = run(net_world.positions, net_world.params, triangles, jnp.asarray(table, jnp.int32))
    if bool(final.diverged):
        raise RuntimeError(
            f"ball_mesh diverged at step {int(final.first_bad_step)} (radius {radius:.4g} m, dt {dt:.4g} s)"
        )
    centers = np.asarray(final.position, np.float64) + shift_to

    net_surface = Surface(vertices=net, faces=surface.faces)
    distance = _distances(net_surface, centers)
    under = _vertical_hits(net_surface, centers[:, :2])[1] >= 0
    settled = under & (np.abs(distance - radius) <= 0.25 * radius)
    return _make_terrain(centers[settled], radius, law, surface)
