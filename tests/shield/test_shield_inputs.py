"""Bad input to the shield, the violation log and its files, and locality at the shield level."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from agents import AdversarialPolicy, GoToGoal
from ccbf_marl import CCBFShield, ConfigError
from ccbf_marl.solvers import STATUS_NAMES
from envs import swarm_comm_v0


@pytest.fixture
def env():
    e = CCBFShield(swarm_comm_v0.parallel_env(n_robots=4, max_cycles=30))
    e.reset(seed=0)
    return e


def ok_actions(env):
    return {a: np.array([0.05, 0.0]) for a in env.agents}


def test_step_before_reset_is_refused():
    e = CCBFShield(swarm_comm_v0.parallel_env(n_robots=2))
    with pytest.raises(RuntimeError, match="before reset"):
        e.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2)})


def test_unknown_agent(env):
    acts = ok_actions(env) | {"robot_9": np.zeros(2)}
    with pytest.raises(ValueError, match=r"unknown agent\(s\) \['robot_9'\]"):
        env.step(acts)


def test_missing_agent(env):
    acts = ok_actions(env)
    del acts["robot_2"]
    with pytest.raises(ValueError, match=r"no action for live agent\(s\) \['robot_2'\]"):
        env.step(acts)


@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 1)), 0.5, [0.1]])
def test_wrong_shape(env, bad):
    acts = ok_actions(env) | {"robot_1": bad}
    with pytest.raises(ValueError, match=r"action of robot_1 must have shape \(2,\)"):
        env.step(acts)


def test_non_numeric(env):
    acts = ok_actions(env) | {"robot_3": "fast"}
    with pytest.raises(ValueError, match="action of robot_3 must be numeric"):
        env.step(acts)


@pytest.mark.parametrize("bad", [np.array([None, 0.0], dtype=object), np.array(["0.05", "0.0"], dtype=object),
                                 ["0.05", 0.0], np.array([0.05 + 0j, 0.0]), [0.05 + 1j, 0.0],
                                 np.array([True, False]), [0.05, True], b"ab"])
def test_objects_strings_complex_and_bools_are_not_actions(env, bad):
    """numpy's float conversion parsed "0.05", made None NaN and dropped imaginary parts: all once
    passed with status ok. Each is refused, naming the agent, and nothing reaches the env."""
    acts = ok_actions(env) | {"robot_2": bad}
    poses = env.unwrapped.poses.copy()
    with pytest.raises(ValueError, match="CCBFShield: action of robot_2 must be numeric"):
        env.step(acts)
    np.testing.assert_array_equal(env.unwrapped.poses, poses)


def test_object_arrays_of_real_numbers_are_actions(env):
    acts = ok_actions(env) | {"robot_2": np.array([0.05, 0], dtype=object)}
    _, _, _, _, infos = env.step(acts)
    assert infos["robot_2"]["shield_status"] == STATUS_NAMES.index("ok")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite_nominal_is_a_recorded_fault_not_a_crash(env, value):
    acts = ok_actions(env) | {"robot_0": np.array([value, 0.2])}
    _, _, _, _, infos = env.step(acts)
    sh = infos["robot_0"]
    assert STATUS_NAMES[sh["shield_status"]] == "invalid_nominal"
    np.testing.assert_array_equal(sh["shield_action_filtered"], [0.0, 0.2])
    assert infos["robot_1"]["shield_status"] == STATUS_NAMES.index("ok")
    while env.agents:
        _, _, _, _, infos = env.step(ok_actions(env))
    assert env.last_episode["invalid_nominals"] == 1


@pytest.mark.parametrize("scale", [10.0, 1e30])
def test_out_of_bounds_is_clipped_then_filtered(env, scale):
    acts = ok_actions(env) | {"robot_2": np.array([0.1 * scale, -1.0 * scale])}
    _, _, _, _, infos = env.step(acts)
    sh = infos["robot_2"]
    assert STATUS_NAMES[sh["shield_status"]] == "clipped"
    assert 0.0 <= sh["shield_action_filtered"][0] <= 0.1 and sh["shield_action_filtered"][1] == -1.0


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"gamma": 0}, "gamma must be finite and > 0"),
    ({"k_L": -1}, "k_L must be finite and > 0"),
    ({"mode": "paper"}, "mode must be one of"),
    ({"solver": "gurobi"}, "solver must be one of"),
])
def test_bad_configuration(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        CCBFShield(swarm_comm_v0.parallel_env(), **kwargs)


def test_violation_log_records_and_writes(tmp_path):
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=5, max_cycles=200), mode="off")
    pol = AdversarialPolicy(env)
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, _, _, _, _infos = env.step(pol.act(obs))
    summary = env.last_episode
    rows = env.log.records()
    violation_steps = {r["step"] for r in rows if r["violation"]}
    assert len(violation_steps) == summary["violation_steps"] > 0
    assert all(r["barrier_true"] < 0 for r in rows if r["violation"])
    csv_rows = list(csv.DictReader(env.log.write(tmp_path / "log.csv").open()))
    jsonl_rows = [json.loads(line) for line in env.log.write(tmp_path / "log.jsonl").open()]
    assert len(csv_rows) == len(jsonl_rows) == len(rows)
    assert set(csv_rows[0]) == {"episode", "step", "robot", "barrier_true", "barrier_estimate", "status",
                                "intervened", "delta_u", "violation"}
    with pytest.raises(ValueError, match=r"must end in .csv or .jsonl, got '.*log.txt'"):
        env.log.write(tmp_path / "log.txt")


def test_summary_matches_the_per_step_infos():
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=6, max_cycles=250))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=1)
    inter, delta, bmin, steps = 0, 0.0, np.inf, 0
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        steps += 1
        inter += sum(i["shield_intervened"] for i in infos.values())
        delta += sum(i["shield_delta_u"] for i in infos.values())
        bmin = min(bmin, infos["robot_0"]["shield_barrier_true"])
    s = env.last_episode
    assert s["steps"] == steps == 250
    assert s["intervention_rate"] == pytest.approx(inter / (6 * steps)) and inter > 0
    assert s["mean_delta_u"] == pytest.approx(delta / (6 * steps))
    assert s["min_barrier"] == bmin


def test_shield_decision_is_local():
    """Changing far robots' consensus values and nominals leaves robot i's filtered action unchanged."""
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=30, max_cycles=100))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=0)
    for _ in range(40):
        obs, *_ = env.step(pol.act(obs))
    base = env.unwrapped
    edges = base.communication_edges()
    n = base.n_robots
    adj = np.zeros((n, n), bool)
    adj[edges[:, 0], edges[:, 1]] = adj[edges[:, 1], edges[:, 0]] = True
    u = np.stack([v for v in pol.act(obs).values()])
    y0 = env.core.consensus.y.copy()
    ref = env.core.decide(base.poses, edges, u).u
    rng = np.random.default_rng(0)
    for i in range(n):
        near = adj[i] | adj[adj[i]].any(axis=0) | (np.arange(n) == i)
        far = ~near
        if not far.any():
            continue
        env.core.consensus.y = y0.copy()
        env.core.consensus.y[far] += rng.normal(size=env.core.consensus.y[far].shape) * 0.1
        u2 = u.copy()
        u2[far] = rng.uniform([0, -1], [0.1, 1], size=(far.sum(), 2))
        np.testing.assert_array_equal(env.core.decide(base.poses, edges, u2).u[i], ref[i])
    env.core.consensus.y = y0
