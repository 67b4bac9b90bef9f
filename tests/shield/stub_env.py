"""A minimal env that offers the shield protocol and echoes the action it received into ``info``."""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from ccbf_marl import Unicycle, or_constraint


class EchoEnv(ParallelEnv):
    """n unicycles on a line near a base station; ``infos[a]["received"]`` is the exact action array."""

    metadata: ClassVar[dict] = {"name": "echo_v0", "render_modes": []}

    def __init__(self, n: int = 4, dt: float = 0.05, max_cycles: int = 50) -> None:
        self.possible_agents = [f"robot_{i}" for i in range(n)]
        self.agents: list[str] = []
        self.n, self.dt, self.max_cycles = n, dt, max_cycles
        self.dynamics = Unicycle()
        self.barrier = or_constraint((0.0, 0.0), 0.5)
        self.neighbours = 1
        self._obs = spaces.Box(-10, 10, (3,), np.float32)
        self._act = spaces.Box(np.array([0.0, -1.0], np.float32), np.array([0.099999994, 1.0], np.float32))
        self.poses = np.zeros((n, 3))

    def observation_space(self, agent):
        return self._obs

    def action_space(self, agent):
        return self._act

    def communication_edges(self):
        i = np.arange(self.n - 1)
        return np.stack([i, i + 1], axis=1).astype(np.intp)

    @property
    def neighbour_slots(self):
        return np.minimum(np.arange(self.n) + 1, self.n - 1)[:, None].astype(np.intp)

    @property
    def neighbour_mask(self):
        return (np.arange(self.n) < self.n - 1)[:, None]

    def _obs_dict(self):
        return {a: np.clip(self.poses[i], -10, 10).astype(np.float32) for i, a in enumerate(self.agents)}

    def reset(self, seed=None, options=None):
        self.agents = self.possible_agents[:]
        self.t = 0
        self.poses = np.zeros((self.n, 3))
        self.poses[:, 0] = np.linspace(-0.2, 0.2, self.n)
        self.poses[:, 2] = np.linspace(0, 3, self.n)
        return self._obs_dict(), {a: {} for a in self.agents}

    def step(self, actions):
        u = np.stack([actions[a] for a in self.agents])
        self.poses = self.dynamics.step(self.poses, u, self.dt)
        self.t += 1
        done = self.t >= self.max_cycles
        infos = {a: {"received": np.array(actions[a], copy=True)} for a in self.agents}
        agents = self.agents
        obs = self._obs_dict()
        if done:
            self.agents = []
        return (obs, dict.fromkeys(agents, 0.0), dict.fromkeys(agents, False), dict.fromkeys(agents, done),
                infos)
