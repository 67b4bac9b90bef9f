"""``SB3Policy``: a trained SB3 model as a :class:`~agents.base.Policy` over the dict of observations.

The model is one shared policy (trained on :class:`~agents.vec_env.SwarmVecEnv` slots); here the
robots' observations are stacked into an ``(n, D)`` array and decided in one ``model.predict`` call.
Its observations are those of a ``CCBFShield``-wrapped env (the env's local observation with the
shield's fields appended), which is the layout ``SwarmVecEnv`` trains on::

    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8), mode="sampled")
    policy = SB3Policy.load("agents/pretrained/ppo_swarm.zip", env=env)   # refuses mismatched spaces
    obs, _ = env.reset(seed=0)
    actions = policy.act(obs)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
from gymnasium import spaces

from ccbf_marl.errors import ConfigError


def describe_space(space: spaces.Space) -> str:
    """A one-line summary: a Box's shape, dtype and the range of its bounds; else ``str(space)``."""
    if not isinstance(space, spaces.Box):
        return str(space)
    lo, hi = space.low, space.high
    return (f"Box(shape={space.shape}, dtype={space.dtype}, low in [{lo.min():.4g}, {lo.max():.4g}], "
            f"high in [{hi.min():.4g}, {hi.max():.4g}])")


def spaces_match(a: spaces.Space, b: spaces.Space) -> bool:
    """Same kind, shape and (for a Box) bounds to float32 precision."""
    if type(a) is not type(b) or a.shape != b.shape:
        return False
    if isinstance(a, spaces.Box):
        return bool(np.allclose(a.low, b.low, rtol=1e-6, atol=1e-6)
                    and np.allclose(a.high, b.high, rtol=1e-6, atol=1e-6))
    return a == b


class SB3Policy:
    """A trained SB3 model acting for every robot (module docstring).

    Args:
        model: a loaded SB3 algorithm (``PPO``, …) with a flat Box observation and action space.
        deterministic: ``model.predict(..., deterministic=...)``; True takes the policy's mean action.
        env: if given, the model's spaces are checked against it (see :meth:`check_env`).
        name: shown in error messages (the file the model came from).
        torch_threads: torch's intra-op threads, set process-wide (``torch.set_num_threads``) when the
            policy is made; ``None`` leaves them as they are. 1 by default, as in training
            (``TrainConfig.torch_threads``): the policy is a small MLP on at most a few thousand rows,
            where splitting each op over threads costs more than it saves (README, "Use it with …").
    """

    def __init__(self, model, deterministic: bool = True, env=None, name: str = "model",
                 torch_threads: int | None = 1) -> None:
        if torch_threads is not None:
            import torch

            if isinstance(torch_threads, bool) or not isinstance(torch_threads, int) or torch_threads < 1:
                raise ConfigError(f"torch_threads must be an integer >= 1 or None, got {torch_threads!r}")
            torch.set_num_threads(torch_threads)
        self.model = model
        self.deterministic = bool(deterministic)
        self.name = name
        if env is not None:
            self.check_env(env)

    @classmethod
    def load(cls, path: str | Path, env=None, deterministic: bool = True,
             torch_threads: int | None = 1) -> SB3Policy:
        """Load a PPO zip (``stable_baselines3.PPO.load(path, device="cpu")``).

        Args:
            path: the ``.zip`` written by ``model.save`` (``scripts/train.py`` writes ``DIR/model.zip``).
            env: the (shielded) PettingZoo env the policy will act in; a model whose observation or
                action space differs from ``env.observation_space(agent)``/``env.action_space(agent)``
                is refused with a ``ValueError`` naming both.
            deterministic, torch_threads: see the class.
        """
        from stable_baselines3 import PPO

        file = Path(path)
        if not file.is_file() and file.with_suffix(".zip").is_file():
            file = file.with_suffix(".zip")
        if not file.is_file():
            raise FileNotFoundError(f"SB3Policy.load: no model file at {path} (expected a PPO .zip written "
                                    "by scripts/train.py or model.save)")
        model = PPO.load(file, device="cpu")
        return cls(model, deterministic=deterministic, env=env, name=str(file), torch_threads=torch_threads)

    def check_env(self, env) -> None:
        """Raise ``ValueError`` unless every agent's spaces equal the model's."""
        for agent in env.possible_agents:
            for what, env_space, model_space in (
                    ("observation", env.observation_space(agent), self.model.observation_space),
                    ("action", env.action_space(agent), self.model.action_space)):
                if not spaces_match(env_space, model_space):
                    raise ValueError(
                        f"SB3Policy: {self.name} does not fit this env: its {what} space is "
                        f"{describe_space(model_space)} but the env's ({agent}) is "
                        f"{describe_space(env_space)}. "
                        "The observation size depends on `neighbours` and on the barrier (comm_model), "
                        "and the shield's fields are always appended: evaluate with the settings the "
                        "model was trained with (its config.json) or train a model for these ones.")

    def reset(self, seed: int | None = None) -> None:
        """Seed torch's generator for stochastic actions (a deterministic policy has no state)."""
        if seed is not None and not self.deterministic:
            import torch

            torch.manual_seed(seed)

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        names = list(observations)
        u = self.act_array(np.stack([observations[a] for a in names]))
        return {a: u[i] for i, a in enumerate(names)}

    def act_array(self, obs: np.ndarray) -> np.ndarray:
        """``(n, D)`` observations → ``(n, 2)`` float64 actions, clipped to the action box by SB3."""
        u, _ = self.model.predict(np.asarray(obs, dtype=np.float32), deterministic=self.deterministic)
        return np.asarray(u, dtype=np.float64)
