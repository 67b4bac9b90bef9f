"""The policy protocol: local observations in, actions out, batched inside.

A policy maps the dict of per-agent observations to a dict of actions. Inside it stacks the
observations into an ``(n, D)`` array and decides for all robots at once; each row uses only that
robot's observation (local information only).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
from gymnasium import spaces


@runtime_checkable
class Policy(Protocol):
    """``reset(seed)`` then ``act(observations) -> actions`` every step."""

    def reset(self, seed: int | None = None) -> None: ...

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]: ...


class ArrayPolicy:
    """Base class: subclasses implement :meth:`act_array` on the stacked ``(n, D)`` observations.

    Args:
        env: the (possibly shielded) env, of which only the first agent's action space is read; or
            that action space itself (a ``Box(2,)``: a policy inside a learner has no env,
            :mod:`agents.residual`).
    """

    def __init__(self, env) -> None:
        space = env if isinstance(env, spaces.Space) else env.action_space(env.possible_agents[0])
        if not isinstance(space, spaces.Box) or space.shape != (2,):
            raise TypeError(f"{type(self).__name__} needs a Box(2,) action space, got {space}")
        self.low = space.low.astype(np.float64)
        self.high = space.high.astype(np.float64)
        # a unicycle has v ≥ 0; the single integrator's box is symmetric
        self.unicycle = bool(self.low[0] >= 0.0)
        self.np_random = np.random.default_rng()

    def reset(self, seed: int | None = None) -> None:
        self.np_random = np.random.default_rng(seed)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        names = list(observations)
        u = self.act_array(np.stack([observations[a] for a in names]).astype(np.float64))
        return {a: u[i] for i, a in enumerate(names)}

    def act_array(self, obs: np.ndarray) -> np.ndarray:  # pragma: no cover - abstract
        raise NotImplementedError

    def _steer(self, target: np.ndarray, obs: np.ndarray, k_w: float, speed: np.ndarray) -> np.ndarray:
        """Drive toward ``target`` (robot frame, ``(n, 2)``).

        Unicycle (eqs. 30–31 with ``W = R²``): ``ω = k_w·∠(heading, target)``, ``v = clip(target_x)``.
        Single integrator: the target rotated back to the world frame, scaled to the speed bound.
        """
        if self.unicycle:
            w = np.clip(k_w * np.arctan2(target[:, 1], target[:, 0]), self.low[1], self.high[1])
            v = np.clip(speed, self.low[0], self.high[0])
            return np.stack([v, w], axis=1)
        c, s = obs[:, 0], obs[:, 1]
        world = np.stack([c * target[:, 0] - s * target[:, 1], s * target[:, 0] + c * target[:, 1]], axis=1)
        norm = np.linalg.norm(world, axis=1, keepdims=True)
        vmax = self.high[0]
        scale = np.where(norm > vmax, vmax / np.where(norm > 0, norm, 1.0), 1.0)
        return world * scale
