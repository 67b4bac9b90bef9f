"""Policies that act on local observations, and the SB3 training path.

``SB3Policy`` (:mod:`agents.learned`), ``SwarmVecEnv`` (:mod:`agents.vec_env`) and the training names
(:mod:`agents.training`) import stable-baselines3 and torch, and ``SwarmTorchRLEnv``
(:mod:`agents.torchrl_env`) TorchRL (the ``torchrl`` extra), so they load on first access: ``import
agents`` stays light for users of the heuristics alone.
"""

from __future__ import annotations

import importlib
from typing import Any

from agents.base import ArrayPolicy, Policy
from agents.heuristic import GoToGoal, RelayGoToGoal, TransferGoToGoal
from agents.simple import AdversarialPolicy, RandomPolicy

_LAZY = {"SB3Policy": "agents.learned", "SwarmVecEnv": "agents.vec_env",
         "ShieldMetricsCallback": "agents.training", "TrainConfig": "agents.training",
         "train": "agents.training", "SwarmTorchRLEnv": "agents.torchrl_env"}
_EXTRAS = {"torchrl": "torchrl", "tensordict": "torchrl", "stable_baselines3": "rl", "torch": "rl"}

__all__ = ["AdversarialPolicy", "ArrayPolicy", "GoToGoal", "Policy", "RandomPolicy", "RelayGoToGoal",
           "SB3Policy", "ShieldMetricsCallback", "SwarmTorchRLEnv", "SwarmVecEnv", "TrainConfig",
           "TransferGoToGoal", "train"]


def __getattr__(name: str) -> Any:
    if name in _LAZY:
        try:
            module = importlib.import_module(_LAZY[name])
        except ModuleNotFoundError as e:
            if e.name not in _EXTRAS:
                raise
            raise ImportError(f"agents.{name} needs {e.name}, which is not installed: pip install "
                              f"'ccbf-marl[{_EXTRAS[e.name]}]'") from e
        value = getattr(module, name)
        globals()[name] = value
        return value
    raise AttributeError(f"module 'agents' has no attribute {name!r}")
