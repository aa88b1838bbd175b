import os

# Two host devices, so that batched rollouts are also tested sharded over
# devices (set before JAX starts its backend).
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")

import jax
import pytest


@pytest.fixture
def x64():
    """Run the test body with float64 enabled."""
    with jax.enable_x64(True):
        yield
