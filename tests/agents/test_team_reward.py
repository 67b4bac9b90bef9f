"""The team reward: each slot's reward mixed with its own copy's mean, never another copy's; α = 1 is
the env's reward, and the logged returns stay the task's."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecMonitor

from agents import SwarmVecEnv
from agents.team_reward import TeamReward
from agents.training import TrainConfig, train


def stepped(local_ratio: float, steps: int = 30):
    """Rewards of the same actions through ``TeamReward(α)`` and through the bare env."""
    out = []
    for wrap in (True, False):
        venv = SwarmVecEnv(n_envs=3, shield="sampled", seed=5, n_robots=4)
        env = TeamReward(venv, local_ratio) if wrap else venv
        env.reset()
        rng = np.random.default_rng(0)
        lo, hi = venv.action_space.low, venv.action_space.high
        rows = []
        for _ in range(steps):
            a = np.stack([lo + rng.random(2) * (hi - lo) for _ in range(venv.num_envs)])
            rows.append(env.step(a)[1])
        out.append(np.array(rows, dtype=np.float64))
    return out


@pytest.mark.parametrize("alpha", [0.0, 0.3, 1.0])
def test_each_copy_shares_its_own_mean_only(alpha):
    mixed, own = stepped(alpha)
    own_c = own.reshape(len(own), 3, 4)
    expected = alpha * own_c + (1 - alpha) * own_c.mean(axis=2, keepdims=True)
    np.testing.assert_allclose(mixed.reshape(len(own), 3, 4), expected, rtol=1e-6, atol=1e-6)
    assert not np.allclose(own_c[:, 0].mean(1), own_c[:, 1].mean(1))      # the copies do differ
    if alpha == 1.0:
        np.testing.assert_array_equal(mixed, own)
    # the swarm's total reward is kept: mixing moves reward between a copy's robots, it adds none
    np.testing.assert_allclose(mixed.reshape(len(own), 3, 4).sum(2), own_c.sum(2), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("alpha", [-0.1, 1.5, float("nan")])
def test_a_ratio_outside_0_1_is_refused_naming_it(alpha):
    venv = SwarmVecEnv(n_envs=1, shield="off", seed=0, n_robots=4)
    with pytest.raises(ValueError, match=r"local_ratio must be a number in \[0, 1\]"):
        TeamReward(venv, alpha)
    with pytest.raises(ValueError, match="local_ratio"):
        TrainConfig(local_ratio=alpha)


def test_training_logs_the_tasks_returns_not_the_mixed_ones():
    config = TrainConfig(timesteps=2 * 4 * 64 * 2, n_envs=2, n_robots=4, n_steps=64, max_cycles=40,
                         local_ratio=0.0, seed=1)
    model, _ = train(config, progress_bar=False)
    assert isinstance(model.get_env(), TeamReward)
    monitor = model.get_env().venv
    assert isinstance(monitor, VecMonitor)                 # the wrapper sits outside the monitor
    returns = [e["r"] for e in model.ep_info_buffer]
    # with α = 0 every robot of a copy would log the same return; the task's returns differ
    assert len(set(np.round(returns, 6))) > 2
