"""The one pytree-dataclass decorator of the project, public to every package.

Every state and parameter container (in ``mass_net``, ``haptics`` and
``planning``) is a frozen dataclass registered as a JAX pytree. Fields are
array data unless declared with :func:`static_field`; a static field is part
of the compiled program, so changing it recompiles.
"""

from __future__ import annotations

import dataclasses

import jax

__all__ = ["pytree_dataclass", "static_field"]


def static_field(**kwargs):
    """A dataclass field that is compile-time configuration (changing it recompiles)."""
    metadata = dict(kwargs.pop("metadata", {}) or {})
    metadata["static"] = True
    return dataclasses.field(metadata=metadata, **kwargs)


def pytree_dataclass(cls):
    """Make ``cls`` a frozen dataclass and a JAX pytree with a ``replace`` method."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    cls.replace = dataclasses.replace
    return jax.tree_util.register_dataclass(cls)
