"""Baseline policies: uniform random actions, and an adversary that leaves the base station."""

from __future__ import annotations

import numpy as np

from agents.base import ArrayPolicy

BASE = slice(4, 6)  # the base station, robot frame (envs.swarm_comm.observations)


class RandomPolicy(ArrayPolicy):
    """Uniform actions over the action box, from the policy's own seeded generator."""

    def act_array(self, obs: np.ndarray) -> np.ndarray:
        return self.np_random.uniform(self.low, self.high, size=(len(obs), 2))


class AdversarialPolicy(ArrayPolicy):
    """Every robot turns away from the base station and drives at full speed: the worst case for the
    base-station link, used to show what the shield prevents.

    Args:
        env: the (possibly shielded) env. k_w: turn gain.
    """

    def __init__(self, env, k_w: float = 3.0) -> None:
        super().__init__(env)
        self.k_w = float(k_w)

    def act_array(self, obs: np.ndarray) -> np.ndarray:
        away = -obs[:, BASE]
        return self._steer(away, obs, self.k_w, np.full(len(obs), self.high[0]))
