"""agents.TransferGoToGoal: the paper's §VI law (eqs. 28–32) from each robot's own pose and y_i."""

from __future__ import annotations

import numpy as np
import pytest

from agents import GoToGoal, TransferGoToGoal
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def _shield(mode="continuous", **kw):
    kw = {"preset": "paper_fig4", "dt": 0.01, "max_cycles": 3000, **kw}
    return CCBFShield(swarm_comm_v0.parallel_env(**kw), mode=mode, gamma=5.0, k_L=5.0)


def test_where_its_constraint_is_inactive_it_is_the_go_to_goal_law():
    env = _shield()
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    x = base.poses
    a, b = env.barrier.continuous_rows(x, env.core.y, env.gamma, env.core.n)
    k = 1.0 * (np.asarray(base.goal) - x[:, :2])
    inactive = np.einsum("ic,ic->i", a[:, :2], k) >= b     # k_i ∈ W_i: z_i = k_i (eq. 29)
    assert inactive.any()
    mine, theirs = TransferGoToGoal(env).act(obs), GoToGoal(env).act(obs)
    for i in np.flatnonzero(inactive):      # (GoToGoal reads the float32 observation, this law the pose)
        agent = env.possible_agents[i]
        np.testing.assert_allclose(mine[agent], theirs[agent], rtol=0, atol=1e-6)


def test_the_robot_in_range_slides_to_the_boundary_point_nearest_the_destination():
    env = _shield()
    policy = TransferGoToGoal(env)
    obs, _ = env.reset(seed=0)
    while env.agents:
        act = policy.act(obs)
        u = np.array([act[a] for a in env.agents])
        assert np.all(np.isfinite(u)) and np.all((u[:, 0] >= 0) & (u[:, 0] <= 0.1))
        assert np.all(np.abs(u[:, 1]) <= 1)
        obs, *_ = env.step(act)
        assert env.unwrapped.requirement_met()
    base = env.unwrapped
    p, o, g = base.poses[:, :2], np.asarray(base.base_station), np.asarray(base.goal)
    corner = o + base.comm_radius * (g - o) / np.linalg.norm(g - o)
    d = np.linalg.norm(p - corner, axis=1)
    assert d.min() < 1e-3                                # the anchor, at the boundary point
    assert np.sort(np.linalg.norm(p - g, axis=1))[-2] < 0.05   # the other seven at the destination


def test_it_needs_the_shield_and_unicycles():
    with pytest.raises(TypeError, match="CCBFShield"):
        TransferGoToGoal(swarm_comm_v0.parallel_env(preset="paper_fig4"))
    single = CCBFShield(swarm_comm_v0.parallel_env(dynamics="single_integrator"))
    with pytest.raises(TypeError, match="unicycle"):
        TransferGoToGoal(single)
