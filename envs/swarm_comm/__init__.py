"""The ``swarm_comm`` environment; the card is the docstring of :mod:`envs.swarm_comm.env`."""

from __future__ import annotations

from envs.swarm_comm.config import SwarmCommConfig, make_config
from envs.swarm_comm.env import SwarmCommEnv, env, parallel_env, raw_env
from envs.swarm_comm.observations import ObsLayout

__all__ = ["ObsLayout", "SwarmCommConfig", "SwarmCommEnv", "env", "make_config", "parallel_env", "raw_env"]
