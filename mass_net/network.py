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

Kernel layout: inside the integrator, positions are stored component-first
``(dim, n_masses, *batch)`` so that the laws of :mod:`mass_net.laws` see
``(dim, n_links, *batch)`` blocks and the batch axis stays innermost.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping

import jax
import jax.numpy as jnp
import numpy as np

from mass_net import laws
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


@dataclasses.dataclass(frozen=True)
class LawSpec:
    """How a law of :mod:`mass_net.laws` is lifted to a group of links.

    Attributes:
      name: registry key.
      n_ends: masses per link (2, or 4 for the rolling wheel: ground, wheel and
        the two axle masses).
      params: per-link parameter names, with their defaults (``None``: required;
        the special defaults ``"rest"`` and ``"radii"`` are filled from the
        initial positions and from the radii of the two ends).
      options: static options and their defaults (changing one recompiles).
      force: ``force(d, dv, extra, p, options) -> force on end 0``.
      stiffness: ``stiffness(p, options) -> (k_eff, z)`` per link, the
        linearised stiffness (N/m) and damping (N*s/m) seen by the stability
        check.
    """

    name: str
    n_ends: int
    params: Mapping[str, object]
    options: Mapping[str, object]
    force: Callable
    stiffness: Callable


def _contact_distance(p):
    return p["distance"] + p["safety_distance"]


def _contact_stiffness(p, o):
    k = p["stiffness"]
    exponent = o["exponent"]
    if exponent != 1:
        # Tangent stiffness p k delta^(p-1) at the reference penetration.
        k = exponent * k * o["reference_penetration"] ** (exponent - 1)
    return k, p["damping"]


_CONTACT_PARAMS = {"stiffness": None, "damping": 0.0, "distance": "radii", "safety_distance": 0.0}
_CONTACT_OPTIONS = {
    "exponent": 1,
    "smooth": False,
    "smoothing": 1e-3,
    "reference_penetration": 1e-2,
}


def _buttress_force(d, dv, extra, p, o):
    del extra
    return laws.buttress(
        d,
        dv,
        stiffness=p["stiffness"],
        damping=p["damping"],
        distance=_contact_distance(p),
        exponent=o["exponent"],
        smooth=o["smooth"],
        smoothing=o["smoothing"],
    )


def _contact_force(d, dv, extra, p, o):
    del extra
    return laws.contact(
        d,
        dv,
        stiffness=p["stiffness"],
        damping=p["damping"],
        distance=_contact_distance(p),
        friction_coefficient=p["friction"],
        slip_velocity=p["slip_velocity"],
        exponent=o["exponent"],
        smooth=o["smooth"],
        smoothing=o["smoothing"],
    )


def _rolling_force(d, dv, extra, p, o):
    axle_a, axle_b = extra
    return laws.rolling(
        d,
        dv,
        axle_b - axle_a,
        stiffness=p["stiffness"],
        damping=p["damping"],
        distance=_contact_distance(p),
        lateral_friction=p["lateral_friction"],
        rolling_resistance=p["rolling_resistance"],
        slip_velocity=p["slip_velocity"],
        exponent=o["exponent"],
        smooth=o["smooth"],
        smoothing=o["smoothing"],
    )


def _planar_wheel_force(d, dv, extra, p, o):
    del d
    axle_a, axle_b = extra
    return laws.planar_wheel(
        dv,
        axle_b - axle_a,
        normal_force=p["normal_force"],
        lateral_friction=p["lateral_friction"],
        rolling_resistance=p["rolling_resistance"],
        slip_velocity=p["slip_velocity"],
        smooth=o["smooth"],
    )


def _coulomb_core_damping(p):
    """Viscous coefficient of the regularised Coulomb core, ``mu F_n / v_eps`` (N*s/m)."""
    mu = jnp.maximum(p["lateral_friction"], p["rolling_resistance"])
    return mu * p["normal_force"] / p["slip_velocity"]


def _attraction_force(d, dv, extra, p, o):
    del extra
    return laws.attraction(
        d,
        dv,
        stiffness=p["stiffness"],
        max_force=p["max_force"],
        damping=p["damping"],
        smooth=o["smooth"],
    )


def _no_damping(p):
    return jnp.zeros_like(p["stiffness"])


LAWS: dict[str, LawSpec] = {
    spec.name: spec
    for spec in [
        LawSpec(
            "spring",
            2,
            {"stiffness": None, "rest_length": "rest"},
            {},
            lambda d, dv, e, p, o: laws.spring(d, dv, stiffness=p["stiffness"], rest_length=p["rest_length"]),
            lambda p, o: (p["stiffness"], _no_damping(p)),
        ),
        LawSpec(
            "damper",
            2,
            {"damping": None},
            {},
            lambda d, dv, e, p, o: laws.damper(d, dv, damping=p["damping"]),
            lambda p, o: (jnp.zeros_like(p["damping"]), p["damping"]),
        ),
        LawSpec(
            "spring_damper",
            2,
            {"stiffness": None, "damping": 0.0, "rest_length": "rest"},
            {},
            lambda d, dv, e, p, o: laws.spring_damper(
                d,
                dv,
                stiffness=p["stiffness"],
                damping=p["damping"],
                rest_length=p["rest_length"],
            ),
            lambda p, o: (p["stiffness"], p["damping"]),
        ),
        LawSpec("buttress", 2, _CONTACT_PARAMS, _CONTACT_OPTIONS, _buttress_force, _contact_stiffness),
        LawSpec(
            "contact",
            2,
            {**_CONTACT_PARAMS, "friction": 0.5, "slip_velocity": 1e-3},
            _CONTACT_OPTIONS,
            _contact_force,
            _contact_stiffness,
        ),
        LawSpec(
            "rolling",
            4,
            {
                **_CONTACT_PARAMS,
                "lateral_friction": 0.8,
                "rolling_resistance": 0.02,
                "slip_velocity": 1e-3,
            },
            _CONTACT_OPTIONS,
            _rolling_force,
            _contact_stiffness,
        ),
        LawSpec(
            "planar_wheel",
            4,
            {
                "normal_force": None,
                "lateral_friction": 0.8,
                "rolling_resistance": 0.02,
                "slip_velocity": 0.05,
            },
            {"smooth": False},
            _planar_wheel_force,
            lambda p, o: (jnp.zeros_like(p["normal_force"]), _coulomb_core_damping(p)),
        ),
        LawSpec(
            "attraction",
            2,
            {"stiffness": None, "max_force": None, "damping": 0.0},
            {"smooth": False},
            _attraction_force,
            lambda p, o: (p["stiffness"], p["damping"]),
        ),
    ]
}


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


def _inverse_table(idx, n_rows):
    """``(n_rows, width)``: for each row, the positions of ``idx`` that point at it.

    Padding entries point at ``len(idx)``, a zero column appended by the user.
    """
    idx = np.asarray(idx, np.int64)
    degree = np.bincount(idx, minlength=n_rows)
    width = max(int(degree.max()) if idx.size else 0, 1)
    table = np.full((n_rows, width), idx.size, np.int32)
    order = np.argsort(idx, kind="stable")
    starts = np.concatenate([[0], np.cumsum(degree)[:-1]])
    table[idx[order], np.arange(idx.size) - starts[idx[order]]] = order
    return table


def _take(x, idx):
    return jnp.take(x, idx, axis=1, mode="clip")


def _sum_rows(columns, table):
    """``out[:, m] = sum_k columns[:, table[m, k]]`` with a zero column appended."""
    padded = jnp.concatenate([columns, jnp.zeros_like(columns[:, :1])], axis=1)
    # one gather per slot, summed: a reduction over a middle axis is slower on XLA CPU
    total = _take(padded, table[:, 0])
    for k in range(1, table.shape[1]):
        total = total + _take(padded, table[:, k])
    return total


def _linear_op(forward, transpose):
    """A linear map whose VJP is the given transpose (custom_vjp)."""

    @jax.custom_vjp
    def op(a):
        return forward(a)

    op.defvjp(lambda a: (forward(a), None), lambda _, cotangent: (transpose(cotangent),))
    return op


def row_gather(idx, n_rows):
    """``x -> x[:, idx]`` along axis 1, whose gradient is a gather too.

    The transpose of a gather is a scatter-add, XLA CPU's slow path (measured
    10x the forward step at batch 256); here the backward pass sums through
    the precomputed inverse table instead.
    """
    idx = np.asarray(idx, np.int32)
    table = _inverse_table(idx, n_rows)
    return _linear_op(lambda x: _take(x, idx), lambda ct: _sum_rows(ct, table))


def row_scatter(idx, n_rows):
    """``f -> F`` with ``F[:, m] = sum of f[:, k] over idx[k] == m`` (axis 1), gathers both ways.

    ``f``: ``(dim, len(idx), *batch)``; ``F``: ``(dim, n_rows, *batch)``. The
    forward pass sums through the inverse table, the backward pass is a gather.
    """
    idx = np.asarray(idx, np.int32)
    table = _inverse_table(idx, n_rows)
    return _linear_op(lambda f: _sum_rows(f, table), lambda ct: _take(ct, idx))


def accumulator(ends0, ends1, n_masses, *, method="scatter"):
    """``forces -> F``: per-link forces summed onto masses, ``+f`` at end 0, ``-f`` at end 1.

    ``forces``: ``(dim, n_links, *batch)``; ``F``: ``(dim, n_masses, *batch)``.
    ``method`` picks the forward pass (``"scatter"``: ``.at[].add``;
    ``"gather"``: a signed incidence table), by benchmark; the backward pass
    is two gathers either way.
    """
    if method not in ("scatter", "gather"):
        raise ValueError(f"unknown accumulation method {method!r}; use 'scatter' or 'gather'")
    ends0 = np.asarray(ends0, np.int32)
    ends1 = np.asarray(ends1, np.int32)
    table = _inverse_table(np.concatenate([ends0, ends1]), n_masses)

    def forward(forces):
        if method == "scatter":
            shape = (forces.shape[0], n_masses) + forces.shape[2:]
            total = jnp.zeros(shape, forces.dtype)
            return total.at[:, ends0].add(forces).at[:, ends1].add(-forces)
        return _sum_rows(jnp.concatenate([forces, -forces], axis=1), table)

    return _linear_op(forward, lambda ct: _take(ct, ends0) - _take(ct, ends1))


class LinkKernel:
    """The link forces of a topology, lifted to the kernel layout.

    One gather per link end, one law per group, one accumulation onto the
    masses, built once per topology (the index arrays are compile-time
    constants).
    """

    def __init__(self, topology: Topology, *, method="scatter"):
        self.topology = topology
        n = topology.n_masses
        self._gathers = [[row_gather(g.ends[:, k], n) for k in range(g.spec.n_ends)] for g in topology.groups]
        ends0 = np.concatenate([g.ends[:, 0] for g in topology.groups] or [np.zeros(0, np.int32)])
        ends1 = np.concatenate([g.ends[:, 1] for g in topology.groups] or [np.zeros(0, np.int32)])
        self._accumulate = accumulator(ends0, ends1, n, method=method) if topology.n_links else None

    def link_forces(self, params_links, x, v):
        """Force on end 0 of every link, ``(dim, n_links, *batch)``, groups in topology order.

        Args:
          params_links: ``Params.links`` with leaves broadcastable to ``(n_links, *batch)``.
          x, v: ``(dim, n_masses, *batch)`` positions (m) and velocities (m/s).
        """
        out = []
        for g, gathers in zip(self.topology.groups, self._gathers):
            ends = [take(x) for take in gathers]
            dv = gathers[1](v) - gathers[0](v)
            out.append(g.spec.force(ends[1] - ends[0], dv, ends[2:], params_links[g.name], g.option_dict()))
        return jnp.concatenate(out, axis=1)

    def __call__(self, params_links, x, v):
        """Sum of the link forces on every mass, ``(dim, n_masses, *batch)`` (N)."""
        if self._accumulate is None:
            return jnp.zeros_like(x)
        return self._accumulate(self.link_forces(params_links, x, v))
