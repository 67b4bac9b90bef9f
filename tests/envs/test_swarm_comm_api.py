"""PettingZoo conformance of ``swarm_comm_v0``: API tests with warnings as errors, max cycles, render."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from envs import swarm_comm_v0

MATRIX = [(n, comm, dyn) for n in (1, 2, 8, 50) for comm in ("disk", "probability")
          for dyn in ("unicycle", "single_integrator")]


@pytest.mark.parametrize(("n", "comm", "dyn"), MATRIX)
def test_parallel_api(n, comm, dyn):
    env = swarm_comm_v0.parallel_env(n_robots=n, comm_model=comm, dynamics=dyn)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        parallel_api_test(env, num_cycles=60)


@pytest.mark.parametrize(("n", "comm", "dyn"), MATRIX)
def test_aec_api(n, comm, dyn):
    env = parallel_to_aec(swarm_comm_v0.parallel_env(n_robots=n, comm_model=comm, dynamics=dyn,
                                                     max_cycles=40))
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        api_test(env, num_cycles=40)


def test_factories():
    par = swarm_comm_v0.parallel_env()
    assert isinstance(par, swarm_comm_v0.raw_env)
    aec = swarm_comm_v0.env(n_robots=3)
    assert isinstance(aec.unwrapped, swarm_comm_v0.raw_env)
    assert aec.unwrapped.n_robots == 3
    assert par.metadata["name"] == "swarm_comm_v0"


def test_max_cycles():
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        max_cycles_test(swarm_comm_v0)


def test_max_cycles_attribute_is_read_at_step_time():
    env = swarm_comm_v0.parallel_env(max_cycles=100)
    env.max_cycles = 3
    env.reset(seed=0)
    for t in range(3):
        _, _, term, trunc, _ = env.step({a: env.action_space(a).low for a in env.agents})
        assert not any(term.values())
        assert all(trunc.values()) == (t == 2)
    assert env.agents == []


def _frames(env, count=4):
    env.reset(seed=1)
    frames = [env.render()]
    for _ in range(count - 1):
        for _ in range(5):
            env.step({a: env.action_space(a).high for a in env.agents})
        frames.append(env.render())
    return frames


@pytest.mark.parametrize("comm", ["disk", "probability"])
def test_render_rgb_array(comm):
    env = swarm_comm_v0.parallel_env(render_mode="rgb_array", comm_model=comm)
    frames = _frames(env)
    for f in frames:
        assert isinstance(f, np.ndarray) and f.dtype == np.uint8 and f.ndim == 3 and f.shape[2] == 3
        assert f.shape == frames[0].shape
    assert not np.array_equal(frames[0], frames[-1]), "frames must change as the robots move"
    # the base-station circle is red: some strongly red pixels exist
    red = (frames[0][..., 0] > 200) & (frames[0][..., 1] < 80) & (frames[0][..., 2] < 80)
    assert red.any()
    env.close()


def test_render_rgb_array_through_aec():
    env = swarm_comm_v0.env(render_mode="rgb_array", n_robots=4)
    env.reset(seed=0)
    frame = env.render()
    assert frame.dtype == np.uint8 and frame.shape[2] == 3
    env.close()


def test_render_without_mode_returns_none():
    env = swarm_comm_v0.parallel_env()
    env.reset(seed=0)
    assert env.render() is None
    env.close()


def test_render_human_headless(monkeypatch):
    """``human`` mode draws with pyplot and returns None; on a headless Agg backend the pause is a no-op."""
    import matplotlib.pyplot as plt

    monkeypatch.setattr(plt, "pause", lambda _t: None)
    env = swarm_comm_v0.parallel_env(render_mode="human", n_robots=3)
    env.reset(seed=0)
    assert env.render() is None
    env.step({a: env.action_space(a).high for a in env.agents})
    assert env.render() is None
    env.close()
