"""The shielded env is a conforming PettingZoo env; what reaches the env is exactly ``action_filtered``."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from agents import AdversarialPolicy, GoToGoal
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0

from .stub_env import EchoEnv

MODES = ["sampled", "continuous", "off"]


def shielded(mode="sampled", **kw):
    kw.setdefault("dt", 0.02 if mode == "continuous" else 0.05)
    return CCBFShield(swarm_comm_v0.parallel_env(**kw), mode=mode)


@pytest.mark.parametrize("mode", MODES)
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
@pytest.mark.parametrize("n", [1, 3, 8])
def test_parallel_api(mode, comm_model, n):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(shielded(mode, n_robots=n, comm_model=comm_model, max_cycles=60), num_cycles=60)


@pytest.mark.parametrize("mode", MODES)
def test_aec_api(mode):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        api_test(parallel_to_aec(shielded(mode, n_robots=4, max_cycles=40)), num_cycles=40)


def test_observation_space_appends_the_shield_fields():
    env = shielded(n_robots=8)
    inner = env.env.observation_space("robot_0")
    space = env.observation_space("robot_0")
    k = env.unwrapped.neighbours
    assert space.shape == (inner.shape[0] + 1 + 1 + k,)     # y, estimate, k neighbour messages (M·l = 1)
    obs, _ = env.reset(seed=0)
    pol = AdversarialPolicy(env)
    for _ in range(100):
        for a, o in obs.items():
            assert o.dtype == np.float32 and space.contains(o), a
        y = env.core.y[:, 0, 0]
        slots, mask = env.unwrapped.neighbour_slots, env.unwrapped.neighbour_mask
        o0 = obs["robot_0"]
        d = inner.shape[0]
        assert o0[d] == np.float32(y[0])
        assert o0[d + 1] == np.float32(env.core.estimates[0])
        np.testing.assert_array_equal(o0[d + 2:], np.where(mask[0], y[slots[0]], 0.0).astype(np.float32))
        obs, *_ = env.step(pol.act(obs))


def _rollout(seed, steps=300):
    env = shielded(n_robots=8, comm_model="probability", max_cycles=steps)
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=seed)
    trace = []
    while env.agents:
        obs, rew, _, _, infos = env.step(pol.act(obs))
        trace.append((np.stack(list(obs.values())), np.array(list(rew.values())),
                      np.array([i["shield_barrier_estimate"] for i in infos.values()]),
                      env.unwrapped.poses.copy()))
    return trace


def test_multi_step_determinism_with_the_shield_on():
    a, b = _rollout(3), _rollout(3)
    assert len(a) == len(b) == 300
    for sa, sb in zip(a, b, strict=True):
        for xa, xb in zip(sa, sb, strict=True):
            np.testing.assert_array_equal(xa, xb)
    c = _rollout(4)
    assert not np.array_equal(a[-1][3], c[-1][3])


@pytest.mark.parametrize("mode", MODES)
def test_env_receives_exactly_action_filtered(mode):
    env = CCBFShield(EchoEnv(n=4, dt=0.01), mode=mode, gamma=1.0)
    env.reset()
    rng = np.random.default_rng(0)
    seen_nan = 0
    while env.agents:
        acts = {a: rng.uniform([-0.1, -2], [0.2, 2]) for a in env.agents}
        if rng.uniform() < 0.3:
            acts["robot_1"] = np.array([np.nan, 0.5])
            seen_nan += 1
        _, _, _, _, infos = env.step(acts)
        for a, info in infos.items():
            sent = info["shield_action_filtered"]
            np.testing.assert_array_equal(info["received"], sent)
            assert np.all(np.isfinite(sent))
            assert np.all(sent >= [0, -1]) and np.all(sent <= [0.1, 1])
            np.testing.assert_array_equal(info["shield_action_nominal"], acts[a])
    assert seen_nan > 0
    summary = env.last_episode
    assert summary["invalid_nominals"] == seen_nan
    assert summary["clipped"] > 0


def test_missing_protocol_is_refused():
    class Bare(EchoEnv):
        barrier = None

    bare = Bare()
    del bare.dynamics
    with pytest.raises(TypeError, match=r"lacks the protocol member\(s\) \['dynamics'\]"):
        CCBFShield(bare)


@pytest.mark.parametrize("mode", ["sampled", "continuous", "off"])
def test_infos_are_flat_and_numeric_with_the_same_keys_and_types_from_reset_on(mode):
    """What TorchRL's PettingZooWrapper and Tianshou stack: no nested dicts, no strings, no None."""
    import warnings

    from ccbf_marl import SHIELD_INFO_KEYS, STATUS_NAMES

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")           # (continuous mode at the default dt warns; not tested here)
        env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=5, max_cycles=12, link_drop=0.2), mode=mode)
        _, infos = env.reset(seed=0)
        seen = []
        rng = np.random.default_rng(0)
        while True:
            for info in infos.values():
                keys = {k: type(v) for k, v in info.items()}
                seen.append(keys)
                for key, kind in SHIELD_INFO_KEYS.items():
                    assert isinstance(info[key], kind), (key, type(info[key]))
                for key, value in info.items():
                    assert not isinstance(value, (dict, str, type(None))), (key, value)
                assert 0 <= info["shield_status"] < len(STATUS_NAMES)
                for key in ("shield_action_nominal", "shield_action_filtered"):
                    assert info[key].shape == (2,) and info[key].dtype == np.float64
            if not env.agents:
                break
            _, _, _, _, infos = env.step({a: rng.uniform([-0.05, -1.5], [0.15, 1.5]) for a in env.agents})
    assert all(s == seen[0] for s in seen)           # the same keys and types at reset and every step
    assert env.last_episode is not None and env.last_episode["steps"] == 12
    assert env.log.episodes == [{"episode": 0, **env.last_episode}]


def test_the_space_dicts_agree_with_the_space_methods():
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=4))
    obs, _ = env.reset(seed=0)
    for a in env.possible_agents:
        assert env.observation_spaces[a] == env.observation_space(a)
        assert env.action_spaces[a] == env.action_space(a)
        assert env.observation_spaces[a].contains(obs[a])
    assert env.observation_spaces["robot_0"].shape != env.unwrapped.observation_spaces["robot_0"].shape
