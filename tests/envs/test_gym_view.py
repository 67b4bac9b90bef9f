"""The single-agent, centralised Gymnasium view: gymnasium.make("ccbf_marl/SwarmComm-v0") passes
Gymnasium's and SB3's env checkers and steps exactly the PettingZoo env it stacks."""

from __future__ import annotations

import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from stable_baselines3.common.env_checker import check_env as sb3_check_env

import ccbf_marl
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


@pytest.mark.parametrize("shield", ["sampled", None])
def test_the_checkers_pass(shield):
    env = gymnasium.make(ccbf_marl.GYM_ENV_ID, shield=shield, n_robots=5, max_cycles=20)
    check_env(env.unwrapped)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)   # SB3's advice: a flat observation, a [-1, 1] box
        sb3_check_env(env.unwrapped)


def test_it_steps_the_shielded_pettingzoo_env_it_stacks():
    env = gymnasium.make(ccbf_marl.GYM_ENV_ID, n_robots=4, max_cycles=15)
    par = CCBFShield(swarm_comm_v0.parallel_env(n_robots=4, max_cycles=15))
    obs, info = env.reset(seed=3)
    pobs, _ = par.reset(seed=3)
    np.testing.assert_array_equal(obs, np.stack([pobs[a] for a in par.possible_agents]))
    rng = np.random.default_rng(0)
    done = False
    while not done:
        u = rng.uniform(env.action_space.low, env.action_space.high)
        obs, reward, terminated, truncated, info = env.step(u)
        pobs, prew, _, _, pinfos = par.step(dict(zip(par.possible_agents, u, strict=True)))
        np.testing.assert_array_equal(obs, np.stack([pobs[a] for a in par.possible_agents]))
        assert reward == pytest.approx(np.mean(list(prew.values())), abs=1e-12)
        assert info["cost"] == pinfos["robot_0"]["cost"] and not terminated
        np.testing.assert_array_equal(info["shield_status"], [pinfos[a]["shield_status"] for a in pinfos])
        done = truncated
    assert info["episode_summary"] == par.last_episode and info["episode_summary"]["steps"] == 15


def test_a_misshapen_action_is_refused():
    env = gymnasium.make(ccbf_marl.GYM_ENV_ID, n_robots=3).unwrapped
    env.reset(seed=0)
    with pytest.raises(ValueError, match="SwarmCommGymEnv action"):
        env.step(np.zeros((2, 2)))


def test_pettingzoo_makes_the_env_from_its_registry():
    import pettingzoo
    from pettingzoo.test import api_test, parallel_api_test

    par = pettingzoo.make("parallel", ccbf_marl.ENV_ID, n_robots=4, max_cycles=30)
    assert type(par) is type(swarm_comm_v0.parallel_env()) and par.max_cycles == 30
    parallel_api_test(par, num_cycles=40)
    api_test(pettingzoo.make("aec", ccbf_marl.ENV_ID, n_robots=3, max_cycles=20), num_cycles=30)
