"""Terrain: sources, exact distances, the ball radius, direct placement and dynamic ball meshing.

Geometric tolerances are in units of the ball radius ``r``; the acceptance
bound of the meshings is ``r / 4`` (the dips of a hex lattice's top envelope
at spacing ``r`` are ``0.18 r`` on flat ground). Host geometry is float64
throughout; the settling runs in float32 (default JAX precision).
"""

from __future__ import annotations

import math
import tracemalloc

import jax
import numpy as np
import pytest
import trimesh

from mass_net import memory, terrain

# one xdist worker runs this module (--dist loadgroup): the ball mesh (module fixture, ~4 s) is built once
pytestmark = pytest.mark.xdist_group("terrain")

TOLERANCE = 0.25  # of r: distance of each centre to the surface, and of the top envelope


# -- helpers ------------------------------------------------------------------


def _envelope(centers, radius, xy):
    """Top envelope ``max_i (z_i + sqrt(r^2 - rho_i^2))`` of the balls at ``(m, 2)`` points (``-inf`` outside)."""
    out = np.full(xy.shape[0], -np.inf)
    for begin in range(0, centers.shape[0], 256):
        c = centers[begin : begin + 256]
        rho2 = ((xy[:, None, :] - c[None, :, :2]) ** 2).sum(axis=-1)
        top = np.where(rho2 < radius * radius, c[None, :, 2] + np.sqrt(np.clip(radius**2 - rho2, 0.0, None)), -np.inf)
        out = np.maximum(out, top.max(axis=1))
    return out


def _inside(points, bounds, margin):
    x0, y0, x1, y1 = bounds
    return (
        (points[:, 0] > x0 + margin)
        & (points[:, 0] < x1 - margin)
        & (points[:, 1] > y0 + margin)
        & (points[:, 1] < y1 - margin)
    )


def _fine_grid(bounds, margin, step):
    x0, y0, x1, y1 = bounds
    gx = np.arange(x0 + margin, x1 - margin, step)
    gy = np.arange(y0 + margin, y1 - margin, step)
    xx, yy = np.meshgrid(gx, gy)
    return np.stack([xx.ravel(), yy.ravel()], axis=1)


def _deviations(ter, reference):
    """``(worst |D - r| / r, worst |envelope - height| / r)`` at least ``2 r`` inside the patch.

    ``reference``: the :class:`Surface` whose net and heights are the truth.
    """
    r = ter.radius
    bounds = reference.bounds
    inner = ter.centers[_inside(ter.centers, bounds, 2.0 * r)]
    assert inner.shape[0] > 50, inner.shape
    distance = terrain.distance_to_surface(reference, inner)
    xy = _fine_grid(bounds, 2.0 * r, r / 6.0)
    gap = _envelope(ter.centers, r, xy) - reference.height(xy[:, 0], xy[:, 1])
    assert np.all(np.isfinite(gap)), "a fine-grid point is not covered by any ball"
    return float(np.abs(distance - r).max() / r), float(np.abs(gap).max() / r)


# A hilly patch with bumps and hollows (slopes up to ~0.35, curvatures up to ~1.3 /m).
HILLS_ARGS = dict(size=(3.0, 2.4), height=0.25, n_bumps=3, spacing=0.05, seed=3)
WHEEL = 0.1


@pytest.fixture(scope="module")
def hills():
    return terrain.hills(**HILLS_ARGS)


@pytest.fixture(scope="module")
def dynamic(hills):
    return terrain.ball_mesh(hills, wheel_radius=WHEEL, seed=4)


@pytest.fixture(scope="module")
def direct(hills):
    return terrain.place_on_heightfield(hills, wheel_radius=WHEEL)


def _irregular_mesh(surface, seed):
    """A trimesh of ``surface``'s relief on an irregular triangulation (interior vertices moved in xy)."""
    rng = np.random.default_rng(seed)
    rows, cols = surface.heights.shape
    v = surface.vertices.copy()
    interior = np.zeros((rows, cols), bool)
    interior[1:-1, 1:-1] = True
    interior = interior.ravel()
    v[interior, :2] += rng.uniform(-0.2, 0.2, (int(interior.sum()), 2)) * surface.spacing
    v[:, 2] = surface.height(v[:, 0], v[:, 1])
    return trimesh.Trimesh(v, surface.faces, process=False)


# -- sources --------------------------------------------------------------------


def test_heightfield_raster_convention_and_interpolation():
    z = np.arange(12.0).reshape(3, 4) ** 1.5
    s = terrain.from_heightfield(z, 0.5, origin=(1.0, -2.0))
    assert s.vertices.shape == (12, 3) and s.faces.shape == (2 * 2 * 3, 3)
    # z[row, col] at x = x0 + col * spacing, y = y0 + row * spacing
    np.testing.assert_array_equal(s.vertices[4 * 2 + 3], [1.0 + 3 * 0.5, -2.0 + 2 * 0.5, z[2, 3]])
    assert np.all(s.face_normals[:, 2] > 0), "faces must be counter-clockwise seen from above"
    # nodes are reproduced exactly; the interpolation is linear on each triangle
    xx, yy = s.vertices[:, 0], s.vertices[:, 1]
    np.testing.assert_allclose(s.height(xx, yy), z.ravel(), rtol=0, atol=1e-12)
    rng = np.random.default_rng(0)
    face = rng.integers(0, s.faces.shape[0], 200)
    w = rng.dirichlet(np.ones(3), 200)
    p = np.einsum("ij,ijk->ik", w, s.vertices[s.faces[face]])
    np.testing.assert_allclose(s.height(p[:, 0], p[:, 1]), p[:, 2], rtol=0, atol=1e-12)
    # the same net without the heightfield: vertical ray casts give the same heights and normals
    mesh = terrain.Surface(s.vertices, s.faces)
    np.testing.assert_allclose(mesh.height(p[:, 0], p[:, 1]), p[:, 2], rtol=0, atol=1e-12)
    assert np.isnan(mesh.height(100.0, 0.0))
    # outside a heightfield: the nearest border value
    np.testing.assert_allclose(s.height(-10.0, -10.0), z[0, 0], rtol=0, atol=1e-12)


def test_generators_are_deterministic_and_sized():
    a = terrain.hills((6.0, 4.0), 0.3, seed=7, spacing=0.1)
    b = terrain.hills((6.0, 4.0), 0.3, seed=7, spacing=0.1)
    c = terrain.hills((6.0, 4.0), 0.3, seed=8, spacing=0.1)
    np.testing.assert_array_equal(a.heights, b.heights)
    assert not np.array_equal(a.heights, c.heights)
    np.testing.assert_allclose(np.ptp(a.heights), 0.3, rtol=1e-12)
    assert a.heights.shape == (41, 61)
    np.testing.assert_allclose(a.bounds, (-3.0, -2.0, 3.0, 2.0), atol=1e-12)

    p = terrain.plane((4.0, 2.0), spacing=0.5, height=1.25, origin=(0.0, 0.0))
    assert p.heights.shape == (5, 9) and np.all(p.heights == 1.25)
    np.testing.assert_allclose(p.bounds, (0.0, 0.0, 4.0, 2.0))

    r = terrain.rocks((4.0, 3.0), n_rocks=5, seed=2, radius_range=(0.2, 0.4), spacing=0.02)
    assert r.rocks.shape == (5, 4)
    x, y, radius, height = r.rocks.T
    assert np.all((radius >= 0.2) & (radius <= 0.4)) and np.all(height > 0)
    # on flat ground each cap's top is its recorded height (unless a taller neighbour covers it)
    np.testing.assert_allclose(r.height(x, y), height, atol=0.02 * height.max())
    np.testing.assert_array_equal(
        r.heights, terrain.rocks((4.0, 3.0), n_rocks=5, seed=2, radius_range=(0.2, 0.4), spacing=0.02).heights
    )
    hilly = terrain.rocks((4.0, 3.0), n_rocks=5, seed=2, radius_range=(0.2, 0.4), base_height=0.1, spacing=0.02)
    assert np.ptp(hilly.heights) > np.ptp(r.heights)


def test_load_heightfield_npz_and_npy(tmp_path):
    z = np.random.default_rng(1).uniform(0.0, 0.2, (6, 9))
    np.savez(tmp_path / "dem.npz", z=z, spacing=0.25, origin=np.array([2.0, 3.0]))
    s = terrain.load_heightfield(tmp_path / "dem.npz")
    np.testing.assert_array_equal(s.heights, z)
    assert s.spacing == 0.25 and s.origin == (2.0, 3.0)
    np.save(tmp_path / "dem.npy", z)
    s = terrain.load_heightfield(tmp_path / "dem.npy", spacing=0.5)
    assert s.spacing == 0.5 and s.origin == (0.0, 0.0)
    np.testing.assert_allclose(s.bounds, (0.0, 0.0, 4.0, 2.5))


def test_from_mesh_merges_and_orients_up(tmp_path, hills):
    # every face written upside down, as an STL (corners stored per triangle)
    mesh = trimesh.Trimesh(hills.vertices, hills.faces[:, ::-1], process=False)
    path = tmp_path / "flipped.stl"
    mesh.export(path)
    s = terrain.from_mesh(path)
    assert s.vertices.shape[0] == hills.vertices.shape[0], "shared corners must be merged"
    assert s.faces.shape == hills.faces.shape
    assert np.all(s.face_normals[:, 2] > 0)
    xy = _fine_grid(hills.bounds, 0.01, 0.07)
    np.testing.assert_allclose(s.height(xy[:, 0], xy[:, 1]), hills.height(xy[:, 0], xy[:, 1]), rtol=0, atol=1e-6)
    # a trimesh object works as well
    same = terrain.from_mesh(mesh)
    np.testing.assert_allclose(same.height(xy[:, 0], xy[:, 1]), hills.height(xy[:, 0], xy[:, 1]), atol=1e-12)


def test_distance_to_surface_is_exact(hills):
    rng = np.random.default_rng(5)
    points = np.concatenate(
        [
            rng.uniform([-1.5, -1.2, -0.3], [1.5, 1.2, 0.6], (150, 3)),  # near the net
            rng.uniform([-4.0, -4.0, -2.0], [4.0, 4.0, 3.0], (30, 3)),  # far, also outside the outline
        ]
    )
    a = hills.vertices[hills.faces[:, 0]]
    ab = hills.vertices[hills.faces[:, 1]] - a
    ac = hills.vertices[hills.faces[:, 2]] - a
    brute = []
    for p in points:  # every triangle
        v, w = terrain.geometry.closest_point_weights(
            tuple(np.broadcast_to(p, a.shape).T), tuple(a.T), tuple(ab.T), tuple(ac.T), np
        )
        brute.append(np.sqrt((((a + v[:, None] * ab + w[:, None] * ac) - p) ** 2).sum(axis=1).min()))
    np.testing.assert_allclose(terrain.distance_to_surface(hills, points), brute, rtol=0, atol=1e-12)
    # above an inclined plane z = 0.3 x the distance is (z - 0.3 x) cos(atan 0.3)
    incline = terrain.from_heightfield(0.3 * np.arange(21.0)[None, :].repeat(11, 0) * 0.2, 0.2)
    p = np.array([[2.0, 1.0, 2.0], [1.0, 0.5, -1.0]])
    expected = np.abs(p[:, 2] - 0.3 * p[:, 0]) / math.sqrt(1.0 + 0.3**2)
    np.testing.assert_allclose(terrain.distance_to_surface(incline, p), expected, rtol=1e-12)


# -- the ball radius -------------------------------------------------------------


def test_ball_radius_follows_wheel_and_relief():
    flat = terrain.plane((6.0, 4.0), spacing=0.25)
    for wheel in (0.1, 0.17, 0.3):
        assert terrain.choose_ball_radius(flat, wheel) == pytest.approx(wheel, rel=1e-12)
    # the same area with more, narrower bumps: a finer relief, smaller balls
    radii = [
        terrain.choose_ball_radius(terrain.hills((6.0, 4.0), 0.3, n_bumps=n, seed=2, spacing=0.04), 0.17)
        for n in (2, 32, 64)
    ]
    assert radii[0] == pytest.approx(0.17, rel=1e-12), radii
    assert radii[0] > radii[1] > radii[2], radii
    assert radii[2] >= 0.17 / 8
    # the floor
    assert (
        terrain.choose_ball_radius(
            terrain.hills((6.0, 4.0), 0.3, n_bumps=64, seed=2, spacing=0.04), 0.17, min_radius=0.1
        )
        == 0.1
    )
    # a mesh (rasterised) and its heightfield agree
    fine = terrain.hills((6.0, 4.0), 0.3, n_bumps=32, seed=2, spacing=0.04)
    as_mesh = terrain.Surface(fine.vertices, fine.faces)
    assert terrain.choose_ball_radius(as_mesh, 0.17) == pytest.approx(radii[1], rel=0.2)
    # an explicit radius overrides the rule
    assert terrain.place_on_heightfield(fine, radius=0.2).radius == 0.2


# -- direct placement ------------------------------------------------------------


def test_direct_placement_on_planes_is_exact():
    r, h = 0.1, 0.7
    flat = terrain.plane((3.0, 2.0), spacing=0.25, height=h, origin=(0.0, 0.0))
    ter = terrain.place_on_heightfield(flat, radius=r)
    np.testing.assert_allclose(ter.centers[:, 2], h - r, rtol=0, atol=1e-12)
    # footprints inside the patch, hex lattice at spacing r
    assert np.all(_inside(ter.centers, flat.bounds, r - 1e-9))
    pairs = np.linalg.norm(ter.centers[:, None, :2] - ter.centers[None, :, :2], axis=-1)
    np.fill_diagonal(pairs, np.inf)
    np.testing.assert_allclose(pairs.min(axis=1), r, rtol=1e-9)
    # the envelope's deepest dip is at the lattice triangles' circumcentres: r - sqrt(r^2 - r^2 / 3)
    xy = _fine_grid((1.2, 0.8, 1.6, 1.2), 0.0, r / 60.0)
    near = ter.centers[_inside(ter.centers, (1.2, 0.8, 1.6, 1.2), -r)]
    dip = (h - _envelope(near, r, xy)).max() / r
    assert 1.0 - math.sqrt(2.0 / 3.0) - 0.01 < dip <= 1.0 - math.sqrt(2.0 / 3.0) + 1e-9
    # on an incline the balls touch the plane from below: distance r exactly
    incline = terrain.from_heightfield(0.3 * 0.25 * np.arange(13.0)[None, :].repeat(9, 0), 0.25)
    ter = terrain.place_on_heightfield(incline, radius=r)
    np.testing.assert_allclose(terrain.distance_to_surface(incline, ter.centers), r, rtol=1e-9)
    assert np.all(ter.centers[:, 2] < incline.height(ter.centers[:, 0], ter.centers[:, 1]))


def test_direct_placement_reproduces_hills(direct, hills):
    assert direct.radius == pytest.approx(WHEEL)
    worst_distance, worst_envelope = _deviations(direct, hills)
    print(f"direct placement: worst |D - r| = {worst_distance:.4f} r, worst envelope gap = {worst_envelope:.4f} r")
    assert worst_distance < 0.01  # tangent at p, to within the normals' interpolation
    assert worst_envelope < TOLERANCE


# -- dynamic ball meshing ---------------------------------------------------------


def test_ball_mesh_reproduces_hills(dynamic, hills):
    assert dynamic.radius == pytest.approx(WHEEL)
    worst_distance, worst_envelope = _deviations(dynamic, hills)
    print(f"ball_mesh (hills): worst |D - r| = {worst_distance:.4f} r, worst envelope gap = {worst_envelope:.4f} r")
    assert worst_distance < TOLERANCE
    assert worst_envelope < TOLERANCE
    # every ball rests: its top lies on the surface (it sinks m a / k = 0.005 r into the net)
    distance = terrain.distance_to_surface(hills, dynamic.centers[_inside(dynamic.centers, hills.bounds, 2 * WHEEL)])
    np.testing.assert_allclose(distance / WHEEL, 1.0, atol=0.02)


def test_ball_mesh_agrees_with_direct_placement(dynamic, direct, hills):
    r = WHEEL
    inner = dynamic.centers[_inside(dynamic.centers, hills.bounds, 2.0 * r)]
    # Each dynamic ball against the direct ball nearest in xy (at most 0.58 r away), carried along the
    # surface's slope g at that ball's contact point: both centres lie r under the surface. Budget: the
    # slope's linearisation kappa rho^2 / 2 (<= 0.025 r here), the net's sag 0.005 r and landing errors.
    nearest = np.linalg.norm(inner[:, None, :2] - direct.centers[None, :, :2], axis=-1).argmin(axis=1)
    other = direct.centers[nearest]
    normal = hills.normal(*other[:, :2].T)
    for _ in range(3):  # the contact point c + r n, where n is the normal
        normal = hills.normal(*(other[:, :2] + r * normal[:, :2]).T)
    slope = -normal[:, :2] / normal[:, 2:]
    gap = inner[:, 2] - (other[:, 2] + np.einsum("ij,ij->i", slope, inner[:, :2] - other[:, :2]))
    print(f"ball_mesh vs direct placement: worst centre height gap = {np.abs(gap).max() / r:.4f} r")
    assert np.abs(gap).max() < 0.06 * r
    # the two envelopes over the patch, and the ball densities
    xy = _fine_grid(hills.bounds, 2.0 * r, r / 6.0)
    envelopes = _envelope(dynamic.centers, r, xy) - _envelope(direct.centers, r, xy)
    print(f"ball_mesh vs direct placement: worst envelope difference = {np.abs(envelopes).max() / r:.4f} r")
    assert np.abs(envelopes).max() < TOLERANCE * r
    counts = [np.sum(_inside(t.centers, hills.bounds, 2.0 * r)) for t in (dynamic, direct)]
    assert abs(counts[0] - counts[1]) < 0.05 * counts[1], counts


@pytest.mark.parametrize("suffix", ["obj", "ply", "stl"])
def test_ball_mesh_reproduces_mesh_files(tmp_path, hills, suffix):
    mesh = _irregular_mesh(hills, seed=11)
    path = tmp_path / f"terrain.{suffix}"
    mesh.export(path)
    surface = terrain.from_mesh(path)
    assert not surface.is_heightfield
    reference = terrain.Surface(np.asarray(mesh.vertices), np.asarray(mesh.faces))
    xy = _fine_grid(hills.bounds, 0.01, 0.05)
    np.testing.assert_allclose(surface.height(*xy.T), reference.height(*xy.T), rtol=0, atol=1e-6)
    ter = terrain.ball_mesh(surface, radius=WHEEL, seed=1)
    worst_distance, worst_envelope = _deviations(ter, reference)
    print(f"ball_mesh ({suffix}): worst |D - r| = {worst_distance:.4f} r, worst envelope gap = {worst_envelope:.4f} r")
    assert worst_distance < TOLERANCE
    assert worst_envelope < TOLERANCE


def test_ball_mesh_is_deterministic_and_drops_balls_over_holes():
    patch = terrain.hills((1.6, 1.2), 0.1, n_bumps=1, spacing=0.05, seed=5)
    # cut a hole: drop the faces whose centroid is within 0.3 m of the middle
    centroid = patch.vertices[patch.faces].mean(axis=1)
    holed = terrain.Surface(patch.vertices, patch.faces[np.hypot(centroid[:, 0], centroid[:, 1]) > 0.3])
    law = terrain.GroundLaw(friction=0.5)
    a = terrain.ball_mesh(holed, radius=0.08, seed=3)
    b = terrain.ball_mesh(holed, radius=0.08, seed=3, law=law)
    c = terrain.ball_mesh(holed, radius=0.08, seed=4)
    np.testing.assert_array_equal(a.centers, b.centers)
    assert not np.array_equal(a.centers[: min(a.n_balls, c.n_balls)], c.centers[: min(a.n_balls, c.n_balls)])
    assert b.law is law and b.surface is holed
    # no ball over the hole (its centre at least ~ r inside the hole's rim has no triangle under it)
    assert np.hypot(a.centers[:, 0], a.centers[:, 1]).min() > 0.3 - 0.08
    # float64 settles to the same balls: the rest positions do not depend on rounding (float32 eps ~ 1e-7 m)
    with jax.enable_x64(True):
        wide = terrain.ball_mesh(holed, radius=0.08, seed=3)
    assert wide.n_balls == a.n_balls
    np.testing.assert_allclose(wide.centers, a.centers, rtol=0, atol=0.01 * 0.08)


# -- bad input --------------------------------------------------------------------


def test_bad_meshes_and_files(tmp_path):
    with pytest.raises(ValueError, match="no faces"):
        terrain.from_mesh(trimesh.Trimesh(np.zeros((0, 3)), np.zeros((0, 3), np.int64)))
    vertices = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, np.nan]])
    with pytest.raises(ValueError, match="non-finite vertices"):
        terrain.from_mesh(trimesh.Trimesh(vertices, [[0, 1, 2]], process=False))
    path = tmp_path / "nan.obj"
    trimesh.Trimesh(vertices, [[0, 1, 2]], process=False).export(path)
    with pytest.raises(ValueError, match=r"nan\.obj.*non-finite"):
        terrain.from_mesh(path)
    with pytest.raises(ValueError, match=r"missing\.ply.*does not exist"):
        terrain.from_mesh(tmp_path / "missing.ply")
    (tmp_path / "garbage.obj").write_text("not a mesh\n")
    with pytest.raises(ValueError, match=r"garbage\.obj.*no faces"):
        terrain.from_mesh(tmp_path / "garbage.obj")


def test_bad_heightfields(tmp_path):
    with pytest.raises(ValueError, match=r"2-D.*\(5,\)"):
        terrain.from_heightfield(np.zeros(5), 0.1)
    with pytest.raises(ValueError, match=r"2-D.*\(2, 2, 2\)"):
        terrain.from_heightfield(np.zeros((2, 2, 2)), 0.1)
    with pytest.raises(ValueError, match=r"2 x 2.*\(1, 4\)"):
        terrain.from_heightfield(np.zeros((1, 4)), 0.1)
    with pytest.raises(ValueError, match=r"non-finite.*\[1, 2\]"):
        terrain.from_heightfield(np.where(np.arange(12).reshape(3, 4) == 6, np.inf, 0.0), 0.1)
    with pytest.raises(ValueError, match=r"spacing.*-0\.5"):
        terrain.from_heightfield(np.zeros((3, 3)), -0.5)
    np.savez(tmp_path / "no_z.npz", heights=np.zeros((3, 3)), spacing=0.1)
    with pytest.raises(ValueError, match=r"no_z\.npz.*no array 'z'"):
        terrain.load_heightfield(tmp_path / "no_z.npz")
    np.savez(tmp_path / "no_spacing.npz", z=np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"no_spacing\.npz.*'spacing'"):
        terrain.load_heightfield(tmp_path / "no_spacing.npz")
    np.save(tmp_path / "bare.npy", np.zeros((3, 3)))
    with pytest.raises(ValueError, match=r"bare\.npy.*spacing="):
        terrain.load_heightfield(tmp_path / "bare.npy")
    with pytest.raises(ValueError, match=r"absent\.npz.*does not exist"):
        terrain.load_heightfield(tmp_path / "absent.npz")
    with pytest.raises(ValueError, match="heightfield Surface"):
        terrain.place_on_heightfield(terrain.Surface(np.eye(3), np.array([[0, 1, 2]])), radius=0.1)


def test_too_many_balls_are_refused_before_allocating():
    surface = terrain.plane((20.0, 12.0), spacing=0.5)
    r = 1e-4
    cols = math.floor(20.0 / r + 1e-9) + 1
    rows = math.floor(12.0 / (r * math.sqrt(3.0) / 2.0) + 1e-9) + 1
    budget = memory.Budget(2**30, source="a test's 1 GiB")
    tracemalloc.start()
    try:
        with pytest.raises(memory.OverBudget) as info:
            terrain.ball_mesh(surface, radius=r, memory_budget=budget)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    message = str(info.value)
    assert f"ball_mesh: {cols * rows:,} balls" in message
    assert "over the memory budget of 1.00 GiB (a test's 1 GiB)" in message
    assert info.value.estimate > 2**30 and memory.format_bytes(info.value.estimate) in message
    assert peak < 2_000_000, f"{peak} bytes allocated before refusing"
    with pytest.raises(memory.OverBudget, match=r"place_on_heightfield: .* balls .* budget of 100 B"):
        terrain.place_on_heightfield(surface, radius=0.1, memory_budget=100)
