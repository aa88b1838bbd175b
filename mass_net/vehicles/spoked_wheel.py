"""The rim wheel: a ring of balls on spokes around a hub, which rolls through contact friction (2-D or 3-D)."""

from __future__ import annotations

import dataclasses

import numpy as np

from mass_net.vehicles.vehicle import Vehicle, part_names

__all__ = ["RimWheelSpec", "rim_wheel"]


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
        parts=part_names(masses, {int(hub): "hub", **{int(b): f"rim ball {i + 1}" for i, b in enumerate(rim)}}),
    )
