"""The ``swarm_comm`` environment; the card is the docstring of :mod:`envs.swarm_comm.env`."""

from __future__ import annotations

from ccbf_marl import backend as _backend
from envs.swarm_comm.config import SwarmCommConfig, make_config
from envs.swarm_comm.env import SwarmCommEnv, env, parallel_env, raw_env
from envs.swarm_comm.observations import ObsLayout

# the env's reference modules that its compiled mirrors (*_kernels.py) mirror (ccbf_marl.backend)
_backend.register_mirrored("envs.swarm_comm.rewards", "envs.swarm_comm.observations",
                           "envs.swarm_comm.world", "envs.swarm_comm.graph")

__all__ = ["ObsLayout", "SwarmCommConfig", "SwarmCommEnv", "env", "make_config", "parallel_env", "raw_env"]
