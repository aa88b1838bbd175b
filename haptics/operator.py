"""The operator: a hand impedance that follows an intended gesture.

The hand grips the handle rigidly: its mass moves with the handle, and its
muscles pull the handle toward the intended position ``g(t)`` through a
spring and a damper (Hogan's impedance model of the arm),

    F_muscle = k_h (g - y) + b_h (g' - y'),

so the force the operator feels is the handle's force on the hand,
``m_h y'' - F_muscle``. Defaults are a relaxed grip on a stick (0.55 kg,
6.45 N*s/m, 135 N/m); :data:`HAND_RANGES` gives the ranges that
:func:`random_hands` draws from, for tuning over a population of operators.

The gesture is a minimum-jerk path through given points (rest to rest on
each segment, Flash & Hogan 1985: ``s(u) = 10u^3 - 15u^4 + 6u^5``), or a
recorded trajectory (times and positions, linearly interpolated). Gestures
are sampled at the haptic rate before a run (:meth:`Gesture.sample`), so the
compiled loop only reads an array, and a gradient may flow into the samples.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from mass_net.pytree import pytree_dataclass

__all__ = ["HAND_RANGES", "Gesture", "Hand", "minimum_jerk", "random_hands", "recorded"]

#: Uniform ranges (low, high) of each hand parameter for randomized operators:
#: a light fingertip grip to a firm whole-hand grasp.
HAND_RANGES = {
    "mass": (0.3, 0.9),
    "damping": (2.0, 12.0),
    "stiffness": (50.0, 400.0),
}


@pytree_dataclass
class Hand:
    """Hand impedance at the handle (per DOF when a leaf is an array).

    Attributes:
      mass: kg (0.55 by default).
      damping: N*s/m (6.45).
      stiffness: N/m (135).
    """

    mass: jax.Array = 0.55
    damping: jax.Array = 6.45
    stiffness: jax.Array = 135.0


def random_hands(key, n: int, ranges=None, dtype=jnp.float32) -> Hand:
    """``n`` hands drawn uniformly from ``ranges`` (default :data:`HAND_RANGES`); leaves ``(n,)``."""
    ranges = dict(HAND_RANGES, **(ranges or {}))
    keys = jax.random.split(key, 3)
    leaves = {}
    for k, name in zip(keys, ("mass", "damping", "stiffness")):
        lo, hi = ranges[name]
        leaves[name] = jax.random.uniform(k, (n,), dtype, lo, hi)
    return Hand(**leaves)


class Gesture:
    """An intended handle trajectory: ``position(t)`` for ``t`` in seconds, ``(n_dof,)`` metres.

    Build one with :func:`minimum_jerk` or :func:`recorded`.
    """

    def __init__(self, times, positions, *, kind: str, points=None):
        self.times = np.asarray(times, np.float64)
        self.positions = np.asarray(positions, np.float64)
        if self.positions.ndim == 1:
            self.positions = self.positions[:, None]
        self.kind = kind
        self.points = points
        if self.times.ndim != 1 or len(self.times) != len(self.positions) or len(self.times) < 1:
            raise ValueError(
                f"a gesture needs one time per position: got {self.times.shape} times, {self.positions.shape} positions"
            )
        if not (np.all(np.isfinite(self.times)) and np.all(np.isfinite(self.positions))):
            raise ValueError("a gesture's times and positions must be finite")
        if np.any(np.diff(self.times) <= 0):
            raise ValueError("a gesture's times must increase strictly")

    @property
    def n_dof(self) -> int:
        return int(self.positions.shape[1])

    @property
    def duration(self) -> float:
        return float(self.times[-1])

    def position(self, t):
        """Positions ``(len(t), n_dof)`` at times ``t`` (s); held before the first and after the last."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        return np.stack([np.interp(t, self.times, self.positions[:, j]) for j in range(self.n_dof)], axis=-1)

    def sample(self, rate: float, duration: float | None = None) -> np.ndarray:
        """``(n_samples + 1, n_dof)`` positions at ``k / rate`` for ``k = 0 .. n_samples``."""
        duration = self.duration if duration is None else float(duration)
        n = int(round(duration * rate))
        return self.position(np.arange(n + 1) / rate)


def minimum_jerk(points, *, durations=None, speed=None, dwell=0.0, start_time=0.0, resolution=1e-3) -> Gesture:
    """Rest-to-rest minimum-jerk segments through ``points`` ``(n_points, n_dof)`` (m).

    Args:
      points: the via points, the first being where the hand starts.
      durations: ``(n_points - 1,)`` seconds per segment; or
      speed: the mean speed of each segment (m/s), from which its duration follows.
      dwell: seconds held at each via point after arriving (and at the end).
      start_time: seconds held at the first point before moving.
      resolution: seconds between the stored samples (interpolated linearly in between).
    """
    pts = np.asarray(points, np.float64)
    if pts.ndim == 1:
        pts = pts[:, None]
    if len(pts) < 2:
        return Gesture([0.0], pts[:1], kind="minimum_jerk", points=pts)
    lengths = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    if durations is None:
        if speed is None or speed <= 0:
            raise ValueError("minimum_jerk needs durations or a positive speed")
        durations = np.maximum(lengths / speed, resolution)
    durations = np.broadcast_to(np.asarray(durations, np.float64), (len(pts) - 1,))
    if np.any(durations <= 0):
        raise ValueError(f"segment durations must be > 0, got {durations.tolist()}")
    times, positions = [0.0], [pts[0]]
    t = 0.0
    if start_time > 0:
        t += start_time
        times.append(t)
        positions.append(pts[0])
    for a, b, d in zip(pts[:-1], pts[1:], durations):
        n = max(2, int(np.ceil(d / resolution)))
        u = np.linspace(0.0, 1.0, n + 1)[1:]
        s = 10 * u**3 - 15 * u**4 + 6 * u**5
        times.extend(t + u * d)
        positions.extend(a + s[:, None] * (b - a))
        t += d
        if dwell > 0:
            t += dwell
            times.append(t)
            positions.append(b)
    return Gesture(times, np.asarray(positions), kind="minimum_jerk", points=pts)


def recorded(times, positions) -> Gesture:
    """A recorded handle trajectory: ``times`` ``(n,)`` s and ``positions`` ``(n, n_dof)`` m."""
    return Gesture(times, positions, kind="recorded")
