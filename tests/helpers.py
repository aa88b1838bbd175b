"""The one pytree comparison helper shared by all tests."""

from __future__ import annotations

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
