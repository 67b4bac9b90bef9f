"""``SB3Policy``: acts on the shielded dict env, save/load round trip, mismatched models refused."""

from __future__ import annotations

import re

import numpy as np
import pytest
from stable_baselines3 import PPO

from agents import Policy, SB3Policy, SwarmVecEnv
from agents.learned import describe_space
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def tiny_model(**env_kw):
    venv = SwarmVecEnv(n_envs=1, n_robots=4, seed=0, max_cycles=20, **env_kw)
    return PPO("MlpPolicy", venv, n_steps=16, batch_size=32, n_epochs=1, seed=0, device="cpu",
               policy_kwargs={"net_arch": [16]})


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    model = tiny_model()
    model.learn(64)
    path = tmp_path_factory.mktemp("m") / "model.zip"
    model.save(path)
    return model, path


def shielded(**kw):
    return CCBFShield(swarm_comm_v0.parallel_env(**{"n_robots": 4, "max_cycles": 30, **kw}))


def test_round_trip_predictions_are_equal(saved):
    model, path = saved
    env = shielded()
    policy = SB3Policy.load(path, env=env)
    assert isinstance(policy, Policy)
    obs, _ = env.reset(seed=0)
    while env.agents:
        stacked = np.stack([obs[a] for a in env.possible_agents])
        want, _ = model.predict(stacked, deterministic=True)
        got = policy.act(obs)
        np.testing.assert_allclose(np.stack([got[a] for a in env.possible_agents]), want, rtol=0, atol=1e-6)
        obs, *_ = env.step(got)


def test_acts_in_the_shielded_env_within_the_action_box(saved):
    _, path = saved
    env = shielded(n_robots=6)                    # another swarm size: the local policy still fits
    policy = SB3Policy.load(str(path), env=env)
    policy.reset(0)
    obs, _ = env.reset(seed=1)
    space = env.action_space("robot_0")
    while env.agents:
        act = policy.act(obs)
        assert set(act) == set(obs)
        assert all(space.contains(a.astype(np.float32)) for a in act.values())
        obs, _, _, _, _infos = env.step(act)
    assert env.last_episode["violation_steps"] == 0


def test_a_model_with_another_observation_size_is_refused_naming_both_spaces(tmp_path):
    other = tiny_model(neighbours=2)
    path = tmp_path / "k2.zip"
    other.save(path)
    env = shielded()
    m_shape, e_shape = other.observation_space.shape, env.observation_space("robot_0").shape
    assert m_shape != e_shape
    with pytest.raises(ValueError, match="observation space") as err:
        SB3Policy.load(path, env=env)
    msg = str(err.value)
    assert str(path) in msg
    assert re.search(re.escape(f"shape={m_shape}") + r".*" + re.escape(f"shape={e_shape}"), msg)
    assert describe_space(other.observation_space) in msg
    assert describe_space(env.observation_space("robot_0")) in msg
    SB3Policy.load(path)                          # without an env nothing is checked


def test_a_model_with_other_action_bounds_is_refused(saved, tmp_path):
    _, path = saved
    env = shielded(v_max=0.2)
    with pytest.raises(ValueError, match=r"action space .*high in \[0\.1, 1\].*high in \[0\.2, 1\]"):
        SB3Policy.load(path, env=env)


def test_missing_file_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="no model file"):
        SB3Policy.load(tmp_path / "nope.zip")


def test_empty_observations_give_no_actions(saved):
    model, _ = saved
    assert SB3Policy(model).act({}) == {}


def test_torch_threads_are_set_to_one_by_default_and_configurable(saved):
    import torch

    model, _ = saved
    before = torch.get_num_threads()
    try:
        torch.set_num_threads(2)
        SB3Policy(model)
        assert torch.get_num_threads() == 1
        SB3Policy(model, torch_threads=2)
        assert torch.get_num_threads() == 2
        SB3Policy(model, torch_threads=None)           # leaves them alone
        assert torch.get_num_threads() == 2
        for bad in (0, 1.5, True, "2"):
            with pytest.raises(ValueError, match="torch_threads"):
                SB3Policy(model, torch_threads=bad)
    finally:
        torch.set_num_threads(before)
