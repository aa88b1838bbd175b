"""Vehicles Phi(M), built from parameters: never hand-written arrays.

Rigid parts are almost indeformable springs; articulations are spring/damper
structures (paper, section 3.2 and Fig. 2b). Each builder adds its masses and
links to a :class:`~mass_net.network.NetworkBuilder` and returns a
:class:`Vehicle` that names its reference point, its contact (wheel) masses,
the masses a physical target pulls, and its chassis frame (for tilt).

Masses with a radius are the vehicle's hull balls, its shape for what a world
puts around it (a plan's channel borders and obstacles): the wheels and, for
rover6, rigid6 and tracked, balls on the body (and rover6's hitch). Only
``Vehicle.wheels`` touch the terrain.

Local frame of every vehicle: x forward, y left, z up; ``start`` places the
local origin (on the ground, under the vehicle's centre) and ``heading``
rotates it about z.

* :func:`train`: the planar train of experiment 6.2 (2-D).
* :func:`rover6`: the articulated six-wheel rover of experiment 6.3 (3-D).
* :func:`rigid6`: the same rover with its joints locked.
* :func:`tracked`: a tracked vehicle, each track a loop of balls around grooved wheels (3-D).
* :func:`rim_wheel`: a wheel made of a ring of balls on spokes, which rolls
  through contact friction (2-D or 3-D).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

__all__ = [
    "KINDS",
    "RimWheelSpec",
    "Rover6Spec",
    "TrackedSpec",
    "TrainSpec",
    "Vehicle",
    "build",
    "frame_axes",
    "part_name",
    "reference_point",
    "rigid6",
    "rim_wheel",
    "rover6",
    "tilt_deg",
    "tracked",
    "train",
]


@dataclasses.dataclass(frozen=True, eq=False)
class Vehicle:
    """What the rest of physplan needs to know about a built vehicle.

    Attributes:
      kind: ``train``, ``rover6``, ``rigid6``, ``tracked`` or ``rim_wheel``.
      masses: indices of all its masses in the network.
      wheels: indices of its contact masses (the only ones that touch the terrain).
      wheel_radius: ``(n_wheels,)`` contact radius of each (m).
      axles: ``(n_wheels, 2)`` masses whose difference is each wheel's axle
        direction (rolling wheels), or ``None``.
      contact_law: ``"rolling"``, ``"contact"`` or ``"planar_wheel"``.
      pull: masses a physical target attracts (the propelling force is shared among them).
      reference: masses whose mean is the reference point.
      frame: ``(rear, front, right, left)`` index arrays: forward is
        ``mean(front) - mean(rear)``, left ``mean(left) - mean(right)``.
      total_mass: kg.
      dim: 2 or 3.
      parts: what each of ``masses`` is, in the same order (``"cart 2 rear-left
        corner"``, ``"front left wheel"``), for messages; see :func:`part_name`.
    """

    kind: str
    masses: np.ndarray
    wheels: np.ndarray
    wheel_radius: np.ndarray
    axles: np.ndarray | None
    contact_law: str
    pull: np.ndarray
    reference: np.ndarray
    frame: tuple
    total_mass: float
    dim: int
    parts: tuple = ()


def _place(local, start, heading, dim):
    """Local (x fwd, y left, z up) points to the world."""
    local = np.asarray(local, np.float64)
    c, s = np.cos(heading), np.sin(heading)
    rot = np.array([[c, -s], [s, c]])
    out = local.copy()
    out[:, :2] = local[:, :2] @ rot.T + np.asarray(start, np.float64)[:2]
    if dim == 3 and len(start) > 2:
        out[:, 2] = local[:, 2] + float(start[2])
    return out


def _parts(masses, names):
    """``names`` (``{mass index: name}``) in the order of ``masses``; unnamed masses get ``"mass i"``."""
    return tuple(names.get(int(i), f"mass {int(i)}") for i in masses)


def part_name(vehicle: Vehicle, mass) -> str:
    """What network mass ``mass`` is on ``vehicle``: ``"cart 4 rear-left corner (mass 25)"``, or ``"mass 25"``."""
    mass = int(mass)
    where = np.flatnonzero(np.asarray(vehicle.masses) == mass)
    parts = getattr(vehicle, "parts", ())
    if where.size and len(parts) == len(vehicle.masses):
        return f"{parts[int(where[0])]} (mass {mass})"
    return f"mass {mass}"


def _all_pairs(idx):
    idx = np.asarray(idx)
    return np.array([(idx[a], idx[b]) for a in range(len(idx)) for b in range(a + 1, len(idx))])


# -- train (experiment 6.2) ---------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrainSpec:
    """A planar train of carts joined by pin articulations.

    Each cart is a rigid rectangle of four corner balls (the shape obstacles
    feel) with one axle of two wheels at its middle, so a cart turns without
    skidding; consecutive carts share a pin joint on their centre line.

    Attributes:
      n_carts: number of carts.
      cart_length, cart_width: m.
      gap: distance between consecutive carts (m), the pin joint in its middle.
      corner_mass, wheel_mass, joint_mass: kg.
      ball_radius: radius of the corner balls' interaction area (m).
      stiffness, damping: of the rigid links (N/m, N*s/m).
      joint_damping: rotational damping of each articulation (N*s/m on the
        links between neighbouring corners).
      lateral_friction, rolling_resistance: of the wheels on the ground (-).
      slip_velocity: Coulomb regularisation (m/s).
      gravity: presses the wheels onto the ground plane (m/s^2).
    """

    n_carts: int = 4
    cart_length: float = 1.0
    cart_width: float = 0.6
    gap: float = 0.4
    corner_mass: float = 3.0
    wheel_mass: float = 4.0
    joint_mass: float = 1.0
    ball_radius: float = 0.25
    stiffness: float = 2.0e5
    damping: float = 100.0
    joint_damping: float = 20.0
    lateral_friction: float = 0.8
    rolling_resistance: float = 0.05
    slip_velocity: float = 0.05
    gravity: float = 9.81


def train(builder, spec: TrainSpec = TrainSpec(), *, start=(0.0, 0.0), heading=0.0, name="train") -> Vehicle:
    """Add the train of experiment 6.2 (2-D); ``start`` is the lead cart's centre."""
    if builder.dim != 2:
        raise ValueError(f"the train is a planar vehicle: build it in 2-D, not {builder.dim}-D")
    if spec.n_carts < 1:
        raise ValueError(f"n_carts must be at least 1, got {spec.n_carts}")
    first = builder.n_masses
    ground = builder.add_masses([start[0], start[1]], fixed=True)
    pitch = spec.cart_length + spec.gap
    half_l, half_w = spec.cart_length / 2, spec.cart_width / 2
    carts, wheels, axles = [], [], []
    rigid, joints, soft = [], [], []
    for k in range(spec.n_carts):
        x0 = -k * pitch
        corners_local = [[x0 + half_l, half_w], [x0 + half_l, -half_w], [x0 - half_l, half_w], [x0 - half_l, -half_w]]
        fl, fr, rl, rr = builder.add_masses(
            _place(corners_local, start, heading, 2), mass=spec.corner_mass, radius=spec.ball_radius
        )
        inset = half_w - 0.05
        wl, wr = builder.add_masses(
            _place([[x0, inset], [x0, -inset]], start, heading, 2), mass=spec.wheel_mass, radius=0.0
        )
        rigid += [(fl, fr), (rl, rr), (fl, rl), (fr, rr), (fl, rr), (fr, rl)]
        rigid += [(wl, fl), (wl, rl), (wl, fr), (wr, fr), (wr, rr), (wr, fl)]
        wheels += [wl, wr]
        axles += [(wr, wl), (wr, wl)]
        carts.append((fl, fr, rl, rr))
        if k > 0:
            _, _, prl, prr = carts[k - 1]
            j = builder.add_masses(
                _place([[x0 + half_l + spec.gap / 2, 0.0]], start, heading, 2), mass=spec.joint_mass
            )[0]
            joints += [(j, prl), (j, prr), (j, fl), (j, fr)]
            soft += [(prl, fl), (prr, fr)]
    builder.add_links(f"{name}_rigid", "spring_damper", np.array(rigid), stiffness=spec.stiffness, damping=spec.damping)
    builder.add_links(f"{name}_pins", "spring_damper", np.array(joints), stiffness=spec.stiffness, damping=spec.damping)
    builder.add_links(f"{name}_joint_damping", "damper", np.array(soft), damping=spec.joint_damping)
    cart_mass = 4 * spec.corner_mass + 2 * spec.wheel_mass
    total = spec.n_carts * cart_mass + (spec.n_carts - 1) * spec.joint_mass
    wheel_load = (total / (2 * spec.n_carts)) * spec.gravity
    table = np.array([(int(ground[0]), w, a, b) for w, (a, b) in zip(wheels, axles)])
    builder.add_links(
        f"{name}_wheels",
        "planar_wheel",
        table,
        normal_force=wheel_load,
        lateral_friction=spec.lateral_friction,
        rolling_resistance=spec.rolling_resistance,
        slip_velocity=spec.slip_velocity,
    )
    lead = carts[0]
    masses = np.arange(first + 1, builder.n_masses)
    builder.label(name, masses)
    names = {}
    for k, corners in enumerate(carts):
        for corner, where in zip(corners, ("front-left", "front-right", "rear-left", "rear-right")):
            names[int(corner)] = f"cart {k + 1} {where} corner"
        names[int(wheels[2 * k])] = f"cart {k + 1} left wheel"
        names[int(wheels[2 * k + 1])] = f"cart {k + 1} right wheel"
    for k in range(1, spec.n_carts):
        names[int(joints[4 * (k - 1)][0])] = f"pin joint of carts {k} and {k + 1}"
    return Vehicle(
        kind="train",
        masses=masses,
        wheels=np.array(wheels),
        wheel_radius=np.zeros(len(wheels)),
        axles=np.array(axles),
        contact_law="planar_wheel",
        pull=np.array([lead[0], lead[1]]),
        reference=np.array(lead),
        frame=(
            np.array([lead[2], lead[3]]),
            np.array([lead[0], lead[1]]),
            np.array([lead[1], lead[3]]),
            np.array([lead[0], lead[2]]),
        ),
        total_mass=float(total),
        dim=2,
        parts=_parts(masses, names),
    )


# -- rover6 / rigid6 (experiment 6.3) ----------------------------------------


@dataclasses.dataclass(frozen=True)
class Rover6Spec:
    """A Marsokhod-like rover: three axle modules on passive joints, six wheels.

    Each module is a rigid triangle (two wheel hubs and a top mass); two
    consecutive modules share a ball joint (a joint mass rigidly tied to both)
    and are held by soft spring/damper links between their hubs, so they can
    roll against each other (the links change length only to second order in
    roll) and pitch and yaw against a moderate stiffness. Gravity and the
    ground reactions then set the configuration that keeps all six wheels on
    the ground (paper, 6.3). The wheels are point masses of the given contact
    radius (the paper's conical wheels, at their mean radius).

    Attributes:
      wheel_radius: m (Marsokhod: about 0.17).
      axle_spacing: distance between consecutive axles (m).
      track: distance between left and right wheels (m).
      top_height: height of each module's top mass above its hubs (m).
      joint_height: height of the ball joints above the hubs (m).
      wheel_mass, top_mass, joint_mass, hitch_mass: kg (default total 70 kg).
      hitch: distance of the tow hitch ahead of the front axle (m), at hub
        height, rigidly tied to the front module; a physical target pulls the
        hitch, so the front module steers toward it like a towed axle (a
        lateral pull on the wheels themselves meets their lateral friction and
        turns nothing). ``0``: no hitch, the target pulls the six wheels.
      body_radius: radius (m) of the body's hull balls, one on each module's
        top mass, so that the channel's borders and the obstacles meet the
        body and not only the wheels. Default 0.23 = ``track / 2 -
        wheel_radius``: the body fills the room between the wheels, touching
        neither wheel's ball in plan; its balls' bottoms sit ``top_height -
        0.23`` = 0.12 m above the hubs, 0.29 m above flat ground. ``0``: no
        body balls.
      hitch_radius: radius (m) of the hitch's hull ball, which meets an
        obstacle first when the rover drives at it head on. Default 0.08,
        under half the hub height (0.17 m) at which the hitch rides, so its
        ball clears flat ground by 0.09 m and ground rising up to about 11
        degrees ahead of the front wheels. ``0``: no hitch ball.
      stiffness, damping: rigid links (N/m, N*s/m).
      joint_stiffness, joint_damping: the articulations' soft links.
      locked: lock the joints (the rigid6 variant).
    """

    wheel_radius: float = 0.17
    axle_spacing: float = 0.55
    track: float = 0.8
    top_height: float = 0.35
    joint_height: float = 0.25
    wheel_mass: float = 7.0
    top_mass: float = 6.0
    joint_mass: float = 4.0
    hitch: float = 0.45
    hitch_mass: float = 2.0
    body_radius: float = 0.23
    hitch_radius: float = 0.08
    stiffness: float = 1.0e5
    damping: float = 100.0
    joint_stiffness: float = 2.0e4
    joint_damping: float = 300.0
    locked: bool = False


def rover6(builder, spec: Rover6Spec = Rover6Spec(), *, start=(0.0, 0.0, 0.0), heading=0.0, name=None) -> Vehicle:
    """Add the articulated rover of experiment 6.3 (3-D).

    ``start``: ``(x, y, z)`` of the ground point under the middle axle; the
    wheels' bottoms are at that height.
    """
    if builder.dim != 3:
        raise ValueError(f"rover6 is a 3-D vehicle: build it in 3-D, not {builder.dim}-D")
    kind = "rigid6" if spec.locked else "rover6"
    name = name or kind
    start = tuple(start) + (0.0,) * (3 - len(start))
    first = builder.n_masses
    r = spec.wheel_radius
    hubs, tops = [], []
    for x in (spec.axle_spacing, 0.0, -spec.axle_spacing):
        left, right = builder.add_masses(
            _place([[x, spec.track / 2, r], [x, -spec.track / 2, r]], start, heading, 3),
            mass=spec.wheel_mass,
            radius=r,
        )
        top = builder.add_masses(
            _place([[x, 0.0, r + spec.top_height]], start, heading, 3), mass=spec.top_mass, radius=spec.body_radius
        )[0]
        hubs.append((left, right))
        tops.append(top)
    rigid, soft = [], []
    for (left, right), top in zip(hubs, tops):
        rigid += [(left, right), (left, top), (right, top)]
    joints = []
    for k in range(2):
        x = (spec.axle_spacing if k == 0 else 0.0) - spec.axle_spacing / 2
        j = builder.add_masses(_place([[x, 0.0, r + spec.joint_height]], start, heading, 3), mass=spec.joint_mass)[0]
        joints.append(j)
        for module in (k, k + 1):
            rigid += [(j, hubs[module][0]), (j, hubs[module][1]), (j, tops[module])]
        pairs = [(hubs[k][0], hubs[k + 1][0]), (hubs[k][1], hubs[k + 1][1])]
        if spec.locked:
            rigid += pairs + [(hubs[k][0], hubs[k + 1][1]), (hubs[k][1], hubs[k + 1][0]), (tops[k], tops[k + 1])]
        else:
            soft += pairs
    pull = None
    if spec.hitch > 0:
        hitch = builder.add_masses(
            _place([[spec.axle_spacing + spec.hitch, 0.0, r]], start, heading, 3),
            mass=spec.hitch_mass,
            radius=spec.hitch_radius,
        )[0]
        rigid += [(hitch, hubs[0][0]), (hitch, hubs[0][1]), (hitch, tops[0])]
        pull = np.array([hitch])
    builder.add_links(f"{name}_rigid", "spring_damper", np.array(rigid), stiffness=spec.stiffness, damping=spec.damping)
    if soft:
        builder.add_links(
            f"{name}_joints",
            "spring_damper",
            np.array(soft),
            stiffness=spec.joint_stiffness,
            damping=spec.joint_damping,
        )
    wheels = np.array([h for pair in hubs for h in pair])
    axles = np.array([(right, left) for left, right in hubs for _ in range(2)])
    masses = np.arange(first, builder.n_masses)
    builder.label(name, masses)
    names = {}
    for module, (left, right), top in zip(("front", "middle", "rear"), hubs, tops):
        names.update({int(left): f"{module} left wheel", int(right): f"{module} right wheel"})
        names[int(top)] = f"{module} module top"
    names.update({int(joints[0]): "front-middle joint", int(joints[1]): "middle-rear joint"})
    if pull is not None:
        names[int(pull[0])] = "hitch"
    total = 6 * spec.wheel_mass + 3 * spec.top_mass + 2 * spec.joint_mass + (spec.hitch_mass if spec.hitch > 0 else 0.0)
    return Vehicle(
        kind=kind,
        masses=masses,
        wheels=wheels,
        wheel_radius=np.full(6, r),
        axles=axles,
        contact_law="rolling",
        pull=wheels if pull is None else pull,
        reference=np.array([tops[1]]),
        frame=(np.array([tops[2]]), np.array([tops[0]]), np.array([hubs[1][1]]), np.array([hubs[1][0]])),
        total_mass=float(total),
        dim=3,
        parts=_parts(masses, names),
    )


def rigid6(builder, spec: Rover6Spec = Rover6Spec(), **kwargs) -> Vehicle:
    """rover6 with its joints locked by stiff links, for comparison."""
    return rover6(builder, dataclasses.replace(spec, locked=True), **kwargs)


# -- tracked ----------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class TrackedSpec:
    """Two tracks, each a tensioned loop of balls around a front, a middle and a rear wheel.

    Every wheel is two discs on its axle (a groove): a track ball rests on
    both, which centres it laterally. The wheels press on the tracks through
    frictionless non-penetration; the track balls grip the ground with
    friction, so pulling the chassis makes the tracks circulate.

    Attributes:
      length: distance between front and rear wheel centres (m).
      track: distance between the two tracks (m).
      wheel_radius: radius of the wheels' discs (m).
      groove: distance between the two discs of a wheel (m).
      ball_radius: track balls (m).
      balls_per_track: number of balls in each loop.
      chassis_height: top masses above the axles (m).
      body_radius: radius (m) of the body's hull balls, one on each top
        mass, so that the channel's borders and the obstacles meet the body
        between the tracks and not only the wheels and track balls. Default
        0.15 = ``track / 2 - groove / 2 - wheel_radius``: the room between the
        inner wheel discs' balls; its balls' bottoms sit ``chassis_height -
        0.15`` = 0.10 m above the axles, 0.32 m above flat ground. ``0``: none.
      wheel_mass, ball_mass, chassis_mass: kg.
      stiffness, damping: rigid links (N/m, N*s/m).
      belt_stiffness, belt_damping: links between consecutive track balls.
      tension: the loop's rest length is this fraction of its path (<1 tensions it).
      contact_stiffness, contact_damping: wheel-on-track non-penetration.
    """

    length: float = 0.9
    track: float = 0.7
    wheel_radius: float = 0.15
    groove: float = 0.1
    ball_radius: float = 0.04
    balls_per_track: int = 26
    chassis_height: float = 0.25
    body_radius: float = 0.15
    wheel_mass: float = 10.0
    ball_mass: float = 0.5
    chassis_mass: float = 15.0
    stiffness: float = 5.0e4
    damping: float = 30.0
    belt_stiffness: float = 2.0e4
    belt_damping: float = 40.0
    tension: float = 0.995
    contact_stiffness: float = 6.0e3
    contact_damping: float = 40.0


def tracked(
    builder, spec: TrackedSpec = TrackedSpec(), *, start=(0.0, 0.0, 0.0), heading=0.0, name="tracked"
) -> Vehicle:
    """Add a tracked vehicle (3-D); ``start`` is the ground point under its centre."""
    if builder.dim != 3:
        raise ValueError(f"the tracked vehicle is 3-D: build it in 3-D, not {builder.dim}-D")
    start = tuple(start) + (0.0,) * (3 - len(start))
    first = builder.n_masses
    rb, rw = spec.ball_radius, spec.wheel_radius
    g = spec.groove / 2
    if not g < rw + rb:
        raise ValueError(
            f"groove = {spec.groove:g} m: a track ball rests on both discs of a wheel only while groove < "
            f"2 (wheel_radius + ball_radius) = {2 * (rw + rb):g} m"
        )
    # the ball rests in the groove: its centre is rho from the axle, with
    # rho^2 + g^2 = (rw + rb)^2
    rho = np.sqrt((rw + rb) ** 2 - g**2)
    axle_z = rb + rho  # the lowest balls touch the ground
    half = spec.length / 2
    rigid, belt, press = [], [], []
    wheels_all, track_balls, axle_pairs = [], [], []
    discs = {}
    for side, y in (("left", spec.track / 2), ("right", -spec.track / 2)):
        for end, x in (("front", half), ("middle", 0.0), ("rear", -half)):
            inner, outer = builder.add_masses(
                _place([[x, y - np.sign(y) * g, axle_z], [x, y + np.sign(y) * g, axle_z]], start, heading, 3),
                mass=spec.wheel_mass / 2,
                radius=rw,
            )
            discs[(side, end)] = (inner, outer)
            wheels_all += [inner, outer]
        # the loop: a stadium of straight runs and half circles of radius rho
        straight = spec.length
        perimeter = 2 * straight + 2 * np.pi * rho
        s = np.arange(spec.balls_per_track) * perimeter / spec.balls_per_track
        pts = []
        for si in s:
            if si < straight:  # bottom run, front to rear
                pts.append([half - si, y, axle_z - rho])
            elif si < straight + np.pi * rho:  # rear half circle, bottom to top
                a = (si - straight) / rho
                pts.append([-half - rho * np.sin(a), y, axle_z - rho * np.cos(a)])
            elif si < 2 * straight + np.pi * rho:  # top run, rear to front
                pts.append([-half + (si - straight - np.pi * rho), y, axle_z + rho])
            else:  # front half circle, top to bottom
                a = (si - 2 * straight - np.pi * rho) / rho
                pts.append([half + rho * np.sin(a), y, axle_z + rho * np.cos(a)])
        balls = builder.add_masses(_place(pts, start, heading, 3), mass=spec.ball_mass, radius=rb)
        track_balls.append(balls)
        n = len(balls)
        belt += [(balls[i], balls[(i + 1) % n]) for i in range(n)]
        for end in ("front", "middle", "rear"):
            for disc in discs[(side, end)]:
                press += [(disc, b) for b in balls]
        inner_front, inner_rear = discs[(side, "front")][0], discs[(side, "rear")][0]
        axle_pairs.append((inner_front, inner_rear))
    tops = builder.add_masses(
        _place(
            [[half, 0.0, axle_z + spec.chassis_height], [-half, 0.0, axle_z + spec.chassis_height]], start, heading, 3
        ),
        mass=spec.chassis_mass / 2,
        radius=spec.body_radius,
    )
    chassis = list(wheels_all) + list(tops)
    rigid = [tuple(p) for p in _all_pairs(chassis)]
    builder.add_links(f"{name}_rigid", "spring_damper", np.array(rigid), stiffness=spec.stiffness, damping=spec.damping)
    spacing = np.linalg.norm(np.diff(builder.positions()[np.array(belt)], axis=1)[:, 0], axis=1)
    builder.add_links(
        f"{name}_belt",
        "spring_damper",
        np.array(belt),
        stiffness=spec.belt_stiffness,
        damping=spec.belt_damping,
        rest_length=spec.tension * spacing,
    )
    builder.add_links(
        f"{name}_press",
        "buttress",
        np.array(press),
        stiffness=spec.contact_stiffness,
        damping=spec.contact_damping,
    )
    contact = np.concatenate(track_balls)
    masses = np.arange(first, builder.n_masses)
    builder.label(name, masses)
    names = {int(t): f"{end} chassis top" for t, end in zip(tops, ("front", "rear"))}
    for (side, end), (inner, outer) in discs.items():
        names.update({int(inner): f"{side} {end} wheel, inner disc", int(outer): f"{side} {end} wheel, outer disc"})
    for side, balls in zip(("left", "right"), track_balls):
        names.update({int(b): f"{side} track ball {i + 1}" for i, b in enumerate(balls)})
    total = 6 * spec.wheel_mass + 2 * spec.balls_per_track * spec.ball_mass + spec.chassis_mass
    lf, lr = discs[("left", "front")][0], discs[("left", "rear")][0]
    rf, rr = discs[("right", "front")][0], discs[("right", "rear")][0]
    return Vehicle(
        kind="tracked",
        masses=masses,
        wheels=contact,
        wheel_radius=np.full(contact.size, rb),
        axles=None,
        contact_law="contact",
        pull=np.array(chassis),
        reference=np.array(tops),
        frame=(np.array([lr, rr]), np.array([lf, rf]), np.array([rf, rr]), np.array([lf, lr])),
        total_mass=float(total),
        dim=3,
        parts=_parts(masses, names),
    )


# -- rim wheel ---------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class RimWheelSpec:
    """A wheel made of a ring of balls on spokes around a hub.

    Attributes:
      radius: outer (contact) radius (m).
      n_rim: balls on the rim.
      ball_radius: rim balls (m); their centres are at ``radius - ball_radius``.
      rim_mass, hub_mass: kg in total on the rim, and at the hub.
      stiffness, damping: spokes and rim links (N/m, N*s/m).
    """

    radius: float = 0.17
    n_rim: int = 32
    ball_radius: float = 0.02
    rim_mass: float = 4.0
    hub_mass: float = 1.0
    stiffness: float = 2.0e5
    damping: float = 20.0

    @property
    def rolling_radius(self) -> float:
        """Radius at which the wheel rolls without slipping (m): its rim balls' centres.

        The rim balls are punctual masses, which carry no spin, so friction
        holds their centres still on the ground: the wheel rolls about them.
        """
        return self.radius - self.ball_radius

    @property
    def moment_of_inertia(self) -> float:
        """Polar moment of inertia about the hub (kg*m^2): the rim balls' ``m rho^2``."""
        return self.rim_mass * (self.radius - self.ball_radius) ** 2

    @property
    def total_mass(self) -> float:
        return self.rim_mass + self.hub_mass


def rim_wheel(builder, spec: RimWheelSpec = RimWheelSpec(), *, center=None, name="rim_wheel") -> Vehicle:
    """Add a rim wheel whose plane is (x, z) in 3-D, (x, y) in 2-D; ``center`` is the hub."""
    dim = builder.dim
    center = np.zeros(dim) if center is None else np.asarray(center, np.float64)
    first = builder.n_masses
    rho = spec.radius - spec.ball_radius
    angles = 2 * np.pi * np.arange(spec.n_rim) / spec.n_rim
    ring = np.zeros((spec.n_rim, dim))
    ring[:, 0] = rho * np.cos(angles)
    ring[:, dim - 1] = rho * np.sin(angles)
    hub = builder.add_masses(center, mass=spec.hub_mass)[0]
    rim = builder.add_masses(center + ring, mass=spec.rim_mass / spec.n_rim, radius=spec.ball_radius)
    n = spec.n_rim
    spokes = [(hub, b) for b in rim]
    rim_links = [(rim[i], rim[(i + 1) % n]) for i in range(n)] + [(rim[i], rim[(i + 2) % n]) for i in range(n)]
    builder.add_links(
        f"{name}_spokes", "spring_damper", np.array(spokes), stiffness=spec.stiffness, damping=spec.damping
    )
    builder.add_links(
        f"{name}_rim", "spring_damper", np.array(rim_links), stiffness=spec.stiffness, damping=spec.damping
    )
    masses = np.arange(first, builder.n_masses)
    builder.label(name, masses)
    quarter = n // 4
    return Vehicle(
        kind="rim_wheel",
        masses=masses,
        wheels=np.asarray(rim),
        wheel_radius=np.full(n, spec.ball_radius),
        axles=None,
        contact_law="contact",
        pull=np.array([hub]),
        reference=np.array([hub]),
        frame=(np.array([rim[2 * quarter]]), np.array([rim[0]]), np.array([hub]), np.array([hub])),
        total_mass=float(spec.total_mass),
        dim=dim,
        parts=_parts(masses, {int(hub): "hub", **{int(b): f"rim ball {i + 1}" for i, b in enumerate(rim)}}),
    )


KINDS = {"train": train, "rover6": rover6, "rigid6": rigid6, "tracked": tracked}


def build(kind: str, builder, spec=None, **kwargs) -> Vehicle:
    """Build a vehicle by name; ``spec`` a spec dataclass or a dict of its fields."""
    if kind not in KINDS:
        raise ValueError(f"unknown vehicle kind {kind!r}; kinds: {sorted(KINDS)}")
    spec_type = {"train": TrainSpec, "rover6": Rover6Spec, "rigid6": Rover6Spec, "tracked": TrackedSpec}[kind]
    if spec is None:
        spec = spec_type()
    elif isinstance(spec, dict):
        names = {f.name for f in dataclasses.fields(spec_type)}
        unknown = sorted(set(spec) - names)
        if unknown:
            raise ValueError(f"unknown {kind} parameters {unknown}; parameters: {sorted(names)}")
        spec = spec_type(**spec)
    return KINDS[kind](builder, spec, **kwargs)


# -- measurements -------------------------------------------------------------


def reference_point(positions, vehicle: Vehicle):
    """Reference point ``(*batch, dim)`` from positions ``(*batch, n_masses, dim)`` (m)."""
    return jnp.mean(jnp.take(positions, vehicle.reference, axis=-2), axis=-2)


def _mean(positions, idx):
    return jnp.mean(jnp.take(positions, np.asarray(idx), axis=-2), axis=-2)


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
