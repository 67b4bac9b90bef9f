"""Hashes of the reference modules the compiled mirror was written for (ccbf_marl.backend).

Written by ``python -m ccbf_marl.refresh_mirrors``; do not edit by hand.
"""

FINGERPRINTS = {
    "ccbf_marl.consensus": "b92d11c55fb40c40",
    "ccbf_marl.safety_filter": "04e5773568ef93b5",
    "ccbf_marl.solvers": "72fba2ac5a892e27",
    "ccbf_marl.dynamics": "a126eb3502c2a112",
    "ccbf_marl.barriers.builtin": "f1b295ba9ae9b801",
    "ccbf_marl.shield_core": "d6abb412bac61f6e",
    "envs.swarm_comm.rewards": "a5995c4678a3983f",
    "envs.swarm_comm.observations": "8d976d30170174de",
    "envs.swarm_comm.world": "1d7c050e6af28f57",
    "envs.swarm_comm.graph": "34a58c83abc63b04",
}
