"""Hashes of the reference modules the compiled mirror was written for (ccbf_marl.backend).

Written by ``python -m ccbf_marl.refresh_mirrors``; do not edit by hand.
"""

FINGERPRINTS = {
    "ccbf_marl.consensus": "bff1feb4817b9bca",
    "ccbf_marl.safety_filter": "e8037c9bbaf25baa",
    "ccbf_marl.solvers": "72fba2ac5a892e27",
    "ccbf_marl.dynamics": "a126eb3502c2a112",
    "ccbf_marl.barriers.builtin": "f89782d5cbe095c4",
    "ccbf_marl.shield_core": "cbc6fcb1600dcd1c",
    "envs.swarm_comm.rewards": "a5995c4678a3983f",
    "envs.swarm_comm.observations": "8d976d30170174de",
    "envs.swarm_comm.world": "1d7c050e6af28f57",
    "envs.swarm_comm.graph": "d2a0fc3b26da88b6",
}
