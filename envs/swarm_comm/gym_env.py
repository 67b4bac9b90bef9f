"""A single-agent, centralised Gymnasium view of ``swarm_comm_v0``:
``gymnasium.make("ccbf_marl/SwarmComm-v0")`` (registered on ``import ccbf_marl``).

One agent controls the whole swarm: the observation is every robot's local observation stacked,
``(n, D)`` float32 in agent order (with the shield's fields appended when shielded), the action every
robot's action stacked, ``(n, 2)``, and the reward the mean of the robots' rewards. The episode only
ends by time (``truncated`` after ``max_cycles`` steps; ``terminated`` is always False). ``info["cost"]``
is the swarm's cost (Safety-Gymnasium's key); shielded, ``info`` also holds the shield's per-robot entries
stacked into arrays (``shield_status`` ``(n,)`` ints, ``shield_action_filtered`` ``(n, 2)``, …; the keys of
``ccbf_marl.SHIELD_INFO_KEYS``) and, after the last step, ``episode_summary`` is ``env.unwrapped.shield
.last_episode``.

For a centralised controller, single-agent baselines and Gymnasium's own tooling; decentralised training
(one policy per robot, parameter sharing) is :class:`agents.SwarmVecEnv` or the PettingZoo env.

Args:
    shield: ``"sampled"`` (default), ``"continuous"`` or ``"off"`` (a ``CCBFShield`` in that mode), or
        ``None`` for the bare env (its own observations, no shield fields).
    gamma, k_L: the shield's γ and consensus gain.
    render_mode: ``"rgb_array"`` or ``None``.
    **config: keywords of ``swarm_comm_v0.parallel_env`` (``n_robots``, ``comm_model``, …).
"""

from __future__ import annotations

from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces

from ccbf_marl.shield import SHIELD_INFO_KEYS, CCBFShield
from ccbf_marl.validation import as_action_array
from envs.swarm_comm.env import SwarmCommEnv


class SwarmCommGymEnv(gymnasium.Env):
    """The swarm as one Gymnasium agent (module docstring)."""

    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"],
                                "render_fps": SwarmCommEnv.metadata["render_fps"]}

    def __init__(self, shield: str | None = "sampled", gamma: float = 5.0, k_L: float = 5.0,
                 render_mode: str | None = None, **config: Any) -> None:
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode must be None or 'rgb_array', got {render_mode!r}")
        self.render_mode = render_mode
        base = SwarmCommEnv(render_mode=render_mode, **config)
        self.shield = None if shield is None else CCBFShield(base, mode=shield, gamma=gamma, k_L=k_L)
        self.swarm = base if self.shield is None else self.shield       # the PettingZoo env stepped
        self.agents = list(base.possible_agents)
        obs = [self.swarm.observation_space(a) for a in self.agents]
        act = [self.swarm.action_space(a) for a in self.agents]
        self.observation_space = spaces.Box(np.stack([s.low for s in obs]), np.stack([s.high for s in obs]),
                                            dtype=np.float32)
        self.action_space = spaces.Box(np.stack([s.low for s in act]), np.stack([s.high for s in act]),
                                       dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        obs, infos = self.swarm.reset(seed=seed, options=options)
        return self._stack(obs), self._info(infos)

    def step(self, action):
        u = as_action_array(action, "SwarmCommGymEnv action", self.action_space.shape)
        obs, rewards, _, truncs, infos = self.swarm.step(dict(zip(self.agents, u, strict=True)))
        reward = float(np.mean([rewards[a] for a in self.agents]))
        info = self._info(infos)
        truncated = bool(truncs[self.agents[0]])
        if truncated and self.shield is not None:
            info["episode_summary"] = self.shield.last_episode
        return self._stack(obs), reward, False, truncated, info

    def render(self):
        return self.swarm.render()

    def close(self) -> None:
        self.swarm.close()

    def _stack(self, obs: dict[str, np.ndarray]) -> np.ndarray:
        return np.stack([obs[a] for a in self.agents]).astype(np.float32, copy=False)

    def _info(self, infos: dict[str, dict]) -> dict[str, Any]:
        first = infos[self.agents[0]]
        out: dict[str, Any] = {"cost": float(first["cost"])}
        if self.shield is not None:
            for key in SHIELD_INFO_KEYS:
                out[key] = np.array([infos[a][key] for a in self.agents])
        return out

