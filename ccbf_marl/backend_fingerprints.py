"""Hashes of the reference modules the compiled mirror was written for (ccbf_marl.backend).

Written by ``python -m ccbf_marl.refresh_mirrors``; do not edit by hand.
"""

FINGERPRINTS = {
    "ccbf_marl.consensus": "a7c9b9397881d35b",
    "ccbf_marl.safety_filter": "6da698de4028054a",
    "ccbf_marl.solvers": "72fba2ac5a892e27",
    "ccbf_marl.dynamics": "ada28985f6a70382",
    "ccbf_marl.barriers.builtin": "e2e27defcc08fa8b",
    "ccbf_marl.shield_core": "668fa5470102fae7",
    "envs.swarm_comm.rewards": "5ccf96ba224fa454",
    "envs.swarm_comm.observations": "6447134973c92056",
    "envs.swarm_comm.world": "f73c8a23d93f169f",
    "envs.swarm_comm.graph": "51077de023654222",
}
