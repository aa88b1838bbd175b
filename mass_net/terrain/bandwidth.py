"""The size of the terrain balls from the terrain's spatial bandwidth and the wheel size (paper 3.2).

"The size of the balls ... depends on the spatial bandwidth of T and on the
characteristics of M (the size of the wheels for instance)": :func:`choose_ball_radius`
reads the shortest wavelength that carries significant relief, and the relief's
curvatures at that band, from the heightfield's spectrum (a mesh is first
rasterised by vertical ray casts), and bounds the radius by them and by the wheel.
"""

from __future__ import annotations

import math

import numpy as np

from mass_net import memory
from mass_net.terrain.model import Surface

__all__ = ["choose_ball_radius"]

# Peak host bytes per height sample while choose_ball_radius reads a heightfield's spectrum (measured with
# tracemalloc: 320-335, on top of the Surface).
_SPECTRUM_PEAK = 344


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
    memory.as_budget(memory_budget).require(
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
