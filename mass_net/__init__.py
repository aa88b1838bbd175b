"""mass_net: CORDIS-ANIMA physical models (punctual masses and interaction links) in JAX."""

from mass_net import portable

portable.use_portable_math()  # the IEEE 1/sqrt, the same bits on every CPU (before JAX starts: mass_net.portable)

from mass_net import (  # noqa: E402 (after the XLA flag)
    contact_grid,
    contacts,
    drive,
    files,
    integrate,
    law_table,
    laws,
    link_kernel,
    memory,
    network,
    parallel,
    pytree,
    soil,
    soil_contact,
    soil_traction,
    stability,
    state,
    terrain,
    vectors,
    vehicles,
)
from mass_net.integrate import State, Trajectory, Verlet, batch_rollout, rollout, verlet  # noqa: E402
from mass_net.law_table import LAWS  # noqa: E402
from mass_net.network import Network, NetworkBuilder, Params, Topology  # noqa: E402
from mass_net.stability import StabilityReport  # noqa: E402

__all__ = [
    "LAWS",
    "Network",
    "NetworkBuilder",
    "Params",
    "StabilityReport",
    "State",
    "Topology",
    "Trajectory",
    "Verlet",
    "batch_rollout",
    "contact_grid",
    "contacts",
    "drive",
    "files",
    "integrate",
    "law_table",
    "laws",
    "link_kernel",
    "memory",
    "network",
    "parallel",
    "pytree",
    "rollout",
    "soil",
    "soil_contact",
    "soil_traction",
    "stability",
    "state",
    "terrain",
    "vectors",
    "vehicles",
    "verlet",
]
