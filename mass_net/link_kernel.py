"""The link forces of a topology in the kernel layout: gathers, laws, accumulation.

An interaction law is a pure function of one pair; lifting it to all links is
one gather per link end, one law per group (:data:`~mass_net.law_table.LAWS`)
and one sum onto the masses. The gathers and sums here are built once per
topology from its index arrays (compile-time constants), and their gradients
are gathers too: the transpose of a gather is a scatter-add, XLA CPU's slow
path.

Kernel layout: positions and forces are component-first, ``(dim, n_masses,
*batch)`` and ``(dim, n_links, *batch)``, so the batch axis stays innermost.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

if TYPE_CHECKING:  # for the annotation only: network re-exports this module's names
    from mass_net.network import Topology

__all__ = ["LinkKernel", "accumulator", "row_gather", "row_scatter"]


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
