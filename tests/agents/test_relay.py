"""``RelayGoToGoal``: the rear robot turns back as the swarm's link when the swarm is near the edge of
the safe set, so on the probability model more robots reach the goal than under GoToGoal; and the
residual policy that starts from it."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3 import PPO

from agents import GoToGoal, RelayGoToGoal, SB3Policy, SwarmVecEnv
from agents.residual import ResidualPolicy
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def shielded(comm_model="probability", n=8):
    return CCBFShield(swarm_comm_v0.parallel_env(n_robots=n, comm_model=comm_model), mode="sampled")


def episode(policy_class, seed, comm_model="probability"):
    """(robots at the goal at the end, violation steps) of one shielded episode."""
    env = shielded(comm_model)
    policy = policy_class(env)
    obs, _ = env.reset(seed=seed)
    violations = 0
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs))
        violations += infos["robot_0"]["cost"] > 0
    return sum(i["at_goal"] for i in infos.values()), violations


@pytest.mark.parametrize("seed", [1000, 1002])
def test_on_the_probability_model_the_relay_frees_more_robots_than_gotogoal(seed):
    relay, relay_violations = episode(RelayGoToGoal, seed)
    goto, goto_violations = episode(GoToGoal, seed)
    assert relay_violations == goto_violations == 0
    assert relay > goto and relay >= 6          # (one relay held back; GoToGoal's shield held 2–4)


def test_on_the_disk_model_one_robot_stays_and_the_others_reach_the_goal():
    at_goal, violations = episode(RelayGoToGoal, 1000, "disk")
    assert violations == 0 and at_goal == 7


def rows(env):
    """Observation rows of the shielded env (its layout), to edit into hand-made situations."""
    obs, _ = env.reset(seed=0)
    return np.stack(list(obs.values())).astype(np.float64)


def test_only_the_rear_robot_with_a_link_turns_back_and_only_near_the_edge():
    env = shielded()
    relay = RelayGoToGoal(env)
    o = rows(env)[:3].copy()
    col, k = relay.estimate_column, relay.neighbours
    o[:, 7:7 + 2 * k] = 0.0
    o[:, 7 + 2 * k:7 + 3 * k] = 0.0
    o[:, 4:6] = [[-0.5, 0.0], [-0.9, 0.0], [-1.2, 0.0]]     # the base 0.5, 0.9 and 1.2 m behind each
    o[0, 7:9], o[0, 7 + 2 * k] = [0.4, 0.0], 1.0              # robot 0 sees robot 1 (farther from the base)
    o[1, 7:9], o[1, 7 + 2 * k] = [-0.4, 0.0], 1.0             # robot 1 sees robot 0 (nearer): not the rear
    o[:, 6] = [0.3, 0.05, 0.005]                              # links: robot 2's is below min_link
    o[:, col] = 0.01                                          # the swarm near the edge of the safe set
    np.testing.assert_array_equal(relay.relays(o), [True, False, False])
    u = relay.act_array(o)
    assert u[0, 1] == pytest.approx(1.0) and u[0, 0] == 0.0   # the base is behind it: turn, no speed
    np.testing.assert_array_equal(u[1:], GoToGoal(env).act_array(o[1:]))
    o[:, col] = relay.hold_below                              # estimate at the threshold: nobody relays
    assert not relay.relays(o).any()
    np.testing.assert_array_equal(relay.act_array(o), GoToGoal(env).act_array(o))


def test_it_needs_the_shield_or_the_layout_and_finite_thresholds():
    with pytest.raises(TypeError, match="CCBFShield"):
        RelayGoToGoal(swarm_comm_v0.parallel_env(n_robots=3))
    with pytest.raises(ValueError, match="hold_below"):
        RelayGoToGoal(shielded(), hold_below=float("nan"))
    space = swarm_comm_v0.parallel_env(n_robots=3).action_space("robot_0")
    assert RelayGoToGoal(space, estimate_column=17, neighbours=3).estimate_column == 17


def test_the_untrained_relay_residual_policy_is_the_relay_and_loads_back(tmp_path):
    env = shielded()
    venv = SwarmVecEnv(n_envs=1, shield="sampled", seed=0, n_robots=8, comm_model="probability")
    assert venv.estimate_column == env.estimate_column == RelayGoToGoal(env).estimate_column
    o, _ = env.reset(seed=3)
    o, _, _, _, infos = env.step({a: np.array([0.1, 0.0]) for a in env.agents})
    for a in env.agents:                # that column is the robot's own estimate (float32 in the row)
        assert o[a][env.estimate_column] == np.float32(infos[a]["shield_barrier_estimate"])
    kwargs = {"gate_radius": 0.15, "base": "relay",
              "base_kwargs": {"estimate_column": venv.estimate_column, "neighbours": 3}}
    model = PPO(ResidualPolicy, venv, seed=0, device="cpu", policy_kwargs=kwargs)
    relay, obs, seen = RelayGoToGoal(env), [], 0
    o, _ = env.reset(seed=1000)
    while env.agents:                  # a whole episode: the relay turns back on some of these rows
        rows_ = np.stack(list(o.values())).astype(np.float32)
        obs.append(rows_)
        seen += relay.relays(rows_.astype(np.float64)).sum()
        o, *_ = env.step(relay.act(o))
    obs = np.concatenate(obs)
    assert seen > 0
    expected = relay.act_array(obs.astype(np.float64))
    np.testing.assert_allclose(SB3Policy(model, env=env).act_array(obs), expected, atol=1e-6)
    model.save(tmp_path / "relay.zip")
    loaded = SB3Policy.load(tmp_path / "relay.zip", env=env)
    assert loaded.model.policy.base == "relay"
    np.testing.assert_allclose(loaded.act_array(obs), expected, atol=1e-6)


def test_a_residual_policy_refuses_an_unknown_base():
    venv = SwarmVecEnv(n_envs=1, shield="sampled", seed=0, n_robots=8)
    with pytest.raises(ValueError, match="base must be one of"):
        PPO(ResidualPolicy, venv, device="cpu", policy_kwargs={"base": "transfer"})
