"""A team reward for training: each robot's reward mixed with its swarm's mean, as MPE's ``local_ratio``.

The env pays every robot for its own progress (``envs.swarm_comm.rewards``). Under the shield that leaves
a robot no reason to help another: when two robots sit on the boundary of the base's range, each held by
the shield because the other may leave, the one that steps back lets the other go to the goal, and only
the other is paid for it. The evaluation's ``mean_return`` is the mean over the swarm's robots, so a
learner that should maximise it can be given that mean::

    r_i ← α·r_i + (1 − α)·mean_j r_j          (α = local_ratio; the mean over the robots of i's copy)

``α = 1`` is the env's own reward; ``α = 0`` the fully shared one. It is PettingZoo MPE's ``local_ratio``
(``simple_spread``), applied here to the slots of :class:`~agents.vec_env.SwarmVecEnv`, whose copies hold
``n`` consecutive slots and end their episodes together. ``train`` puts it outside ``VecMonitor``, so the
logged returns and the training curve stay the task's.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.vec_env import VecEnvWrapper


class TeamReward(VecEnvWrapper):
    """``r_i ← α·r_i + (1 − α)·mean`` over each copy's ``n_robots`` slots (module docstring).

    Args:
        venv: a VecEnv whose slots are ``n_envs`` copies of ``n_robots`` consecutive robots
            (:class:`~agents.vec_env.SwarmVecEnv`, possibly wrapped).
        local_ratio: α in [0, 1].
    """

    def __init__(self, venv, local_ratio: float) -> None:
        super().__init__(venv)
        if not (np.isfinite(local_ratio) and 0.0 <= local_ratio <= 1.0):
            raise ValueError(f"local_ratio must be a number in [0, 1], got {local_ratio!r}")
        self.n_robots = int(venv.unwrapped.n_robots)
        if venv.num_envs % self.n_robots:
            raise ValueError(f"TeamReward: {venv.num_envs} slots are not copies of {self.n_robots} robots")
        self.local_ratio = float(local_ratio)

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        r = np.asarray(rewards, dtype=np.float64).reshape(-1, self.n_robots)
        mixed = self.local_ratio * r + (1.0 - self.local_ratio) * r.mean(axis=1, keepdims=True)
        return obs, mixed.reshape(-1).astype(np.float32), dones, infos
