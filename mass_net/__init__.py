"""mass_net: CORDIS-ANIMA physical models (punctual masses and interaction links) in JAX."""

from mass_net import (
    contact_grid,
    contacts,
    files,
    integrate,
    law_table,
    laws,
    link_kernel,
    memory,
    network,
    parallel,
    pytree,
    stability,
    state,
    terrain,
    vectors,
    vehicles,
)
from mass_net.integrate import State, Trajectory, Verlet, batch_rollout, rollout, verlet
from mass_net.law_table import LAWS
from mass_net.network import Network, NetworkBuilder, Params, Topology
from mass_net.stability import StabilityReport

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
    "stability",
    "state",
    "terrain",
    "vectors",
    "vehicles",
    "verlet",
]
