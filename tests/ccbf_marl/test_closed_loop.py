"""Closed-loop runs with the library alone (no env): the outcome of the paper's Figs. 2 and 4."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import SingleIntegrator, Unicycle, or_constraint
from ccbf_marl.consensus import ConsensusFilter
from ccbf_marl.safety_filter import SafetyFilter

from .util import go_to_goal, knn_edges, swarm_near

GOAL = np.array([1.2, 0.0])


def run(dyn, mode="sampled", n=8, dt=0.05, steps=700, seed=0):
    barrier = or_constraint((0, 0), 0.5)
    x = swarm_near(np.random.default_rng(seed), n, radius=0.3)
    cf = ConsensusFilter(barrier, k_L=5.0, dt=dt)
    cf.reset(x)
    sf = SafetyFilter(barrier, dyn, n, gamma=5.0, dt=dt, mode=mode)
    min_b = np.inf
    for _ in range(steps):
        u = go_to_goal(x, GOAL) if isinstance(dyn, Unicycle) else np.clip(GOAL - x[:, :2], -1, 1)
        w = cf.mix(knn_edges(x[:, :2], 3))
        res = sf(x, w if mode != "continuous" else cf.y, u, cf.phi)
        assert not np.any(res.status >= 2)
        x = dyn.step(x, res.u, dt)
        cf.update(x)
        min_b = min(min_b, barrier.value(x))
    return x, min_b


@pytest.mark.parametrize("dyn", [SingleIntegrator(0.1), Unicycle()], ids=["fig2_single", "fig4_unicycle"])
def test_one_robot_stays_the_others_reach_the_goal(dyn):
    x, min_b = run(dyn)
    assert min_b >= 0.0
    in_range = np.linalg.norm(x[:, :2], axis=1) <= 0.5
    at_goal = np.linalg.norm(x[:, :2] - GOAL, axis=1) <= 0.15
    assert in_range.sum() == 1
    assert at_goal.sum() == 7


def test_without_the_shield_the_link_breaks():
    x, min_b = run(Unicycle(), mode="off")
    assert min_b < 0.0
    assert np.all(np.linalg.norm(x[:, :2] - GOAL, axis=1) <= 0.15)
