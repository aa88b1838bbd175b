"""The state of a network in time, in its two layouts, and the faults a rollout reports.

* public layout, ``(n_masses, dim)`` with leading batch axes: :class:`State`
  (positions and the last step's displacement) and :class:`Trajectory`;
* kernel layout, ``(dim, n_masses, *batch)`` with the batch axes innermost
  (what the integrator's step and the force hooks see, the layout measured
  fastest on a CPU): :class:`KernelState`, :func:`to_kernel`,
  :func:`from_kernel`, :func:`kernel_params`;
* run-time faults, bits of the per-rollout ``flags``: :data:`FLAG_CONTACT_OVERFLOW`,
  :data:`FLAG_OFF_TERRAIN` (:func:`describe_flags`).
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from mass_net.pytree import pytree_dataclass

__all__ = [
    "FLAG_CONTACT_OVERFLOW",
    "FLAG_OFF_TERRAIN",
    "KernelState",
    "State",
    "Trajectory",
    "describe_flags",
    "from_kernel",
    "kernel_params",
    "to_kernel",
]


FLAG_CONTACT_OVERFLOW = 1
"""A contact mass needed more candidates than the contact grid holds."""
FLAG_OFF_TERRAIN = 2
"""A contact mass left the terrain's grid (it then feels no ground)."""


def describe_flags(flags: int) -> list[str]:
    """Names of the bits set in ``flags``."""
    names = {FLAG_CONTACT_OVERFLOW: "contact_overflow", FLAG_OFF_TERRAIN: "off_terrain"}
    return [name for bit, name in names.items() if int(flags) & bit]


@pytree_dataclass
class State:
    """The two-step state of one world (or a batch, with a leading axis).

    Attributes:
      position: ``(n_masses, dim)`` x_n (m).
      displacement: ``(n_masses, dim)`` d_n = x_n - x_(n-1) (m), the last step's motion.
      step: int32, steps taken.
      first_bad_step: int32, first step whose positions were not finite or
        beyond the position limit, ``-1`` while none.
      flags: int32 bit set of run-time faults raised by force hooks since the
        start (:data:`FLAG_CONTACT_OVERFLOW`, :data:`FLAG_OFF_TERRAIN`).
      extra: the stateful force hooks' state (:attr:`KernelState.extra`: a
        driven wheel's spin, a plastic soil's sinkage and shear), each leaf with
        the batch axes first; ``{}`` at the start (the hooks' own start is then
        taken) and when no hook keeps state. A rollout continued from a
        returned state continues its hooks' state too.
    """

    position: jnp.ndarray
    displacement: jnp.ndarray
    step: jnp.ndarray
    first_bad_step: jnp.ndarray
    flags: jnp.ndarray
    extra: dict = dataclasses.field(default_factory=dict)

    @property
    def previous_position(self):
        """x_(n-1) = x_n - d_n (m), rounded to the positions' precision."""
        return self.position - self.displacement

    @property
    def diverged(self):
        """bool (per rollout): a NaN, an Inf or an overflow appeared."""
        return self.first_bad_step >= 0


@pytree_dataclass
class KernelState:
    """The two-step state in the kernel layout, what :meth:`Verlet.kernel_step` carries.

    Attributes:
      position: ``(dim, n_masses, *batch)`` x_n (m), the batch axes innermost.
      displacement: ``(dim, n_masses, *batch)`` d_n = x_n - x_(n-1) (m).
      step: ``(*batch)`` int32, steps taken.
      first_bad_step: ``(*batch)`` int32, as in :class:`State`.
      flags: ``(*batch)`` int32 bit set, as in :class:`State`.
      extra: the state of the stateful force hooks, ``{key: array (..., *batch)}``
        with the batch axes innermost (a driven wheel's spin ``"spin"``,
        see :mod:`mass_net.drive`), but for the keys a hook names in its
        ``BATCH_FIRST`` (a plastic soil's ``"sinkage"``, ``(*batch, ...)``);
        ``{}`` when no hook keeps state. A hook
        with ``stateful = True`` gives its start (``init_state(x)``) and
        updates it every step (see :class:`~mass_net.integrate.Hooks`).
    """

    position: jnp.ndarray
    displacement: jnp.ndarray
    step: jnp.ndarray
    first_bad_step: jnp.ndarray
    flags: jnp.ndarray
    extra: dict = dataclasses.field(default_factory=dict)

    @classmethod
    def at_rest(cls, x, extra=None) -> KernelState:
        """At rest at kernel positions ``x`` ``(dim, n, *batch)`` (m), the hooks' state ``extra`` (``{}``)."""
        batch = x.shape[2:]
        return cls(
            x,
            jnp.zeros_like(x),
            jnp.zeros(batch, jnp.int32),
            -jnp.ones(batch, jnp.int32),
            jnp.zeros(batch, jnp.int32),
            dict(extra or {}),
        )

    @classmethod
    def from_state(cls, state: State, extra=None, batch_first=()) -> KernelState:
        """A :class:`State` (public layout) in the kernel layout.

        The hooks' state is the state's own (:attr:`State.extra`, its batch
        axes moved innermost but for the keys in ``batch_first``) when it
        carries one, else ``extra`` (kernel layout; ``{}`` when ``None``).
        """
        nb = state.position.ndim - 2
        if state.extra:
            extra = {k: v if k in batch_first else _batch_last(v, nb) for k, v in state.extra.items()}
        return cls(
            to_kernel(state.position),
            to_kernel(state.displacement),
            state.step,
            state.first_bad_step,
            state.flags,
            dict(extra or {}),
        )

    def to_state(self, batch_first=()) -> State:
        """This state in the public layout, the hooks' state included (:attr:`State.extra`; the leaves of the
        keys in ``batch_first`` hold the batch axes first already)."""
        nb = self.position.ndim - 2
        return State(
            from_kernel(self.position),
            from_kernel(self.displacement),
            self.step,
            self.first_bad_step,
            self.flags,
            {k: v if k in batch_first else _batch_first(v, nb) for k, v in self.extra.items()},
        )

    @property
    def diverged(self):
        """bool (per rollout): a NaN, an Inf or an overflow appeared."""
        return self.first_bad_step >= 0


@pytree_dataclass
class Trajectory:
    """Positions recorded every ``every`` steps.

    Attributes:
      position: ``(n_records, n_masses, dim)`` m (batch axis first when batched).
      velocity: same shape, backward-difference velocity (m/s).
      step: ``(n_records,)`` the step index of each record.
    """

    position: jnp.ndarray
    velocity: jnp.ndarray
    step: jnp.ndarray


def _batch_last(leaf, nb):
    """A hook state's leaf from the public layout (``nb`` batch axes first) to the kernel's (batch axes last)."""
    return jnp.moveaxis(leaf, tuple(range(nb)), tuple(range(leaf.ndim - nb, leaf.ndim))) if nb else leaf


def _batch_first(leaf, nb):
    """A hook state's leaf from the kernel layout (``nb`` batch axes last) to the public one (batch axes first)."""
    return jnp.moveaxis(leaf, tuple(range(leaf.ndim - nb, leaf.ndim)), tuple(range(nb))) if nb else leaf


def to_kernel(x):
    """``(*batch, n, dim)`` -> ``(dim, n, *batch)``: public positions to the kernel layout."""
    nb = x.ndim - 2
    return jnp.transpose(x, (nb + 1, nb) + tuple(range(nb)))


def from_kernel(x):
    """``(dim, n, *batch)`` -> ``(*batch, n, dim)``: kernel positions to the public layout."""
    nb = x.ndim - 2
    return jnp.transpose(x, tuple(range(2, 2 + nb)) + (1, 0))


def _kernel_leaf(leaf, batched, nb):
    """Move a leading batch axis last, or append singleton batch axes."""
    leaf = jnp.asarray(leaf)
    if batched:
        return jnp.moveaxis(leaf, 0, -1)
    return leaf.reshape(leaf.shape + (1,) * nb)


def kernel_params(params, axis=None, nb=0):
    """:class:`~mass_net.network.Params` in the kernel layout, for ``nb`` batch axes.

    ``axis``: ``None`` (shared by every rollout: singleton batch axes are
    appended to each leaf), ``0`` (every leaf has a leading batch axis, moved
    last) or a pytree of those per leaf, as ``jax.vmap``'s ``in_axes``.
    """
    if axis is None or isinstance(axis, int):
        return jax.tree_util.tree_map(lambda leaf: _kernel_leaf(leaf, axis == 0 and nb > 0, nb), params)
    return jax.tree_util.tree_map(
        lambda leaf, a: _kernel_leaf(leaf, a == 0 and nb > 0, nb),
        params,
        axis,
        is_leaf=lambda t: t is None,
    )
