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
                      np.array([i["shield"]["barrier_estimate"] for i in infos.values()]),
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
            sent = info["shield"]["action_filtered"]
            np.testing.assert_array_equal(info["received"], sent)
            assert np.all(np.isfinite(sent))
            assert np.all(sent >= [0, -1]) and np.all(sent <= [0.1, 1])
            np.testing.assert_array_equal(info["shield"]["action_nominal"], acts[a])
    assert seen_nan > 0
    summary = infos["robot_0"]["shield"]["episode"]
    assert summary["invalid_nominals"] == seen_nan
    assert summary["clipped"] > 0


def test_missing_protocol_is_refused():
    class Bare(EchoEnv):
        barrier = None

    bare = Bare()
    del bare.dynamics
    with pytest.raises(TypeError, match=r"lacks the protocol member\(s\) \['dynamics'\]"):
        CCBFShield(bare)
