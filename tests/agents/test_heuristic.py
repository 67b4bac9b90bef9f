"""``GoToGoal`` solves the task, and the shield turns it into the paper's Fig. 4 outcome."""

from __future__ import annotations

import numpy as np
import pytest

from agents import GoToGoal
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def final_state(mode, seed, n=8, max_cycles=500):
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=n, comm_model="disk", max_cycles=max_cycles),
                     mode=mode)
    policy = GoToGoal(env)
    policy.reset(seed)
    obs, _ = env.reset(seed=seed)
    violations = 0
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs))
        violations += infos["robot_0"]["cost"] > 0
    base = env.unwrapped
    at_goal = np.linalg.norm(base.poses[:, :2] - base.goal, axis=1) <= base.config.goal_radius
    in_range = np.linalg.norm(base.poses[:, :2] - base.base_station, axis=1) <= base.comm_radius
    return at_goal, in_range, violations, base


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_without_the_shield_every_robot_reaches_the_goal_and_the_base_link_is_lost(seed):
    at_goal, in_range, violations, base = final_state("off", seed)
    assert at_goal.all()
    assert not in_range.any() and not base.requirement_met()
    assert violations > 0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_with_the_sampled_shield_one_robot_stays_and_the_others_reach_the_goal(seed):
    """The paper's Fig. 4 outcome (disk model, n = 8): the base link is never lost."""
    at_goal, in_range, violations, base = final_state("sampled", seed)
    assert violations == 0 and base.requirement_met()
    assert in_range.sum() == 1
    assert at_goal.sum() == 7 and not (at_goal & in_range).any()


def test_goto_ignores_the_base_station():
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=3))
    obs, _ = env.reset(seed=0)
    moved = {a: o.copy() for a, o in obs.items()}
    for o in moved.values():
        o[4:7] = [5.0, -5.0, 0.0]     # base station elsewhere, link lost
    pol = GoToGoal(env)
    a, b = pol.act(obs), pol.act(moved)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
