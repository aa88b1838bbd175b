"""Helpers shared by the tests: the one pytree comparison, counting compiled programs."""

from __future__ import annotations

import contextlib

import jax
import numpy as np


def assert_trees_close(actual, expected, *, rtol=0.0, atol=0.0, err_msg=""):
    """Leaf-wise ``np.testing.assert_allclose`` over two pytrees of one structure."""
    a_leaves, a_def = jax.tree_util.tree_flatten(actual)
    e_leaves, e_def = jax.tree_util.tree_flatten(expected)
    assert a_def == e_def, f"tree structures differ: {a_def} vs {e_def}"
    paths = [jax.tree_util.keystr(p) for p, _ in jax.tree_util.tree_flatten_with_path(actual)[0]]
    for path, a, e in zip(paths, a_leaves, e_leaves):
        np.testing.assert_allclose(
            np.asarray(a), np.asarray(e), rtol=rtol, atol=atol, err_msg=f"{err_msg} at leaf {path}"
        )


#: JAX's monitoring event of one program compiled by XLA (a persistent-cache hit does not emit it).
BACKEND_COMPILE_EVENT = "/jax/core/compile/backend_compile_duration"


@contextlib.contextmanager
def counting_compiles(name=None):
    """Count the programs XLA compiles inside the block, through JAX's public monitoring events.

    ``name``: count only programs of functions of that name (``jit(name)``;
    eager operations compile small programs of their own). Yields a dict
    whose ``"n"`` is the count so far. The persistent compilation
    cache is turned off inside the block, so that a program served from it
    still counts as compiled: what is counted is what this process did not
    already hold in memory.
    """
    count = {"n": 0}

    def listener(event, duration, **kwargs):
        if event == BACKEND_COMPILE_EVENT and (name is None or kwargs.get("fun_name") == f"jit({name})"):
            count["n"] += 1

    jax.monitoring.register_event_duration_secs_listener(listener)
    was = jax.config.jax_enable_compilation_cache
    jax.config.update("jax_enable_compilation_cache", False)
    try:
        yield count
    finally:
        jax.config.update("jax_enable_compilation_cache", was)
        jax.monitoring.unregister_event_duration_listener(listener)
