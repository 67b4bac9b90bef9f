"""``graph="knn_connected"``: the fewest shortest bridges; it cures the split-swarm liveness failure."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from agents import GoToGoal
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0
from envs.swarm_comm.batched import BatchedSwarmComm
from envs.swarm_comm.graph import connect_components, edges_from_slots, k_nearest


def components(n, edges):
    g = coo_matrix((np.ones(len(edges)), (edges[:, 0], edges[:, 1])), shape=(n, n))
    return connected_components(g, directed=False)[0]


def two_clusters():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(4, 2)) * 0.05
    b = rng.normal(size=(4, 2)) * 0.05 + [1.0, 0.0]
    return np.vstack([a, b])


def test_bridges_the_nearest_pair_and_only_that():
    p = two_clusters()
    nb = k_nearest(p, 3)
    knn = edges_from_slots(nb.slots, nb.mask)
    assert components(8, knn) == 2
    joined = connect_components(p, knn)
    assert components(8, joined) == 1 and len(joined) == len(knn) + 1
    new = {tuple(e) for e in joined.tolist()} - {tuple(e) for e in knn.tolist()}
    (i, j), = new
    d = np.linalg.norm(p[:4, None] - p[None, 4:], axis=2)
    assert d[i, j - 4] == d.min()
    assert np.all(joined[:, 0] < joined[:, 1]) and len(np.unique(joined, axis=0)) == len(joined)


def test_a_bridge_longer_than_the_range_is_not_added():
    p = two_clusters()
    nb = k_nearest(p, 3, neighbour_range=0.5)
    knn = edges_from_slots(nb.slots, nb.mask)
    np.testing.assert_array_equal(connect_components(p, knn, neighbour_range=0.5), knn)


def run(graph, seed=4):
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, graph=graph))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=seed)
    while env.agents:
        obs, _, _, _, _infos = env.step(pol.act(obs))
    base = env.unwrapped
    at_goal = int((np.linalg.norm(base.poses[:, :2] - base.goal, axis=1) <= base.config.goal_radius).sum())
    return at_goal, env.last_episode["violation_steps"]


def test_connected_graph_cures_the_split_swarm():
    """Seed 4: the 3-NN graph splits into two groups of 4 and the group in the disc holds back."""
    assert run("knn") == (4, 0)
    assert run("knn_connected") == (7, 0)


def test_batched_world_connects_each_copy_like_the_env():
    b = BatchedSwarmComm(3, n_robots=8, graph="knn_connected")
    b.reset(seed=2)
    split = np.column_stack([two_clusters(), np.zeros(8)])
    b.set_poses(np.vstack([split, b.poses[8:]]))
    edges = b.communication_edges()
    for e in range(3):
        env = swarm_comm_v0.parallel_env(n_robots=8, graph="knn_connected")
        env.reset(seed=0)
        env.poses = b.poses[e * 8:(e + 1) * 8]
        sel = edges[(edges[:, 0] >= e * 8) & (edges[:, 0] < (e + 1) * 8)] - e * 8
        np.testing.assert_array_equal(sel, env.communication_edges())
        assert components(8, sel) == 1


def test_unknown_graph_is_refused():
    with pytest.raises(ValueError, match="graph must be one of"):
        swarm_comm_v0.parallel_env(graph="complete")
