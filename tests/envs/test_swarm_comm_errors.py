"""Bad input to ``swarm_comm_v0``: configuration and actions get errors that name the culprit."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl.errors import ConfigError
from envs import swarm_comm_v0
from envs.swarm_comm.config import SwarmCommConfig, make_config


def test_unknown_keyword_is_a_type_error_naming_it():
    msg = r"swarm_comm_v0: unknown config keyword\(s\) \['bogus', 'foo'\]; valid: \['n_robots'"
    with pytest.raises(TypeError, match=msg):
        swarm_comm_v0.parallel_env(foo=1, bogus=2)
    with pytest.raises(TypeError, match="foo"):
        swarm_comm_v0.env(foo=1)


@pytest.mark.parametrize(("kw", "pattern"), [
    (dict(n_robots=0), r"n_robots must be an integer >= 1, got 0"),
    (dict(n_robots=2.5), r"n_robots must be an integer >= 1, got 2.5"),
    (dict(n_robots=True), r"n_robots must be an integer >= 1, got True"),
    (dict(neighbours=0), r"neighbours must be an integer >= 1, got 0"),
    (dict(max_cycles=0), r"max_cycles must be an integer >= 1, got 0"),
    (dict(comm_radius=0.0), r"comm_radius must be finite and > 0, got 0.0"),
    (dict(comm_radius=-1.0), r"comm_radius must be finite and > 0, got -1.0"),
    (dict(dt=0), r"dt must be finite and > 0, got 0"),
    (dict(dt=float("nan")), r"dt must be finite and > 0, got nan"),
    (dict(goal_radius=-0.1), r"goal_radius must be finite and > 0, got -0.1"),
    (dict(v_max=0.0), r"v_max must be finite and > 0, got 0.0"),
    (dict(w_max=-1.0), r"w_max must be finite and > 0, got -1.0"),
    (dict(speed=0.0), r"speed must be finite and > 0, got 0.0"),
    (dict(neighbour_range=0.0), r"neighbour_range must be finite and > 0, got 0.0"),
    (dict(min_success=0.0), r"min_success must lie in the open interval \(0, 1\), got 0.0"),
    (dict(min_success=1.0), r"min_success must lie in the open interval \(0, 1\), got 1.0"),
    (dict(p_max=1.0), r"p_max must lie in the open interval \(0, 1\), got 1.0"),
    (dict(p_max=0.0), r"p_max must lie in the open interval \(0, 1\), got 0.0"),
    (dict(comm_model="cone"), r"comm_model must be one of \('disk', 'probability'\), got 'cone'"),
    (dict(dynamics="car"), r"dynamics must be one of \('unicycle', 'single_integrator'\), got 'car'"),
    (dict(render_mode="ansi"), r"render_mode must be one of \('human', 'rgb_array'\), got 'ansi'"),
    (dict(preset="fig5"), r"preset must be one of \('paper_fig4',\), got 'fig5'"),
    (dict(start_radius=0.5), r"start_radius must be < comm_radius = 0.5 .* got 0.5"),
    (dict(goal=(1.0, float("inf"))), r"goal must be a finite \(x, y\) pair"),
    (dict(margin=0.5), r"margin must lie in \[0, 0.01\), got 0.5"),
    (dict(n_robots=1, comm_model="probability", min_success=0.7), r"start outside the safe set"),
])
def test_invalid_values_are_value_errors_naming_field_range_and_value(kw, pattern):
    with pytest.raises(ConfigError, match=pattern):
        swarm_comm_v0.parallel_env(**kw)
    assert issubclass(ConfigError, ValueError)


def test_preset_and_overrides():
    cfg = make_config(preset="paper_fig4")
    assert (cfg.n_robots, cfg.neighbours, cfg.dynamics, cfg.v_max, cfg.w_max, cfg.comm_model) == (
        8, 3, "unicycle", 0.1, 1.0, "disk")
    assert make_config(preset="paper_fig4", n_robots=12).n_robots == 12
    env = swarm_comm_v0.parallel_env(preset="paper_fig4")
    np.testing.assert_array_equal(env.action_space("robot_0").low, [0.0, -1.0])
    np.testing.assert_allclose(env.action_space("robot_0").high, [0.1, 1.0], rtol=1e-7)


def test_config_object_is_frozen_and_accepted():
    cfg = SwarmCommConfig(n_robots=4)
    with pytest.raises(AttributeError):
        cfg.n_robots = 5
    env = swarm_comm_v0.raw_env(cfg, dt=0.1)
    assert env.n_robots == 4 and env.dt == 0.1 and env.config.dt == 0.1


@pytest.fixture
def env():
    e = swarm_comm_v0.parallel_env(n_robots=3)
    e.reset(seed=0)
    return e


def _ok(env):
    return {a: np.array([0.05, 0.0]) for a in env.agents}


def test_step_before_reset():
    e = swarm_comm_v0.parallel_env()
    with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
        e.step({})


def test_step_after_the_end():
    e = swarm_comm_v0.parallel_env(n_robots=2, max_cycles=2)
    e.reset(seed=0)
    e.step(_ok(e))
    e.step(_ok(e))
    assert e.agents == []
    with pytest.raises(RuntimeError, match=r"after the episode ended .* call reset\(\) first"):
        e.step({})


def test_unknown_agent_key(env):
    acts = _ok(env) | {"robot_7": np.zeros(2)}
    with pytest.raises(ValueError, match=r"unknown or finished agent\(s\) \['robot_7'\]"):
        env.step(acts)


def test_missing_agent(env):
    acts = _ok(env)
    del acts["robot_1"]
    with pytest.raises(ValueError, match=r"no action for live agent\(s\) \['robot_1'\]"):
        env.step(acts)


@pytest.mark.parametrize(("bad", "shape"), [(np.zeros(3), r"\(3,\)"), (np.zeros((1, 2)), r"\(1, 2\)"),
                                            (0.1, r"\(\)")])
def test_wrong_shape(env, bad, shape):
    acts = _ok(env)
    acts["robot_2"] = bad
    with pytest.raises(ValueError, match=rf"action of robot_2 must have shape \(2,\), got shape {shape}"):
        env.step(acts)


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_non_finite_action(env, bad):
    acts = _ok(env)
    acts["robot_1"] = np.array([0.05, bad])
    with pytest.raises(ValueError, match=rf"action of robot_1 is not finite: \[0.05, {bad}\]"):
        env.step(acts)


def test_bad_action_does_not_change_state(env):
    p0 = env.poses.copy()
    acts = _ok(env)
    acts["robot_0"] = np.array([np.nan, 0.0])
    with pytest.raises(ValueError):
        env.step(acts)
    np.testing.assert_array_equal(env.poses, p0)
    assert env.num_moves == 0


def test_poses_before_reset():
    with pytest.raises(RuntimeError, match=r"call reset\(\) first"):
        _ = swarm_comm_v0.parallel_env().poses
