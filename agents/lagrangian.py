"""The safe-RL baselines the shield is compared with: PPO with a fixed cost penalty and PPO-Lagrangian.

Both train on ``r − λ·c``, with ``c`` the env's ``cost`` (1 on a step where the swarm's requirement is
broken, Safety-Gymnasium's key, in every slot's info). ``ppo-penalty`` keeps λ fixed. ``ppo-lagrangian``
learns it, as in the safe-RL literature (Ray, Achiam & Amodei 2019, "Benchmarking Safe Exploration"): at
the end of every rollout ``λ ← max(0, λ + lr_λ·(J_c − d))``, where ``J_c`` is the rollout's mean cost per
slot-step and ``d`` the cost limit (a per-step rate, so ``d = 0.01`` allows 1 % of the steps broken).
The multiplier rises while the policy breaks the requirement more often than the limit allows, and falls
back toward 0 once it does not; λ is a gradient-ascent step on the dual of the constrained problem.

:class:`CostPenalty` is a VecEnv wrapper (it works on any SB3 VecEnv whose infos carry ``cost``), and
:class:`LagrangeMultiplier` the callback that updates the wrapper's λ and logs it. ``train`` puts the
wrapper outside ``VecMonitor``, so the logged episode returns and the training curve are the task's
returns, without the penalty.
"""

from __future__ import annotations

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnvWrapper

ALGOS = ("ppo", "ppo-penalty", "ppo-lagrangian")


def lagrange_step(lam: float, mean_cost: float, limit: float, lr: float) -> float:
    """One dual ascent step on the multiplier: ``max(0, λ + lr·(J_c − d))``."""
    return max(0.0, lam + lr * (mean_cost - limit))


class CostPenalty(VecEnvWrapper):
    """Rewards ``r − λ·cost`` per slot; counts the cost of the current rollout (:attr:`rollout_cost`,
    :attr:`rollout_steps`) for :class:`LagrangeMultiplier`."""

    def __init__(self, venv, lam: float) -> None:
        super().__init__(venv)
        if not (np.isfinite(lam) and lam >= 0.0):
            raise ValueError(f"the cost penalty λ must be a finite number >= 0, got {lam!r}")
        self.lam = float(lam)
        self.rollout_cost = 0.0
        self.rollout_steps = 0

    def reset(self):
        return self.venv.reset()

    def step_wait(self):
        obs, rewards, dones, infos = self.venv.step_wait()
        cost = np.fromiter((info["cost"] for info in infos), dtype=np.float64, count=len(infos))
        self.rollout_cost += float(cost.sum())
        self.rollout_steps += len(infos)
        return obs, (rewards - self.lam * cost).astype(np.float32), dones, infos


class LagrangeMultiplier(BaseCallback):
    """Update the :class:`CostPenalty`'s λ at the end of every rollout (module docstring) and log
    ``lagrangian/lambda`` and ``lagrangian/cost_rate``; :attr:`history` keeps ``(λ, J_c)`` per rollout."""

    def __init__(self, penalty: CostPenalty, cost_limit: float, lr: float) -> None:
        super().__init__()
        if not (np.isfinite(cost_limit) and cost_limit >= 0.0):
            raise ValueError(f"cost_limit must be a finite number >= 0, got {cost_limit!r}")
        if not (np.isfinite(lr) and lr > 0.0):
            raise ValueError(f"the multiplier's learning rate must be a finite number > 0, got {lr!r}")
        self.penalty, self.cost_limit, self.lr = penalty, float(cost_limit), float(lr)
        self.history: list[tuple[float, float]] = []

    def _on_rollout_start(self) -> None:
        self.penalty.rollout_cost, self.penalty.rollout_steps = 0.0, 0

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        p = self.penalty
        rate = p.rollout_cost / max(p.rollout_steps, 1)
        p.lam = lagrange_step(p.lam, rate, self.cost_limit, self.lr)
        self.history.append((p.lam, rate))
        self.logger.record("lagrangian/lambda", p.lam)
        self.logger.record("lagrangian/cost_rate", rate)
