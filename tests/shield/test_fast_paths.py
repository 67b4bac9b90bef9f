"""The shield's and the env's array twins give exactly what the plain dict API gives."""

from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.utils.wrappers import BaseParallelWrapper

from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def _episode(env, actions_for, steps):
    obs, infos = env.reset(seed=5)
    out = [obs, infos]
    for t in range(steps):
        if not env.agents:
            break
        out.extend(env.step(actions_for(t, env.agents)))
    return out


def _assert_same(a, b):
    assert type(a) is type(b)
    if isinstance(a, dict):
        assert list(a) == list(b)
        for k in a:
            _assert_same(a[k], b[k])
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b, strict=True):
            _assert_same(x, y)
    elif isinstance(a, np.ndarray):
        np.testing.assert_array_equal(a, b)
    else:
        assert a == b or (a != a and b != b)        # NaN == NaN here


@pytest.mark.parametrize("config", [{}, {"comm_model": "probability", "failures": {"robot_1": 20}}])
def test_shield_array_step_equals_the_dict_step(config):
    rng = np.random.default_rng(0)
    acts = rng.uniform([-0.02, -1.3], [0.12, 1.3], size=(60, 6, 2))
    acts[7, 2] = np.nan                                               # an invalid nominal on the way

    def actions_for(t, agents):
        return {a: acts[t, i] for i, a in enumerate(agents)}

    fast = CCBFShield(swarm_comm_v0.parallel_env(n_robots=6, max_cycles=50, **config))
    # a pass-through wrapper in between: the shield then takes the general dict path throughout
    slow = CCBFShield(BaseParallelWrapper(swarm_comm_v0.parallel_env(n_robots=6, max_cycles=50, **config)))
    assert fast._array_step and not slow._array_step
    a, b = _episode(fast, actions_for, 60), _episode(slow, actions_for, 60)
    _assert_same(a, b)
    assert fast.stats.summary() == slow.stats.summary()


def test_env_step_array_equals_step_and_checks_its_input():
    a, b = swarm_comm_v0.parallel_env(n_robots=5), swarm_comm_v0.parallel_env(n_robots=5)
    a.reset(seed=1)
    b.reset(seed=1)
    rng = np.random.default_rng(1)
    for _ in range(30):
        u = rng.uniform([0.0, -1.0], [0.1, 1.0], size=(5, 2))
        obs_a, *rest_a = a.step(dict(zip(a.agents, u, strict=True)))
        obs_b, *rest_b = b.step_array(u)
        np.testing.assert_array_equal(np.stack(list(obs_a.values())), obs_b)
        _assert_same(rest_a, rest_b)
    with pytest.raises(ValueError, match=r"shape \(5, 2\)"):
        b.step_array(np.zeros((4, 2)))
    with pytest.raises(ValueError, match="robot_3 is not finite"):
        b.step_array(np.where(np.arange(5)[:, None] == 3, np.inf, 0.0) + np.zeros((5, 2)))


def _away(env):
    """Each robot's nominal: full speed, turning away from the base station (the filter must act);
    now and then a NaN (invalid nominal)."""
    base = env.unwrapped
    p, o = base.poses, base.base_station
    err = (np.arctan2(p[:, 1] - o[1], p[:, 0] - o[0]) - p[:, 2] + np.pi) % (2 * np.pi) - np.pi
    u = np.stack([np.full(len(p), base.dynamics.v_max * 1.2), np.clip(3.0 * err, -1.5, 1.5)], axis=1)
    if base.num_moves % 9 == 4:
        u[base.num_moves % len(p), 0] = np.nan
    return {a: u[i].astype(np.float32) for i, a in enumerate(env.agents)}
