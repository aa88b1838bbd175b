"""The same bits on every x86 CPU: XLA CPU's platform-dependent math turned off.

XLA CPU computes ``lax.rsqrt`` (and ``1 / sqrt(x)``, which its simplifier
rewrites to ``rsqrt``) from the hardware's reciprocal square-root estimate
(``vrsqrtps``) refined by Newton steps. The estimate is not specified by the
ISA: Intel and AMD CPUs give other bits, and so, after the Newton steps, do
some of the directions and distances of every contact law here
(:func:`mass_net.vectors.direction`). A verdict must not depend on the CPU
that computed it, so physplan turns that estimate off: with
``--xla_cpu_enable_platform_dependent_math=false`` XLA computes ``1 / sqrt(x)``
with the IEEE square root and division, correctly rounded on every CPU, and
the native kernels (:mod:`mass_net.native`) compute the same ``1.0f / sqrtf(x)``.

:func:`use_portable_math` adds the flag to ``XLA_FLAGS``; ``import mass_net``
calls it. Like every ``XLA_FLAGS`` entry it takes effect only if JAX has not
started its backends yet (import physplan before running JAX code); a flag
the user set (``=true``) is left as it is. :func:`portable_math_active` tells
whether this process computes it.
"""

from __future__ import annotations

import functools
import os
import warnings

import jax
import numpy as np

from mass_net import parallel

__all__ = ["FLAG", "portable_math_active", "use_portable_math"]

FLAG = "--xla_cpu_enable_platform_dependent_math"

# the probe of which rsqrt this process computes: of these, the estimate and two Newton steps (XLA CPU, jaxlib
# 0.10.2) differ from the correctly rounded 1/sqrt in a third (an Intel Xeon with AVX-512)
_PROBE = np.linspace(0.5, 8.0, 4093, dtype=np.float32)


def use_portable_math() -> bool:
    """Ask XLA for the IEEE ``1 / sqrt`` (``XLA_FLAGS``, before JAX starts its backends); whether it was set now.

    ``False`` when the user's ``XLA_FLAGS`` already name the flag (their
    choice stands) or JAX has started its backends (then it is too late: a
    warning says so and how to fix it).
    """
    flags = os.environ.get("XLA_FLAGS", "")
    if FLAG in flags:
        return False
    if parallel.backends_started():
        warnings.warn(
            "JAX started before physplan was imported, so XLA CPU computes 1/sqrt from the CPU's estimate and "
            "results may differ in their last bits between CPU models; import mass_net (or planning) before "
            f"running JAX code, or set XLA_FLAGS={FLAG}=false",
            RuntimeWarning,
            stacklevel=3,
        )
        return False
    os.environ["XLA_FLAGS"] = f"{flags} {FLAG}=false".strip()
    return True


@functools.cache
def portable_math_active() -> bool:
    """Whether this process's XLA CPU computes ``rsqrt`` as the correctly rounded ``1 / sqrt`` (a probe)."""
    cpu = jax.devices("cpu")[0]
    x = jax.device_put(_PROBE, cpu)
    got = np.asarray(jax.jit(jax.lax.rsqrt)(x))
    exact = (np.float32(1.0) / np.sqrt(_PROBE)).astype(np.float32)
    return bool(np.array_equal(got, exact))
