"""The physical model Phi(W): a network of punctual masses and interaction links.

A network is split in two, so that one compiled program serves every rollout
of a world:

* :class:`Topology` is the static structure: number of masses, dimension, the
  fixed (SOL) flags, and the link groups (law, static options, end indices).
  It is host-side (numpy) and is closed over by the integrator, so changing it
  recompiles.
* :class:`Params` is what may vary per rollout and be differentiated: masses,
  radii of the interaction areas and the per-link law parameters.

Build both with :class:`NetworkBuilder`, never by hand-writing arrays.

The laws a link group may obey are the table :data:`~mass_net.law_table.LAWS`;
the link forces in the integrator's kernel layout (``(dim, n_masses,
*batch)``) are :class:`~mass_net.link_kernel.LinkKernel`. Both are re-exported
here (``network.LAWS``, ``network.row_scatter``...), where callers have always
found them.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from mass_net.law_table import LAWS, LawSpec
from mass_net.link_kernel import LinkKernel, accumulator, row_gather, row_scatter
from mass_net.pytree import pytree_dataclass

__all__ = [
    "LAWS",
    "LawSpec",
    "LinkGroup",
    "LinkKernel",
    "Network",
    "NetworkBuilder",
    "Params",
    "Topology",
    "accumulator",
    "row_gather",
    "row_scatter",
]


@dataclasses.dataclass(frozen=True, eq=False)
class LinkGroup:
    """Static description of a group of links obeying one law.

    Attributes:
      name: unique group name (key of ``Params.links``).
      law: key of :data:`LAWS`.
      ends: ``(n_links, n_ends)`` int array of mass indices; end 0 receives the
        law's force, end 1 its opposite (further ends only shape the law).
      options: static law options (tuple of ``(key, value)`` pairs).
    """

    name: str
    law: str
    ends: np.ndarray
    options: tuple

    @property
    def spec(self) -> LawSpec:
        return LAWS[self.law]

    @property
    def n_links(self) -> int:
        return int(self.ends.shape[0])

    def option_dict(self) -> dict:
        return dict(self.options)


@dataclasses.dataclass(frozen=True, eq=False)
class Topology:
    """Static structure of a network. Changing it recompiles.

    Attributes:
      dim: 2 or 3.
      n_masses: number of punctual masses.
      fixed: ``(n_masses,)`` bool, SOL points whose position never moves.
      groups: the link groups, in force-evaluation order.
    """

    dim: int
    n_masses: int
    fixed: np.ndarray
    groups: tuple[LinkGroup, ...]

    @property
    def n_links(self) -> int:
        return sum(g.n_links for g in self.groups)

    def group(self, name: str) -> LinkGroup:
        for g in self.groups:
            if g.name == name:
                return g
        raise KeyError(f"no link group named {name!r}; groups: {[g.name for g in self.groups]}")


@pytree_dataclass
class Params:
    """What may vary per rollout, and be differentiated.

    Attributes:
      mass: ``(n_masses,)`` kg (ignored for fixed masses).
      radius: ``(n_masses,)`` m, radius of each ball's interaction area.
      links: ``{group name: {parameter: (n_links,)}}`` in SI units.
    """

    mass: jnp.ndarray
    radius: jnp.ndarray
    links: dict


@dataclasses.dataclass(frozen=True, eq=False)
class Network:
    """A built network: its static topology, its parameters, its initial positions.

    Attributes:
      topology: :class:`Topology`.
      params: :class:`Params`.
      positions: ``(n_masses, dim)`` m, the positions it was built at.
      labels: ``{name: index array}`` of named mass sets (wheels, chassis...).
    """

    topology: Topology
    params: Params
    positions: jnp.ndarray
    labels: dict

    @property
    def dim(self) -> int:
        return self.topology.dim

    @property
    def n_masses(self) -> int:
        return self.topology.n_masses

    @property
    def n_links(self) -> int:
        return self.topology.n_links


class NetworkBuilder:
    """Assembles a network from masses and link groups.

    Example::

        b = NetworkBuilder(dim=3)
        body = b.add_masses(positions, mass=10.0, radius=0.1)
        b.add_links("frame", "spring_damper", pairs, stiffness=1e5, damping=50.0)
        net = b.build()

    Every shape and value is checked here, with the offending value in the
    message; nothing is checked while running.
    """

    def __init__(self, dim: int, *, dtype=jnp.float32):
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3, got {dim!r}")
        self.dim = dim
        self.dtype = jnp.dtype(dtype)
        self._positions: list[np.ndarray] = []
        self._mass: list[np.ndarray] = []
        self._radius: list[np.ndarray] = []
        self._fixed: list[np.ndarray] = []
        self._groups: list[tuple[str, str, np.ndarray, dict, dict]] = []
        self._labels: dict[str, np.ndarray] = {}
        self._count = 0

    @property
    def n_masses(self) -> int:
        return self._count

    def positions(self) -> np.ndarray:
        """``(n_masses, dim)`` positions added so far."""
        if not self._positions:
            return np.zeros((0, self.dim))
        return np.concatenate(self._positions)

    def radii(self) -> np.ndarray:
        """``(n_masses,)`` radii (m) of the masses added so far."""
        if not self._radius:
            return np.zeros(0)
        return np.concatenate(self._radius)

    def add_masses(self, positions, *, mass=1.0, radius=0.0, fixed=False, label=None) -> np.ndarray:
        """Add punctual masses; returns their indices.

        Args:
          positions: ``(k, dim)`` m.
          mass: scalar or ``(k,)`` kg, positive unless fixed.
          radius: scalar or ``(k,)`` m, non-negative.
          fixed: scalar or ``(k,)`` bool, SOL points.
          label: optional name under which the indices are kept in ``labels``.
        """
        x = np.asarray(positions, dtype=np.float64)
        if x.ndim == 1:
            x = x[None]
        if x.ndim != 2 or x.shape[1] != self.dim:
            raise ValueError(f"positions must have shape (k, {self.dim}), got {x.shape}")
        if not np.all(np.isfinite(x)):
            raise ValueError("positions must be finite")
        k = x.shape[0]
        m = np.broadcast_to(np.asarray(mass, np.float64), (k,)).copy()
        r = np.broadcast_to(np.asarray(radius, np.float64), (k,)).copy()
        f = np.broadcast_to(np.asarray(fixed, bool), (k,)).copy()
        bad = ~f & ~(m > 0)
        if np.any(bad):
            raise ValueError(f"mass must be positive for free masses, got {m[bad][:5]}")
        if np.any(~(r >= 0)):
            raise ValueError(f"radius must be non-negative, got {r[~(r >= 0)][:5]}")
        m = np.where(f & ~(m > 0), 1.0, m)
        idx = np.arange(self._count, self._count + k)
        self._positions.append(x)
        self._mass.append(m)
        self._radius.append(r)
        self._fixed.append(f)
        self._count += k
        if label is not None:
            self.label(label, idx)
        return idx

    def label(self, name: str, indices) -> None:
        """Name a set of masses (appends when the name exists)."""
        idx = np.asarray(indices, np.int64).ravel()
        if name in self._labels:
            idx = np.concatenate([self._labels[name], idx])
        self._labels[name] = idx

    def add_links(self, name: str, law: str, *ends, **params) -> None:
        """Add a group of links obeying ``law``.

        Args:
          name: unique group name.
          law: key of :data:`LAWS` (``spring``, ``damper``, ``spring_damper``,
            ``buttress``, ``contact``, ``rolling``, ``attraction``).
          *ends: one index array per end (``n_ends`` of them), or a single
            ``(n_links, n_ends)`` array.
          **params: per-link parameters (scalars or ``(n_links,)``) and static
            options of the law (see ``LAWS[law]``).
        """
        if law not in LAWS:
            raise ValueError(f"unknown law {law!r}; known laws: {sorted(LAWS)}")
        spec = LAWS[law]
        if any(g[0] == name for g in self._groups):
            raise ValueError(f"link group {name!r} exists already")
        if len(ends) == 1:
            table = np.asarray(ends[0], np.int64)
            if table.ndim == 1:
                table = table[None]
        else:
            table = np.stack([np.asarray(e, np.int64).ravel() for e in ends], axis=1)
        if table.ndim != 2 or table.shape[1] != spec.n_ends:
            raise ValueError(f"law {law!r} links {spec.n_ends} masses; ends of group {name!r} have shape {table.shape}")
        if table.size and (table.min() < 0 or table.max() >= self._count):
            raise ValueError(
                f"group {name!r}: mass index out of range [0, {self._count}): min {table.min()}, max {table.max()}"
            )
        same = table[:, 0] == table[:, 1]
        if np.any(same):
            raise ValueError(f"group {name!r}: link {int(np.argmax(same))} joins mass {table[same][0, 0]} to itself")
        unknown = set(params) - set(spec.params) - set(spec.options)
        if unknown:
            raise ValueError(
                f"group {name!r}: unknown parameters {sorted(unknown)} for law {law!r}; "
                f"parameters: {sorted(spec.params)}, options: {sorted(spec.options)}"
            )
        options = {k: params.get(k, v) for k, v in spec.options.items()}
        values = {k: params[k] for k in spec.params if k in params}
        missing = [k for k, v in spec.params.items() if v is None and k not in values]
        if missing:
            raise ValueError(f"group {name!r}: law {law!r} needs parameters {missing}")
        self._groups.append((name, law, table, values, options))

    def build(self) -> Network:
        """The :class:`Network`: topology, parameters (in ``dtype``) and positions."""
        if self._count == 0:
            raise ValueError("a network needs at least one mass")
        x = self.positions()
        radius = np.concatenate(self._radius)
        groups, link_params = [], {}
        for name, law, table, values, options in self._groups:
            spec = LAWS[law]
            n = table.shape[0]
            p = {}
            for key, default in spec.params.items():
                if key in values:
                    value = values[key]
                elif default == "rest":
                    value = np.linalg.norm(x[table[:, 1]] - x[table[:, 0]], axis=1)
                elif default == "radii":
                    value = radius[table[:, 0]] + radius[table[:, 1]]
                else:
                    value = default
                arr = np.asarray(value, np.float64)
                if arr.ndim > 1 or (arr.ndim == 1 and arr.shape[0] != n):
                    raise ValueError(
                        f"group {name!r}: parameter {key!r} must be a scalar or have shape ({n},), got {arr.shape}"
                    )
                arr = np.broadcast_to(arr, (n,))
                if not np.all(np.isfinite(arr)):
                    raise ValueError(f"group {name!r}: parameter {key!r} must be finite")
                nonnegative = ("stiffness", "damping", "max_force", "slip_velocity", "normal_force")
                if key in nonnegative and np.any(arr < 0):
                    raise ValueError(f"group {name!r}: parameter {key!r} must be non-negative, got {arr.min()}")
                p[key] = jnp.asarray(arr, self.dtype)
            if "slip_velocity" in p and np.any(np.asarray(p["slip_velocity"]) <= 0):
                raise ValueError(f"group {name!r}: slip_velocity must be positive")
            groups.append(LinkGroup(name, law, table.astype(np.int32), tuple(sorted(options.items()))))
            link_params[name] = p
        topology = Topology(self.dim, self._count, np.concatenate(self._fixed), tuple(groups))
        params = Params(
            mass=jnp.asarray(np.concatenate(self._mass), self.dtype),
            radius=jnp.asarray(radius, self.dtype),
            links=link_params,
        )
        return Network(topology, params, jnp.asarray(x, self.dtype), dict(self._labels))
