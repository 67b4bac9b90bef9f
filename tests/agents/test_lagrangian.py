"""The safe-RL baselines (agents.lagrangian): the cost penalty shapes the reward by the env's own cost, and
the Lagrange multiplier rises while the swarm breaks the requirement and falls back once it does not."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import PPO
from stable_baselines3.common.logger import configure

from agents import SwarmVecEnv
from agents.lagrangian import CostPenalty, LagrangeMultiplier, lagrange_step
from agents.training import TrainConfig, train

STRAIGHT = np.array([0.1, 0.0])        # full speed straight ahead: the unshielded swarm leaves the base


def test_the_dual_step_rises_above_the_limit_and_floors_at_zero():
    assert lagrange_step(0.0, mean_cost=0.3, limit=0.1, lr=0.5) == pytest.approx(0.1)
    assert lagrange_step(1.0, mean_cost=0.0, limit=0.1, lr=0.5) == pytest.approx(0.95)
    assert lagrange_step(0.01, mean_cost=0.0, limit=0.1, lr=0.5) == 0.0


def test_the_penalty_subtracts_lambda_times_the_envs_cost():
    plain = SwarmVecEnv(4, shield="off", n_robots=4, seed=3, max_cycles=300)
    shaped = CostPenalty(SwarmVecEnv(4, shield="off", n_robots=4, seed=3, max_cycles=300), lam=2.5)
    plain.reset()
    shaped.reset()
    a = np.tile(STRAIGHT, (plain.num_envs, 1))
    seen_cost = 0.0
    for _ in range(250):
        _, r0, _, infos = plain.step(a)
        _, r1, _, _ = shaped.step(a)
        cost = np.array([info["cost"] for info in infos])
        np.testing.assert_allclose(r1, (r0 - 2.5 * cost).astype(np.float32), rtol=0, atol=1e-6)
        seen_cost += cost.sum()
    assert seen_cost > 0 and shaped.rollout_cost == seen_cost and shaped.rollout_steps == 250 * 16


def test_the_multiplier_rises_while_the_requirement_is_broken_and_falls_once_it_is_not():
    venv = CostPenalty(SwarmVecEnv(4, shield="off", n_robots=4, seed=0, max_cycles=400), lam=0.0)
    model = PPO("MlpPolicy", venv, n_steps=16, batch_size=64, device="cpu")
    model.set_logger(configure(None, []))
    dual = LagrangeMultiplier(venv, cost_limit=0.05, lr=1.0)
    dual.init_callback(model)
    venv.reset()

    def rollout(action, steps):
        dual.on_rollout_start()
        for _ in range(steps):
            venv.step(np.tile(action, (venv.num_envs, 1)))
        dual.on_rollout_end()

    for _ in range(2):                       # driving away: broken on most steps, above the 5 % limit
        rollout(STRAIGHT, 150)
    (lam1, rate1), (lam2, rate2) = dual.history
    assert rate1 > 0.05 and rate2 > 0.05 and 0 < lam1 < lam2
    venv.reset()                             # a fresh start, standing still: never broken
    for _ in range(40):
        rollout(np.zeros(2), 20)
    assert dual.history[-1] == (0.0, 0.0)    # back to 0, and no lower
    assert model.logger.name_to_value["lagrangian/lambda"] == 0.0


@pytest.mark.parametrize("algo", ["ppo-penalty", "ppo-lagrangian"])
def test_train_runs_the_baselines(algo):
    cfg = TrainConfig(timesteps=2 * 64 * 2 * 4, n_robots=4, n_envs=2, n_steps=64, batch_size=256, n_epochs=1,
                      max_cycles=40, shield="off", algo=algo, cost_penalty=0.5, net_arch=(16,))
    model, history = train(cfg, progress_bar=False)
    assert len(history) == 2
    if algo == "ppo-lagrangian":
        assert len(model.lagrange_history) == 2
    with pytest.raises(ValueError, match="algo"):
        TrainConfig(algo="trpo")
    with pytest.raises(ValueError, match="cost_limit"):
        TrainConfig(cost_limit=-1.0)
