"""``swarm_comm_v0``: the versioned entry point (bump the suffix when dynamics, rewards or spaces change).

The env card is the docstring of :mod:`envs.swarm_comm.env`.
"""

from __future__ import annotations

from envs.swarm_comm.env import env, parallel_env, raw_env

__all__ = ["env", "parallel_env", "raw_env"]
