"""Hashes of the reference modules the compiled mirror was written for (ccbf_marl.backend).

Written by ``python -m ccbf_marl.refresh_mirrors``; do not edit by hand.
"""

FINGERPRINTS = {
    "ccbf_marl.consensus": "716f07d73c44ba4d",
    "ccbf_marl.safety_filter": "75b356f9744f3947",
    "ccbf_marl.solvers": "72fba2ac5a892e27",
    "ccbf_marl.dynamics": "a126eb3502c2a112",
    "ccbf_marl.barriers.builtin": "15a2aed98ea7c716",
    "ccbf_marl.shield_core": "d9fcf77065c681a1",
    "envs.swarm_comm.rewards": "a5995c4678a3983f",
    "envs.swarm_comm.observations": "8d976d30170174de",
    "envs.swarm_comm.world": "2092e5ef49774640",
    "envs.swarm_comm.graph": "10804dec936aa849",
}
