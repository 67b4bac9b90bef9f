"""PettingZoo environments of the project; import the versioned module, e.g. ``envs.swarm_comm_v0``."""
