"""Pictures and animations of a world and of its evaluated plans (matplotlib, Agg, no display needed).

:func:`render` draws a :class:`~planning.world.World`, optionally with the
metrics and recorded trajectories of a batch of plans
(:meth:`~planning.evaluate.Evaluator.chunk`), into a still image (``.png``,
``.pdf``, ``.svg``) or an animation (``.gif``; ``.mp4`` when ffmpeg is
installed), chosen by the file's extension.

The top view (m, equal aspect) shows:

* the safe channel: its centerline (dashed), the band within ``half_width``
  of it (light fill) bounded by the border (solid), and the safety margin
  (the band within ``safety_distance`` of the border, where the generalized
  obstacles already push; its inner edge dotted);
* the fictitious border balls, faintly;
* the real obstacles: grey discs of their physical radius and a dashed
  circle at radius + safety distance;
* the subgoals: circles of their tolerance, numbered in order;
* the target placements: one colour per plan, with a thin line to their
  subgoal when they differ from it;
* the vehicle's start pose (its hull balls, black), and the final pose of the
  first few plans (their plan's colour);
* each plan's reference-point trajectory, green for success and red for
  failure (grey-blue without metrics), with the counts in the legend.

In 3-D the top view lies over the terrain (surface heights on a grid over the
terrain's bounds, hill-shaded, with a colour bar in m), and a second panel
gives the side profile: the height of each plan's reference point, and the
ground height under it, along its horizontal path length.

An animation shows the same background with the vehicles' hull balls and the
trajectories so far, one frame per record, at ``fps`` frames per second.

The title names the scenario, the number of plans and the success rate; at
most ``max_plans`` plans (the first ones) are drawn, and the title says so
when some are left out. Files are written atomically: a temporary file in the
same folder replaces the target (``os.replace``) only once complete.
"""

from __future__ import annotations

import itertools
import math
import os
from pathlib import Path

import numpy as np
from matplotlib import animation, cm, colors
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import EllipseCollection, LineCollection
from matplotlib.figure import Figure
from matplotlib.lines import Line2D
from matplotlib.patches import Patch
from PIL import Image

from mass_net.files import atomic_target

__all__ = ["ANIMATION_FORMATS", "STILL_FORMATS", "render"]

STILL_FORMATS = (".png", ".pdf", ".svg")
ANIMATION_FORMATS = (".gif", ".mp4")

_SUCCESS = "#1a9641"
_FAILURE = "#d7191c"
_UNKNOWN = "#4a6fa5"
_BAND = "#dce9f5"
_MARGIN = "#f5dfc0"
_BORDER = "#2c4a6e"
_N_FINAL = 4  # final poses drawn in a still image
_GRID = 500  # cells along the long side of the distance and height grids
_FAR = 1.0e6  # m: positions beyond are treated as diverged (not drawn)


# -- inputs -------------------------------------------------------------------


def _concat_records(records):
    """``(time (R,), positions (k, R, n, dim), masses)`` from a PlanRecords or a list of them."""
    if records is None:
        return None
    if isinstance(records, list | tuple):
        records = [r for r in records if r is not None]
        if not records:
            return None
        time = np.asarray(records[0].time, np.float64)
        masses = np.asarray(records[0].masses)
        for r in records[1:]:
            if np.asarray(r.time).shape != time.shape or not np.array_equal(np.asarray(r.masses), masses):
                raise ValueError("records: every PlanRecords must share the same times and masses")
        positions = np.concatenate([np.asarray(r.positions, np.float64) for r in records])
        return time, positions, masses
    return np.asarray(records.time, np.float64), np.asarray(records.positions, np.float64), np.asarray(records.masses)


def _columns(masses, wanted, what):
    """Columns of ``masses`` (network indices, the records' axis 2) holding each of ``wanted``."""
    where = {int(m): i for i, m in enumerate(np.asarray(masses).ravel())}
    missing = [int(m) for m in np.asarray(wanted).ravel() if int(m) not in where]
    if missing:
        raise ValueError(f"records: the {what} masses {missing} are not among the recorded masses")
    return np.asarray([where[int(m)] for m in np.asarray(wanted).ravel()], np.intp)


def _clean(a):
    """``a`` with non-finite and runaway values as NaN (a diverged plan draws nothing there)."""
    a = np.array(a, np.float64)
    a[~np.isfinite(a) | (np.abs(a) > _FAR)] = np.nan
    return a


# -- geometry -----------------------------------------------------------------


def _polyline_distance_grid(xs, ys, polyline):
    """Distance (m) of every grid point ``(len(ys), len(xs))`` to a polyline, one segment at a time."""
    gx, gy = np.meshgrid(xs, ys)
    best = np.full(gx.shape, np.inf)
    poly = np.asarray(polyline, np.float64)
    for (ax, ay), (bx, by) in itertools.pairwise(poly):
        ux, uy = bx - ax, by - ay
        t = np.clip(((gx - ax) * ux + (gy - ay) * uy) / (ux * ux + uy * uy), 0.0, 1.0)
        np.minimum(best, np.hypot(gx - ax - t * ux, gy - ay - t * uy), out=best)
    return best


def _grid_axes(box, n=_GRID):
    x0, y0, x1, y1 = box
    step = max(x1 - x0, y1 - y0) / n
    return np.arange(x0, x1 + 0.5 * step, step), np.arange(y0, y1 + 0.5 * step, step)


def _extent(world, placements, start_xy):
    """``(x0, y0, x1, y1)`` (m) of everything static worth seeing."""
    s = world.scenario
    ch = s.channel
    obs = world.obstacles
    rho = float(np.max(obs.radii[~obs.real])) if np.any(~obs.real) else 0.0
    line = np.asarray(ch.centerline, np.float64)
    pad = ch.half_width + 2 * rho
    lo = [line.min(0) - pad]
    hi = [line.max(0) + pad]
    if np.any(obs.real):
        r = (obs.radii[obs.real] + obs.safety_distance)[:, None]
        lo.append((obs.centers[obs.real] - r).min(0))
        hi.append((obs.centers[obs.real] + r).max(0))
    goals = np.asarray([g.position for g in s.subgoals], np.float64)
    tol = np.asarray([g.tolerance for g in s.subgoals], np.float64)[:, None]
    lo.append((goals - tol).min(0))
    hi.append((goals + tol).max(0))
    pts = [start_xy]
    if placements is not None and placements.size:
        pts.append(placements.reshape(-1, 2))
    pts = _clean(np.concatenate(pts))
    if np.isfinite(pts).any():
        lo.append(np.nanmin(pts, 0))
        hi.append(np.nanmax(pts, 0))
    if world.terrain is not None:
        x0, y0, x1, y1 = world.terrain.surface.bounds
        lo.append(np.array([x0, y0]))
        hi.append(np.array([x1, y1]))
    lo = np.min(lo, axis=0)
    hi = np.max(hi, axis=0)
    margin = 0.03 * float(np.max(hi - lo)) + 0.1
    return float(lo[0] - margin), float(lo[1] - margin), float(hi[0] + margin), float(hi[1] + margin)


def _circles(ax, centers, radii, **kwargs):
    """Circles of data-unit radii at ``centers`` ``(n, 2)`` as one collection (fast, and movable)."""
    centers = np.asarray(centers, np.float64).reshape(-1, 2)
    d = 2 * np.broadcast_to(np.asarray(radii, np.float64), (centers.shape[0],))
    coll = EllipseCollection(
        d, d, np.zeros_like(d), units="xy", offsets=centers, offset_transform=ax.transData, **kwargs
    )
    ax.add_collection(coll)
    return coll


def _segments(paths, upto=None):
    """A LineCollection's segments: each ``(R, 2)`` path (the first ``upto`` points)."""
    return [p if upto is None else p[:upto] for p in paths]


# -- drawing ------------------------------------------------------------------


def _terrain_layer(fig, ax, world):
    """The hill-shaded terrain heights under the top view, and its colour bar (m)."""
    surface = world.terrain.surface
    sx0, sy0, sx1, sy1 = surface.bounds
    xs, ys = _grid_axes((sx0, sy0, sx1, sy1), n=300)
    gx, gy = np.meshgrid(xs, ys)
    z = np.asarray(surface.height(gx, gy), np.float64)
    finite = np.isfinite(z)
    if not finite.any():
        return
    zmin, zmax = float(z[finite].min()), float(z[finite].max())
    if zmax - zmin < 1e-6:
        zmin, zmax = zmin - 0.05, zmax + 0.05
    norm = colors.Normalize(zmin, zmax)
    cmap = colors.LinearSegmentedColormap.from_list("ground", ["#5e8c4a", "#a7b86c", "#d9c98f", "#b08b5c", "#8a6a4a"])
    filled = np.where(finite, z, zmin)
    step = float(xs[1] - xs[0]) if len(xs) > 1 else 1.0
    light = colors.LightSource(azdeg=315, altdeg=40)
    rgb = light.shade(filled, cmap=cmap, norm=norm, blend_mode="soft", vert_exag=1.0, dx=step, dy=step)
    rgb[..., 3] = np.where(finite, 1.0, 0.0)
    ax.imshow(rgb, extent=(xs[0], xs[-1], ys[0], ys[-1]), origin="lower", interpolation="bilinear", zorder=0)
    bar = fig.colorbar(cm.ScalarMappable(norm=norm, cmap=cmap), ax=ax, shrink=0.85, pad=0.02, label="ground height (m)")
    bar.ax.tick_params(labelsize="small")


def _channel_layer(ax, world, box, alpha):
    """Channel band, safety margin, border, centerline and border balls."""
    ch = world.scenario.channel
    hw, sd = float(ch.half_width), float(world.obstacles.safety_distance)
    xs, ys = _grid_axes(box)
    d = _polyline_distance_grid(xs, ys, ch.centerline)
    inner = max(hw - sd, 0.0)
    if inner > 0:
        ax.contourf(xs, ys, d, levels=[-1.0, inner], colors=[_BAND], alpha=alpha, zorder=1)
        ax.contour(xs, ys, d, levels=[inner], colors=[_BORDER], linewidths=0.6, linestyles=":", zorder=2)
    if sd > 0:
        ax.contourf(xs, ys, d, levels=[inner, hw], colors=[_MARGIN], alpha=alpha, zorder=1)
    ax.contour(xs, ys, d, levels=[hw], colors=[_BORDER], linewidths=1.3, zorder=2)
    line = np.asarray(ch.centerline, np.float64)
    ax.plot(line[:, 0], line[:, 1], ls="--", lw=0.9, color=_BORDER, alpha=0.8, zorder=2)
    obs = world.obstacles
    fict = ~obs.real
    if np.any(fict):
        _circles(
            ax,
            obs.centers[fict],
            obs.radii[fict],
            facecolors="none",
            edgecolors="#7f8c99",
            linewidths=0.4,
            alpha=0.45,
            zorder=2,
        )
    handles = [Patch(facecolor=_BAND, edgecolor=_BORDER, label=f"channel (half width {hw:g} m)")]
    if sd > 0:
        handles.append(Patch(facecolor=_MARGIN, edgecolor="none", label=f"safety margin ({sd:g} m)"))
    handles.append(Line2D([], [], ls="--", color=_BORDER, lw=0.9, label="centerline"))
    if np.any(fict):
        handles.append(Line2D([], [], ls="none", marker="o", mfc="none", mec="#7f8c99", label="border balls"))
    return handles


def _obstacle_layer(ax, world):
    obs = world.obstacles
    if not np.any(obs.real):
        return []
    c, r = obs.centers[obs.real], obs.radii[obs.real]
    _circles(ax, c, r, facecolors="#8c8c8c", edgecolors="#3d3d3d", linewidths=0.8, zorder=3)
    _circles(
        ax,
        c,
        r + obs.safety_distance,
        facecolors="none",
        edgecolors="#3d3d3d",
        linewidths=0.8,
        linestyles="--",
        zorder=3,
    )
    return [Patch(facecolor="#8c8c8c", edgecolor="#3d3d3d", label=f"obstacles (+{obs.safety_distance:g} m dashed)")]


def _subgoal_layer(ax, world):
    s = world.scenario
    goals = np.asarray([g.position for g in s.subgoals], np.float64)
    tol = np.asarray([g.tolerance for g in s.subgoals], np.float64)
    _circles(ax, goals, tol, facecolors="#ffffff30", edgecolors="#1f3b73", linewidths=1.2, zorder=4)
    for i, ((x, y), r) in enumerate(zip(goals, tol)):
        ax.text(
            x + 0.71 * r,
            y + 0.71 * r,
            str(i + 1),
            ha="center",
            va="center",
            fontsize=9,
            fontweight="bold",
            color="#1f3b73",
            zorder=8,
            bbox=dict(boxstyle="circle,pad=0.2", fc="white", ec="#1f3b73", lw=0.8, alpha=0.9),
        )
    return [Line2D([], [], ls="none", marker="o", ms=9, mfc="none", mec="#1f3b73", label="subgoals (tolerance)")]


def _placement_layer(ax, world, placements, plan_colors):
    if placements is None or not placements.size:
        return []
    goals = np.asarray([g.position for g in world.scenario.subgoals], np.float64)
    k, n = placements.shape[:2]
    pts = placements.reshape(-1, 2)
    cols = np.repeat(plan_colors[:k], n, axis=0)
    base = np.tile(goals[:n], (k, 1))
    moved = np.hypot(*(pts - base).T) > 1e-6
    if np.any(moved):
        segs = np.stack([base[moved], pts[moved]], axis=1)
        ax.add_collection(LineCollection(segs, colors=cols[moved], linewidths=0.6, alpha=0.7, zorder=5))
    ax.scatter(pts[:, 0], pts[:, 1], s=28, marker="X", c=cols, edgecolors="black", linewidths=0.4, zorder=7)
    return [Line2D([], [], ls="none", marker="X", mfc="#888888", mec="black", label="target placements")]


def _hull_xy(world, positions_xy):
    return positions_xy[..., np.asarray(world.hull), :]


# -- the figure ---------------------------------------------------------------


class _Plot:
    """The static figure and the per-plan data an animation moves."""

    def __init__(self, world, metrics, records, placements, title, max_plans, animated):
        self.world = world
        s = world.scenario
        rec = _concat_records(records)
        counts = {}
        if rec is not None:
            counts["records"] = rec[1].shape[0]
        if metrics is not None:
            metrics = list(metrics)
            counts["metrics"] = len(metrics)
        if placements is None and metrics is not None and metrics and all("placement" in m for m in metrics):
            placements = [m["placement"] for m in metrics]
        if placements is not None:
            placements = np.asarray(placements, np.float64)
            if placements.ndim == 2:
                placements = placements[None]
            n_sub = len(s.subgoals)
            if placements.ndim != 3 or placements.shape[1:] != (n_sub, 2):
                raise ValueError(f"placements: expected shape (k, {n_sub}, 2), found {placements.shape}")
            counts["placements"] = placements.shape[0]
        elif rec is None and metrics is None:
            placements = s.placements[None]
            counts["placements"] = 1
        if len(set(counts.values())) > 1:
            raise ValueError(f"the plans do not match: {', '.join(f'{v} {k}' for k, v in counts.items())}")
        self.n_plans = next(iter(counts.values()), 0)
        self.n_drawn = min(self.n_plans, max_plans)
        k = self.n_drawn
        self.metrics = metrics
        self.placements = None if placements is None else placements[:k]
        self.plan_colors = np.asarray([colors.to_rgba(c) for c in _plan_palette(max(k, 1))], np.float64)
        if metrics is not None:
            ok = np.asarray([bool(m.get("success", False)) for m in metrics[:k]], bool)
            self.outcome = np.where(ok[:, None], colors.to_rgba(_SUCCESS), colors.to_rgba(_FAILURE))
            self.ok = ok
        else:
            self.ok = None
            self.outcome = np.tile(colors.to_rgba(_UNKNOWN), (k, 1))

        start = np.asarray(world.start, np.float64)
        self.start_hull = _hull_xy(world, start[:, :2])
        self.ref_start = start[np.asarray(world.vehicle.reference)].mean(0)
        self.time = None
        if rec is not None:
            time, positions, masses = rec
            positions = _clean(positions[:k])
            hull_cols = _columns(masses, world.hull, "hull")
            ref_cols = _columns(masses, world.vehicle.reference, "reference")
            self.time = time
            self.hull = positions[:, :, hull_cols, :2]  # (k, R, H, 2)
            ref = positions[:, :, ref_cols].mean(axis=2)  # (k, R, dim)
            self.ref = np.concatenate([np.broadcast_to(self.ref_start, (k, 1, ref.shape[-1])), ref], axis=1)

        self.box = _extent(world, self.placements, self.start_hull)
        self.fig = Figure(figsize=self._figsize(world, self.box), layout="constrained", dpi=100)
        FigureCanvasAgg(self.fig)
        if world.dim == 3:
            grid = self.fig.add_gridspec(2, 1, height_ratios=[3.0, 1.25])
            self.ax = self.fig.add_subplot(grid[0])
            self.side = self.fig.add_subplot(grid[1])
        else:
            self.ax = self.fig.add_subplot()
            self.side = None
        self._draw_static(title, animated)

    @staticmethod
    def _figsize(world, box):
        """Inches: 10 wide; tall enough for the top view's aspect (and the side profile in 3-D)."""
        x0, y0, x1, y1 = box
        aspect = float(np.clip((y1 - y0) / max(x1 - x0, 1e-9), 0.3, 1.8))
        width = 10.0
        axes_width = width - 3.0 - (1.0 if world.dim == 3 else 0.0)  # the legend, the labels, the colour bar
        height = axes_width * aspect + 1.4  # the titles and the x label
        if world.dim == 3:
            height += 2.8
        return width, float(min(max(height, 4.0), 14.0))

    def _draw_static(self, title, animated):
        world, ax = self.world, self.ax
        box = self.box
        if world.terrain is not None:
            _terrain_layer(self.fig, ax, world)
        handles = _channel_layer(ax, world, box, alpha=0.9 if world.terrain is None else 0.3)
        handles += _obstacle_layer(ax, world)
        handles += _subgoal_layer(ax, world)
        handles += _placement_layer(ax, world, self.placements, self.plan_colors)
        r = np.asarray(world.hull_radii, np.float64)
        self.hull_radii = r
        _circles(ax, self.start_hull, r, facecolors="#ffffff80", edgecolors="black", linewidths=0.9, zorder=4.4)
        handles.append(Line2D([], [], ls="none", marker="o", mfc="white", mec="black", label="start pose"))

        self.traces = self.side_traces = self.balls = None
        self.moving = []  # (axes, artist) redrawn on every frame of an animation, in order
        if self.time is not None:
            k = self.n_drawn
            paths = [self.ref[p, :, :2] for p in range(k)]
            self.paths = paths
            self.traces = LineCollection(
                _segments(paths, 1 if animated else None), colors=self.outcome, linewidths=1.3, alpha=0.8, zorder=5
            )
            ax.add_collection(self.traces)
            if animated:
                self.moving.append((ax, self.traces))
            handles += self._outcome_handles()
            if animated:
                # The hull balls as round markers, one line per (outcome colour, radius): Agg stamps a marker
                # drawn once, much faster than a collection of circles; :meth:`background` sizes them in m.
                self.balls = []
                for colour in np.unique(self.outcome, axis=0):
                    plans = np.flatnonzero(np.all(self.outcome == colour, axis=1))
                    for radius in np.unique(r):
                        line = Line2D(
                            [], [], ls="none", marker="o", mfc=(*colour[:3], 0.35), mec=colour, mew=0.7, zorder=7
                        )
                        ax.add_line(line)
                        self.balls.append((line, plans, np.flatnonzero(r == radius), float(radius)))
                        self.moving.append((ax, line))
            else:
                n_final = min(_N_FINAL, k)
                for p in range(n_final):
                    _circles(
                        ax,
                        self.hull[p, -1],
                        r,
                        facecolors=self.plan_colors[p] * [1, 1, 1, 0.25],
                        edgecolors=self.plan_colors[p],
                        linewidths=1.0,
                        zorder=4.5,
                    )
                if n_final:
                    handles.append(
                        Line2D(
                            [],
                            [],
                            ls="none",
                            marker="o",
                            mfc="#cccccc",
                            mec="#555555",
                            label=f"final pose (first {n_final} plan{'s' if n_final > 1 else ''})",
                        )
                    )
            if self.side is not None:
                self._draw_profile(animated)

        # The view is the static extent (a runaway trajectory does not zoom out), widened in x or y to fill the
        # axes' layout box at an equal aspect (a shrunk box would leave gaps and can clip the y label).
        x0, y0, x1, y1 = box
        ax.dataLim.set_points(np.array([[x0, y0], [x1, y1]], np.float64))
        ax.margins(0.0)
        ax.autoscale(True)
        ax.set_aspect("equal", adjustable="datalim")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title("top view", fontsize="medium")
        ax.grid(True, lw=0.3, alpha=0.4)
        self.fig.legend(handles=handles, loc="outside right upper", fontsize="small", framealpha=0.9)
        self.fig.suptitle(self._title(title), fontsize="medium")
        self.clock = None
        if animated and self.time is not None:
            self.clock = ax.text(
                0.01,
                0.99,
                "",
                transform=ax.transAxes,
                ha="left",
                va="top",
                fontsize=10,
                zorder=9,
                bbox=dict(boxstyle="round", fc="white", ec="#888888", alpha=0.85),
            )
            self.moving.append((ax, self.clock))
        for _, artist in self.moving:
            artist.set_animated(True)

    def _outcome_handles(self):
        if self.ok is None:
            return [Line2D([], [], color=_UNKNOWN, lw=1.5, label=f"trajectories ({self.n_drawn})")]
        n_ok = int(self.ok.sum())
        return [
            Line2D([], [], color=_SUCCESS, lw=1.5, label=f"success ({n_ok})"),
            Line2D([], [], color=_FAILURE, lw=1.5, label=f"failure ({self.n_drawn - n_ok})"),
        ]

    def _draw_profile(self, animated):
        """Side panel: reference height and ground height along the horizontal path length."""
        side, surface = self.side, self.world.terrain.surface
        xy = self.ref[..., :2]
        steps = np.hypot(*np.moveaxis(np.diff(xy, axis=1), -1, 0))
        length = np.concatenate([np.zeros((xy.shape[0], 1)), np.cumsum(np.nan_to_num(steps), axis=1)], axis=1)
        ground = np.asarray(surface.height(np.nan_to_num(xy[..., 0]), np.nan_to_num(xy[..., 1])), np.float64)
        ground[np.isnan(xy[..., 0])] = np.nan
        self.profile = [np.stack([length[p], self.ref[p, :, 2]], 1) for p in range(self.n_drawn)]
        self.ground = [np.stack([length[p], ground[p]], 1) for p in range(self.n_drawn)]
        upto = 1 if animated else None
        self.side_ground = LineCollection(
            _segments(self.ground, upto), colors="#7a5c3a", linewidths=1.0, linestyles="--", alpha=0.7, zorder=2
        )
        self.side_traces = LineCollection(
            _segments(self.profile, upto), colors=self.outcome, linewidths=1.3, alpha=0.85, zorder=3
        )
        side.add_collection(self.side_ground)
        side.add_collection(self.side_traces)
        if animated:
            self.moving += [(side, self.side_ground), (side, self.side_traces)]
        values = np.concatenate(
            [np.concatenate([a[:, 1] for a in self.profile]), np.concatenate([a[:, 1] for a in self.ground])]
        )
        values = values[np.isfinite(values)]
        smax = float(np.nanmax(length)) if np.isfinite(length).any() else 1.0
        side.set_xlim(0.0, max(smax, 1e-3) * 1.02)
        if values.size:
            lo, hi = float(values.min()), float(values.max())
            pad = 0.08 * max(hi - lo, 0.1)
            side.set_ylim(lo - pad, hi + pad)
        side.set_xlabel("horizontal path length of the reference point (m)")
        side.set_ylabel("height (m)")
        side.set_title("side profile: reference point (solid), ground under it (dashed)", fontsize="medium")
        side.grid(True, lw=0.3, alpha=0.4)

    def _title(self, title):
        s = self.world.scenario
        head = title or f"{s.name} ({s.dim}-D)"
        n = self.n_plans
        if self.time is None and self.metrics is None:
            stats = f"{n} placement{'s' if n != 1 else ''}" if n else "world only"
        else:
            stats = f"{n} plan{'s' if n != 1 else ''}"
            if self.metrics:
                n_ok = sum(bool(m.get("success", False)) for m in self.metrics)
                stats += f", {n_ok} succeeded ({100.0 * n_ok / len(self.metrics):.0f}%)"
        if self.n_drawn < n:
            stats += f"; first {self.n_drawn} of {n} drawn"
        return f"{head}\n{stats}"

    def background(self):
        """Draw everything that does not move (and fix the layout); keep its pixels for :meth:`frame`."""
        canvas = self.fig.canvas
        self.fig.draw_without_rendering()  # the layout needs a pass with the labels placed (as savefig does)
        canvas.draw()
        (ox, _), (ux, _) = self.ax.transData.transform([[0.0, 0.0], [1.0, 0.0]])
        points_per_m = abs(ux - ox) * 72.0 / self.fig.dpi  # equal aspect: the same along y
        for line, _, _, radius in self.balls:
            line.set_markersize(2.0 * radius * points_per_m)
        self._background = canvas.copy_from_bbox(self.fig.bbox)

    def frame(self, i):
        """Paint record ``i`` onto the canvas: the background, then the moving artists at that time."""
        upto = i + 2  # the start point, then records 0..i
        self.traces.set_segments(_segments(self.paths, upto))
        for line, plans, cols, _ in self.balls:
            xy = self.hull[plans, i][:, cols].reshape(-1, 2)
            line.set_data(xy[:, 0], xy[:, 1])
        if self.side_traces is not None:
            self.side_traces.set_segments(_segments(self.profile, upto))
            self.side_ground.set_segments(_segments(self.ground, upto))
        self.clock.set_text(f"t = {self.time[i]:.2f} s")
        self.fig.canvas.restore_region(self._background)
        for ax, artist in self.moving:
            ax.draw_artist(artist)


def _plan_palette(k):
    base = [
        colors.to_rgba(c)
        for c in (
            "tab:blue",
            "tab:orange",
            "tab:purple",
            "tab:cyan",
            "tab:pink",
            "tab:olive",
            "tab:brown",
            "gold",
            "navy",
            "teal",
        )
    ]
    return [base[i % len(base)] for i in range(k)]


class _GifWriter(animation.PillowWriter):
    """matplotlib's PillowWriter, taking each frame from the canvas as painted by :meth:`_Plot.frame`
    (no full redraw per frame) and keeping it as a paletted image (a quarter of the memory)."""

    def grab_frame(self, **savefig_kwargs):
        rgb = np.array(self.fig.canvas.buffer_rgba())[..., :3]
        self._frames.append(Image.fromarray(rgb).quantize(colors=255, method=Image.Quantize.FASTOCTREE))


class _Mp4Writer(animation.FFMpegWriter):
    """matplotlib's FFMpegWriter, piping each frame's canvas pixels (RGBA) as painted by :meth:`_Plot.frame`."""

    def __init__(self, fps):
        super().__init__(fps=fps)
        self.frame_format = "rgba"

    def grab_frame(self, **savefig_kwargs):
        self._proc.stdin.write(self.fig.canvas.buffer_rgba())


# -- entry point --------------------------------------------------------------


def render(world, out, *, metrics=None, records=None, placements=None, title=None, fps=20, max_plans=64) -> Path:
    """Draw a world and its plans into ``out``: a still image or an animation, by extension.

    Args:
      world: the :class:`~planning.world.World`.
      out: the file to write: ``.png``, ``.pdf``, ``.svg`` (a still image), ``.gif`` or ``.mp4`` (an
        animation, one frame per record; ``.mp4`` needs ffmpeg).
      metrics: the plans' metric dicts (their ``success`` colours the trajectories; their ``placement``
        gives the placements when ``placements`` is not given).
      records: the :class:`~planning.evaluate.PlanRecords` of the plans (or a list of them, one per chunk).
      placements: ``(k, n_subgoals, 2)`` or ``(n_subgoals, 2)`` target placements (m); without records,
        metrics or placements, the scenario's own placements are drawn.
      title: the headline (default: the scenario's name); a second line gives the plans and success rate.
      fps: animation frames per second.
      max_plans: draw at most this many plans (the first ones).

    Returns:
      the :class:`~pathlib.Path` written.

    Raises:
      ValueError: an unsupported extension, ``.mp4`` without ffmpeg, an animation without records, or
        metrics, records and placements that do not describe the same number of plans.
    """
    out = Path(out).expanduser()
    suffix = out.suffix.lower()
    supported = STILL_FORMATS + ANIMATION_FORMATS
    if suffix not in supported:
        raise ValueError(
            f"cannot render to {out.name!r}: unsupported extension {suffix or '(none)'!r}; "
            f"supported: {', '.join(supported)}"
        )
    animated = suffix in ANIMATION_FORMATS
    if suffix == ".mp4" and not animation.writers.is_available("ffmpeg"):
        raise ValueError(f"cannot write {out.name!r}: ffmpeg is not available for .mp4; use .gif instead")
    if animated and (records is None or _concat_records(records) is None):
        raise ValueError(f"cannot animate {out.name!r} without records (Evaluator(record_every=...))")
    if not (isinstance(fps, int | float) and math.isfinite(fps) and fps > 0):
        raise ValueError(f"fps: expected a positive number, found {fps!r}")
    if int(max_plans) < 1:
        raise ValueError(f"max_plans: expected at least 1, found {max_plans!r}")

    plot = _Plot(world, metrics, records, placements, title, int(max_plans), animated)
    out = Path(os.path.abspath(out))
    try:
        with atomic_target(out) as tmp:
            if animated:
                writer, dpi = (_GifWriter(fps=fps), 80) if suffix == ".gif" else (_Mp4Writer(fps), 100)
                plot.fig.set_dpi(dpi)
                with writer.saving(plot.fig, str(tmp), dpi):
                    plot.background()  # after setup, which may round the figure's size for the codec
                    for i in range(len(plot.time)):
                        plot.frame(i)
                        writer.grab_frame()
            else:
                plot.fig.savefig(tmp, format=suffix[1:], dpi=120)
    finally:
        plot.fig.clear()
    return out
