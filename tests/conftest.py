import os
import tempfile

# Two host devices, so that batched rollouts are also tested sharded over
# devices (set before JAX starts its backend).
os.environ.setdefault("XLA_FLAGS", "--xla_force_host_platform_device_count=2")
# physplan's CLI keeps compiled programs on disk: the suite's go to a folder of its own, not the user's
os.environ.setdefault("PHYSPLAN_CACHE_DIR", os.path.join(tempfile.mkdtemp(prefix="physplan-test-cache-")))

import jax
import pytest


@pytest.fixture
def x64():
    """Run the test body with float64 enabled."""
    with jax.enable_x64(True):
        yield
