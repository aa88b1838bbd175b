"""Scenario -> world: terrain balls, vehicle network, generalized obstacles, physical targets.

:func:`build_world` turns a :class:`~planning.scenario.Scenario` into a
:class:`World`: the vehicle's network (with its stability checked for the
scenario's time step, contacts and obstacles included), the terrain's balls
and their contact hook (3-D), the generalized obstacles Phi(T ⊕ C), the target
law, and the vehicle's start state (settled onto the terrain in 3-D). The
world is static configuration: one compiled program per world and batch
size serves every placement of targets.
"""

from __future__ import annotations

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np

from mass_net import NetworkBuilder, contacts, integrate, stability, vehicles
from mass_net import terrain as terrain_lib
from planning.obstacles import GeneralizedObstacles, border_balls
from planning.targets import TargetLaw

__all__ = ["GRAVITY", "World", "WorldError", "build_world", "make_terrain"]

GRAVITY = 9.81  # m/s^2
_SETTLE_LIFT = 0.005  # m: the wheels start this far above the highest ground under them


class WorldError(ValueError):
    """A scenario that cannot become a world (unstable, too large, off the terrain), with the numbers."""

    def __init__(self, key, message):
        super().__init__(f"{key}: {message}" if key else message)
        self.key = key
        self.message = message


class _Hooks:
    """Sum of several force hooks (forces added, flags or-ed)."""

    def __init__(self, hooks):
        self.hooks = tuple(hooks)

    def __call__(self, x, v, params_k, step):
        total, flags = None, None
        for hook in self.hooks:
            out = hook(x, v, params_k, step)
            force, raised = out if isinstance(out, tuple) else (out, None)
            total = force if total is None else total + force
            if raised is not None:
                flags = raised if flags is None else flags | raised
        return total, flags


@dataclasses.dataclass(frozen=True, eq=False)
class World:
    """Everything a batch of plans of one scenario shares.

    Attributes:
      scenario: the :class:`~planning.scenario.Scenario`.
      dim: 2 or 3.
      net: the vehicle's :class:`~mass_net.network.Network` (and target-free).
      vehicle: the :class:`~mass_net.vehicles.Vehicle`.
      terrain: the :class:`~mass_net.terrain.Terrain` (3-D) or ``None``.
      contact: the wheel-terrain :class:`~mass_net.contacts.TerrainContact` (3-D) or ``None``.
      obstacles: the :class:`~planning.obstacles.GeneralizedObstacles`.
      targets: the :class:`~planning.targets.TargetLaw`.
      integ: the integrator (its force hook: contacts and obstacles).
      start: ``(n_masses, dim)`` positions at the start of every plan (settled in 3-D), at rest.
      report: the :class:`~mass_net.stability.StabilityReport` of the time step.
      hull: indices of the vehicle's hull masses (radius > 0), which obstacles and the channel act on.
      hull_radii: their radii (m).
      smooth: the smooth laws and soft switching (for gradients).
    """

    scenario: object
    dim: int
    net: object
    vehicle: object
    terrain: object
    contact: object
    obstacles: GeneralizedObstacles
    targets: TargetLaw
    integ: integrate.Verlet
    start: np.ndarray
    report: stability.StabilityReport
    hull: np.ndarray
    hull_radii: np.ndarray
    smooth: bool

    @property
    def dt(self) -> float:
        return self.integ.dt

    @property
    def dtype(self):
        return self.net.params.mass.dtype

    def describe(self) -> str:
        """A human summary: masses, links, balls, the stable time-step bound."""
        s = self.scenario
        lines = [
            f"scenario {s.name!r} ({self.dim}-D), {s.sim.duration:g} s at dt = {self.dt:g} s "
            f"({s.sim.steps} steps, sampled every {s.sim.sample_steps})",
            f"vehicle {self.vehicle.kind}: {len(self.vehicle.masses)} masses, {self.net.n_links} links, "
            f"{self.vehicle.total_mass:g} kg, {len(self.vehicle.wheels)} wheels, {len(self.hull)} hull balls",
        ]
        if self.terrain is not None:
            grid = self.contact.grid
            lines.append(
                f"terrain {s.terrain.source}: {self.terrain.n_balls} balls of radius {self.terrain.radius:.3g} m "
                f"(+ {len(s.obstacles)} rocks); contact grid {grid.shape[0]} x {grid.shape[1]} cells, "
                f"{grid.capacity} candidates per wheel"
            )
        n_real = int(self.obstacles.real.sum())
        lines.append(
            f"generalized obstacles: {self.obstacles.n_balls - n_real} channel border balls, {n_real} real obstacles, "
            f"safety distance {self.obstacles.safety_distance:g} m"
            + (f", {self.obstacles.grid.capacity} candidates per hull ball" if self.obstacles.grid else "")
        )
        lines.append(f"targets: {self.targets.n_subgoals} subgoals")
        lines.append(self.report.describe())
        return "\n".join(lines)


def _dtype(precision):
    if precision == "float64":
        if not jax.config.jax_enable_x64:
            raise WorldError("sim.precision", "float64 needs JAX's x64 mode: jax.config.update('jax_enable_x64', True)")
        return jnp.float64
    return jnp.float32


def _channel_box(scenario):
    pts = [np.asarray(scenario.channel.centerline, np.float64)]
    pts.append(np.asarray(scenario.vehicle.start, np.float64)[None])
    lo = np.min(np.concatenate(pts), axis=0) - scenario.channel.half_width
    hi = np.max(np.concatenate(pts), axis=0) + scenario.channel.half_width
    return lo, hi


def make_terrain(scenario, wheel_radius) -> terrain_lib.Terrain:
    """The terrain's balls for a 3-D scenario (its ``[terrain]`` table)."""
    cfg = scenario.terrain
    law = terrain_lib.GroundLaw(
        stiffness=cfg.stiffness,
        damping=cfg.damping,
        friction=cfg.friction,
        rolling_resistance=cfg.rolling_resistance,
        slip_velocity=cfg.slip_velocity,
    )
    size = tuple(float(s) for s in cfg.size)
    origin = cfg.origin
    if origin is None and cfg.source in ("plane", "hills", "rocks"):
        lo, hi = _channel_box(scenario)
        origin = tuple(0.5 * (lo + hi) - 0.5 * np.asarray(size))
    if cfg.source == "plane":
        surface = terrain_lib.plane(size, spacing=cfg.spacing or 0.5, height=cfg.height, origin=origin)
    elif cfg.source == "hills":
        surface = terrain_lib.hills(
            size, cfg.height, seed=cfg.seed, n_bumps=cfg.n_bumps, spacing=cfg.spacing, origin=origin
        )
    elif cfg.source == "rocks":
        surface = terrain_lib.rocks(
            size,
            n_rocks=cfg.n_rocks,
            seed=cfg.seed,
            radius_range=tuple(cfg.rock_radius),
            base_height=cfg.height,
            spacing=cfg.spacing,
            origin=origin,
        )
    elif cfg.source == "heightfield":
        surface = terrain_lib.load_heightfield(cfg.file, spacing=cfg.spacing)
    elif cfg.source == "mesh":
        surface = terrain_lib.from_mesh(cfg.file)
    else:  # the scenario validator lists the sources
        raise WorldError("terrain.source", f"unknown terrain source {cfg.source!r}")
    kwargs = dict(radius=cfg.ball_radius, wheel_radius=wheel_radius, law=law)
    if cfg.meshing == "dynamic":
        return terrain_lib.ball_mesh(surface, seed=cfg.seed, **kwargs)
    return terrain_lib.place_on_heightfield(surface, **kwargs)


def _rocks(scenario, surface):
    """Rock balls ``(centers (k, 3), radii (k,))`` for the real obstacles on a terrain."""
    if not scenario.obstacles:
        return None
    centers, radii = [], []
    for obstacle in scenario.obstacles:
        x, y = obstacle.center
        height = obstacle.radius if obstacle.height is None else obstacle.height
        ground = float(surface.height(x, y))
        if not math.isfinite(ground):
            raise WorldError("obstacles", f"obstacle at ({x:g}, {y:g}) is outside the terrain")
        # a ball whose top is `height` above the ground and whose footprint at the ground is `radius`
        big = (obstacle.radius**2 + height**2) / (2 * height)
        centers.append((x, y, ground + height - big))
        radii.append(big)
    return np.asarray(centers), np.asarray(radii)


def _build_vehicle(kind, builder, spec, **kwargs):
    """:func:`mass_net.vehicles.build`, its refusal of the spec's values a :class:`WorldError` of ``vehicle``."""
    try:
        return vehicles.build(kind, builder, spec, **kwargs)
    except ValueError as err:
        raise WorldError("vehicle", f"{kind}: {err}") from None


def _obstacle_grid_key(scenario, border, hull_radii):
    """The key whose length most likely made the generalized obstacles' contact grid too large.

    The grid spans the obstacle balls in cells of about half a ball radius, and
    each cell lists the balls within a hull ball's reach (its radius plus the
    safety distance) of it: a huge safety distance, hull ball (``hull_radii``)
    or obstacle, or an obstacle far outside the channel's borders (``border``:
    their ball centres) blows it up. (The grid also refuses a vehicle without hull balls.)
    """
    lo, hi = border.min(axis=0), border.max(axis=0)
    hull = float(hull_radii.max()) if hull_radii.size else math.inf  # no hull balls at all: the vehicle's fault
    blame = [(scenario.channel.safety_distance, "channel.safety_distance"), (hull, "vehicle")]
    for i, obstacle in enumerate(scenario.obstacles):
        center = np.asarray(obstacle.center, np.float64)
        blame.append((obstacle.radius, f"obstacles[{i}].radius"))
        blame.append((float(np.max(np.maximum(lo - center, center - hi))), f"obstacles[{i}].center"))
    return max(blame)[1]


def _start_height(vehicle, positions, surface, start):
    """Lift (m) that puts the wheels of ``vehicle``, built at ``positions`` at z = 0, just above the ground."""
    wheels = positions[vehicle.wheels]
    ground = surface.height(wheels[:, 0], wheels[:, 1])
    if not np.all(np.isfinite(ground)):
        raise WorldError("vehicle.start", f"the vehicle at ({start[0]:g}, {start[1]:g}) is not over the terrain")
    # each wheel's bottom sits at its hub minus its radius; lift the whole vehicle above the highest ground
    bottoms = wheels[:, 2] - vehicle.wheel_radius
    return float(np.max(ground - bottoms)) + _SETTLE_LIFT


def build_world(scenario, *, smooth=False, settle=True) -> World:
    """The :class:`World` of a scenario.

    Args:
      scenario: a validated :class:`~planning.scenario.Scenario`.
      smooth: smooth laws and soft target switching (tuning); evaluation uses the exact ones.
      settle: in 3-D, let the vehicle settle onto the terrain for ``sim.settle`` seconds first.

    Raises:
      WorldError: the time step is unstable for this world, the terrain would
        not fit in memory, or the vehicle is not over the terrain; the message
        names the key and the numbers.
    """
    dtype = _dtype(scenario.sim.precision)
    dim = scenario.dim
    kind = scenario.vehicle.kind
    spec = dict(scenario.vehicle.params)
    b = NetworkBuilder(dim, dtype=dtype)
    terrain = None
    if dim == 3:
        # the vehicle at ground level first: its wheel size sizes the terrain balls, its wheels' footprint the start
        probe_builder = NetworkBuilder(3)
        (x, y), heading = scenario.vehicle.start, scenario.vehicle.heading
        probe = _build_vehicle(kind, probe_builder, spec, start=(x, y, 0.0), heading=heading)
        try:
            terrain = make_terrain(scenario, float(np.max(probe.wheel_radius)))
        except (ValueError, MemoryError) as err:
            raise WorldError("terrain", str(err)) from None
        z0 = _start_height(probe, probe_builder.positions(), terrain.surface, (x, y))
        start = (x, y, z0)
    else:
        start = tuple(scenario.vehicle.start)
    vehicle = _build_vehicle(kind, b, spec, start=start, heading=scenario.vehicle.heading)
    net = b.build()
    radii = np.asarray(net.params.radius, np.float64)
    hull = np.asarray([i for i in vehicle.masses if radii[i] > 0], np.int32)
    ch = scenario.channel
    rho = ch.ball_radius or 0.2
    try:
        border = border_balls(ch.centerline, ch.half_width, rho)
    except ValueError as err:
        raise WorldError("channel", str(err)) from None
    real_c = np.asarray([o.center for o in scenario.obstacles], np.float64).reshape(-1, 2)
    real_r = np.asarray([o.radius for o in scenario.obstacles], np.float64)
    try:
        obstacles = GeneralizedObstacles(
            np.concatenate([border, real_c]),
            np.concatenate([np.full(len(border), rho), real_r]),
            np.concatenate([np.zeros(len(border), bool), np.ones(len(real_c), bool)]),
            hull,
            radii[hull],
            safety_distance=ch.safety_distance,
            stiffness=ch.stiffness,
            damping=ch.damping,
            smooth=smooth,
            dim=dim,
        )
    except ValueError as err:
        key = _obstacle_grid_key(scenario, border, radii[hull])
        raise WorldError(key, f"the generalized obstacles: {err}") from None
    hooks = [obstacles]
    k_extra, z_extra = obstacles.stability_terms(net.n_masses)
    contact = None
    if dim == 3:
        try:
            contact = contacts.terrain_contact(
                terrain, vehicle, obstacles=_rocks(scenario, terrain.surface), smooth=smooth, gravity=GRAVITY
            )
        except ValueError as err:
            raise WorldError("terrain", str(err)) from None
        hooks.insert(0, contact)
        k, z = contact.stability_terms(net.n_masses)
        k_extra, z_extra = k_extra + k, z_extra + z
    t = scenario.targets
    n_pull = len(vehicle.pull)
    np.add.at(k_extra, vehicle.pull, t.stiffness / n_pull)
    np.add.at(z_extra, vehicle.pull, t.damping / n_pull)
    law = TargetLaw(
        [g.position for g in scenario.subgoals],
        [g.tolerance for g in scenario.subgoals],
        stiffness=t.stiffness,
        max_force=t.max_force,
        damping=t.damping,
        smooth=smooth,
        switching_width=t.switching_width,
    )
    gravity = (0.0, 0.0, -GRAVITY) if dim == 3 else None
    kwargs = dict(gravity=gravity, force_hook=_Hooks(hooks), extra_stiffness=k_extra, extra_damping=z_extra)
    integ = integrate.verlet(net.topology, scenario.sim.dt, drag=scenario.sim.drag, **kwargs)
    try:
        report = integ.check(net.params)
    except ValueError as err:
        raise WorldError("sim.dt", str(err)) from None
    x0 = np.asarray(net.positions, np.float64)
    if dim == 3 and settle and scenario.sim.settle > 0:
        x0 = _settle(net, integ, x0, scenario.sim, kwargs)
    return World(
        scenario=scenario,
        dim=dim,
        net=net,
        vehicle=vehicle,
        terrain=terrain,
        contact=contact,
        obstacles=obstacles,
        targets=law,
        integ=integ,
        start=x0,
        report=report,
        hull=hull,
        hull_radii=radii[hull],
        smooth=smooth,
    )


def _settle(net, integ, x0, sim, kwargs):
    """Settle the vehicle onto the terrain with no target, under a medium drag that keeps it from rolling away.

    The drag ``c = m_min / (4 dt)`` uses a quarter of the per-sample stability
    margin of the lightest mass; a vehicle on a slope then creeps at
    ``m g sin(theta) / (n c)``, a few cm/s, instead of rolling freely.
    """
    m_min = float(np.min(np.asarray(net.params.mass)[~net.topology.fixed]))
    drag = max(sim.drag, m_min / (4.0 * sim.dt))
    settler = integrate.verlet(net.topology, sim.dt, drag=drag, **kwargs)
    steps = max(1, int(round(sim.settle / sim.dt)))
    state = settler.init(jnp.asarray(x0, net.params.mass.dtype))
    final, _ = integrate.rollout(settler, state, net.params, steps)
    x = np.asarray(final.position, np.float64)
    if bool(final.diverged) or not np.all(np.isfinite(x)):
        raise WorldError("sim.settle", "the vehicle diverged while settling onto the terrain")
    return x
