"""Imperfect communication and robot failures (issue: reliability), env and shield together."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from agents import AdversarialPolicy, GoToGoal
from ccbf_marl import CCBFShield, ConfigError, GuaranteeWarning
from envs import swarm_comm_v0

from .test_shield_safety import requirement_met


def run(policy_cls=AdversarialPolicy, n=8, comm_model="disk", seed=0, exchange="handshake", steps=300,
        **faults):
    inner = swarm_comm_v0.parallel_env(n_robots=n, comm_model=comm_model, max_cycles=steps, **faults)
    env = CCBFShield(inner, exchange=exchange)
    pol = policy_cls(env)
    pol.reset(seed)
    obs, _ = env.reset(seed=seed)
    broken, sum_err = 0, 0.0
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        broken += infos["robot_0"]["cost"] > 0
        live = env.core.live
        y = env.core.y[live].sum()
        phi = env.barrier.phi(env.unwrapped.poses)[live].sum()
        sum_err = max(sum_err, abs(y - phi) / (1.0 + abs(phi)))
    return broken, env.last_episode, sum_err, env


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
@pytest.mark.parametrize("p", [0.1, 0.3, 0.5])
def test_symmetric_link_drops_keep_the_guarantee(p, comm_model):
    for seed in range(2):
        broken, summary, sum_err, _ = run(comm_model=comm_model, seed=seed, link_drop=p)
        assert broken == 0 and summary["fallbacks"] == 0
        assert summary["links_lost"] > 0
        assert sum_err < 1e-12


def test_every_lost_link_and_message_age_is_in_the_info():
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=6, link_drop=0.4, message_delay=2, max_cycles=30))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=1)
    per_robot = 0
    ages = []
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        per_robot += sum(i["shield_links_lost"] for i in infos.values())
        ages.append(infos["robot_0"]["shield_message_age"])
    assert per_robot == env.last_episode["links_lost"] > 0
    assert ages[:3] == [0, 1, 2] and set(ages[2:]) == {2}


def test_one_sided_drops_break_the_naive_exchange_not_the_handshake():
    with pytest.warns(GuaranteeWarning, match="the requirement is broken under the shield"):
        naive = [run(seed=s, exchange="naive", link_drop=0.3, link_drop_mode="one_sided") for s in range(3)]
    shake = [run(seed=s, exchange="handshake", link_drop=0.3, link_drop_mode="one_sided") for s in range(3)]
    assert sum(r[0] for r in naive) > 0                      # the test has teeth: the sum drifts and ...
    assert max(r[2] for r in naive) > 1e-3                   # ... the requirement breaks
    assert sum(r[0] for r in shake) == 0 and max(r[2] for r in shake) < 1e-12
    assert all(r[1]["fallbacks"] == 0 for r in shake)


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_message_noise_keeps_the_sum_with_the_handshake(comm_model):
    with warnings.catch_warnings():
        # noise can push one robot's value below its threshold (the sum stays exact with the handshake,
        # but the mixed value is no longer a convex combination): such fallbacks are counted, not hidden
        warnings.simplefilter("ignore", GuaranteeWarning)
        _, _, err_shake, _ = run(comm_model=comm_model, message_noise=1e-3)
        _, _, err_naive, _ = run(comm_model=comm_model, message_noise=1e-3, exchange="naive")
    assert err_shake < 1e-12 < 1e-6 < err_naive


@pytest.mark.parametrize("delay", [1, 2, 3, 5])
def test_delayed_messages_keep_the_sum_and_stay_stable(delay):
    broken, _, sum_err, env = run(message_delay=delay)
    assert sum_err < 1e-12
    assert np.all(np.isfinite(env.core.y)) and np.abs(env.core.y).max() < 1.0   # no delayed-consensus blow-up
    assert broken == 0  # disk model: Φ is linear, so the aggregate condition survives stale mixing


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_robot_failure_restores_the_survivors_invariant(comm_model):
    broken, summary, sum_err, env = run(GoToGoal, comm_model=comm_model, steps=500, failures={"robot_3": 50})
    base = env.unwrapped
    assert summary["failures"] == 1 and summary["recovery_steps"] is not None
    assert base.failed.tolist() == [i == 3 for i in range(8)]
    assert sum_err < 1e-12 and broken == 0
    assert env.core.n == 7 and not env.core.live[3]


def test_failed_robot_stops_is_flagged_and_stops_counting():
    env = swarm_comm_v0.parallel_env(n_robots=3, failures={"robot_1": 2}, max_cycles=10)
    obs, infos = env.reset(seed=0)
    space = env.observation_space("robot_1")
    assert space.shape == (7 + 3 * 3 + 1,) and obs["robot_1"][-1] == 0.0
    act = {a: np.array([0.1, 0.5]) for a in env.agents}
    for t in range(6):
        before = env.poses[1].copy()
        obs, _, _, _, infos = env.step(act)
        assert space.contains(obs["robot_1"])
        if t >= 2:
            np.testing.assert_array_equal(env.poses[1], before)        # a failed robot does not move
            assert infos["robot_1"]["failed"] and obs["robot_1"][-1] == 1.0
            edges = env.communication_edges()
            assert not np.any(edges == 1)                              # nor communicate
    live = np.array([True, False, True])
    assert env.barrier_value() == pytest.approx(env.barrier.value(env.poses[live]))
    assert set(env.agents) == {"robot_0", "robot_1", "robot_2"}       # the agent set stays fixed


def test_fault_sampling_is_seeded():
    def drops(seed):
        env = swarm_comm_v0.parallel_env(n_robots=8, link_drop=0.3, link_drop_mode="one_sided",
                                         failure_rate=0.01)
        env.reset(seed=seed)
        out = []
        for _ in range(50):
            env.step({a: np.array([0.05, 0.2]) for a in env.agents})
            out.append(env.link_status().copy())
            out.append(env.failed)
        return out
    a, b, c = drops(1), drops(1), drops(2)
    assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert not all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, c, strict=True))


@pytest.mark.parametrize(("kw", "match"), [
    ({"link_drop": 1.0}, r"link_drop must be a probability in \[0, 1\), got 1.0"),
    ({"link_drop": -0.1}, "link_drop must be a probability"),
    ({"failure_rate": 2}, "failure_rate must be a probability"),
    ({"link_drop_mode": "sometimes"}, "link_drop_mode must be one of"),
    ({"message_delay": -1}, "message_delay must be an integer >= 0"),
    ({"message_noise": float("nan")}, "message_noise must be a finite number >= 0"),
    ({"failures": {"robot_9": 3}}, r"failures: unknown agent 'robot_9'"),
    ({"failures": {"robot_1": -3}}, r"failures\['robot_1'\] must be an integer >= 0"),
    ({"failures": [1, 2]}, "failures must be a dict"),
])
def test_fault_configuration_errors(kw, match):
    with pytest.raises(ConfigError, match=match):
        swarm_comm_v0.parallel_env(n_robots=4, **kw)


def test_exchange_is_validated():
    with pytest.raises(ConfigError, match="exchange must be one of"):
        CCBFShield(swarm_comm_v0.parallel_env(), exchange="gossip")


def test_no_faults_means_no_change():
    """A fault-free config draws nothing extra: identical to the default env step for step."""
    def trace(**kw):
        env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=6, max_cycles=100, **kw))
        pol = GoToGoal(env)
        obs, _ = env.reset(seed=5)
        while env.agents:
            obs, *_ = env.step(pol.act(obs))
        return env.unwrapped.poses.copy()
    np.testing.assert_array_equal(trace(), trace(link_drop=0.0, message_delay=0, failure_rate=0.0))


def test_requirement_judged_from_poses_agrees_with_cost_under_faults():
    _, _, _, env = run(link_drop=0.5)
    assert requirement_met(env) == (env.unwrapped.requirement_met())
