"""The k-nearest-neighbour communication graph of ``swarm_comm_v0``."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl.consensus import degrees
from envs import swarm_comm_v0
from envs.swarm_comm import graph_kernels
from envs.swarm_comm.graph import edges_from_slots, k_nearest


def _check_edges(edges: np.ndarray, n: int) -> None:
    assert edges.dtype == np.intp and edges.ndim == 2 and edges.shape[1] == 2
    assert np.all(edges[:, 0] < edges[:, 1]), "i < j"
    assert np.all((edges >= 0) & (edges < n))
    assert len(np.unique(edges, axis=0)) == len(edges), "unique"
    if len(edges) > 1:
        order = np.lexsort((edges[:, 1], edges[:, 0]))
        np.testing.assert_array_equal(order, np.arange(len(edges)), "lexicographically sorted")


@pytest.mark.parametrize("n", [1, 2, 3, 4, 8, 65, 300])
@pytest.mark.parametrize("k", [1, 3, 5])
def test_graph_symmetric_unique_and_degree(n, k):
    p = np.random.default_rng(n * 10 + k).uniform(-1, 1, (n, 2))
    nb = k_nearest(p, k)
    edges = edges_from_slots(nb.slots, nb.mask)
    _check_edges(edges, n)
    adj = np.zeros((n, n), dtype=bool)
    adj[edges[:, 0], edges[:, 1]] = True
    adj |= adj.T
    # the union of both directions: j among i's k nearest ⟹ edge
    for i in range(n):
        for j in nb.slots[i][nb.mask[i]]:
            assert adj[i, j] and j != i
    assert np.all(degrees(edges, n) >= min(k, n - 1))
    assert nb.mask.sum(axis=1).tolist() == [min(k, n - 1)] * n
    # padding slots hold the robot's own index
    own = np.broadcast_to(np.arange(n)[:, None], nb.slots.shape)
    np.testing.assert_array_equal(nb.slots[~nb.mask], own[~nb.mask])


@pytest.mark.parametrize("n", [10, 200])
def test_slots_are_the_k_nearest_nearest_first(n):
    p = np.random.default_rng(1).uniform(-1, 1, (n, 2))
    k = 4
    nb = k_nearest(p, k)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_array_equal(nb.slots, np.argsort(d, axis=1, kind="stable")[:, :k])
    np.testing.assert_allclose(nb.rel, p[nb.slots] - p[:, None, :])


@pytest.mark.parametrize("rng_range", [None, 0.15])
def test_brute_and_kdtree_identical(rng_range):
    p = np.random.default_rng(3).uniform(-1, 1, (200, 2))
    a = k_nearest(p, 3, rng_range, method="brute")
    b = k_nearest(p, 3, rng_range, method="kdtree")
    np.testing.assert_array_equal(a.slots, b.slots)
    np.testing.assert_array_equal(a.mask, b.mask)
    np.testing.assert_array_equal(a.rel, b.rel)
    np.testing.assert_array_equal(edges_from_slots(a.slots, a.mask), edges_from_slots(b.slots, b.mask))


def test_coincident_robots_kdtree():
    """Exact ties at distance 0: the same robots on both paths (by index); never the robot itself."""
    p = np.zeros((100, 2))
    p[50:] = 1.0
    tree, brute = k_nearest(p, 3, method="kdtree"), k_nearest(p, 3, method="brute")
    assert np.all(tree.slots != np.arange(100)[:, None])
    assert np.all(tree.mask)
    np.testing.assert_array_equal(tree.slots, brute.slots)
    np.testing.assert_array_equal(tree.rel, 0.0)


def _tie_heavy():
    g = np.arange(12) * 0.04 - 0.22
    x, y = np.meshgrid(g, g)
    rng = np.random.default_rng(5)
    return {"lattice": np.c_[x.ravel(), y.ravel()],                       # 4 equal neighbours everywhere
            "coincident groups": np.repeat(rng.uniform(-1, 1, (30, 2)), 5, axis=0),   # ties past k + spare
            "line": np.c_[np.arange(100) * 0.1, np.zeros(100)],           # left and right tie
            "rings": np.concatenate([np.c_[np.cos(t), np.sin(t)] * r for r in (0.2, 0.4, 0.6)
                                     for t in [np.linspace(0, 2 * np.pi, 30, endpoint=False)]])}


@pytest.mark.parametrize("case", ["lattice", "coincident groups", "line", "rings"])
@pytest.mark.parametrize(("k", "rng_range"), [(3, None), (4, 0.05), (8, None)])
def test_every_k_nn_path_breaks_exact_ties_by_index(case, k, rng_range):
    """Above BRUTE_MAX the reference's KD-tree broke exact ties as it found them, and the compiled grid by
    index: from a lattice start (n = 100) the two backends built different graphs and ended 0.24 m apart.
    Brute force, tree and grid now pick the same robots."""
    p = _tie_heavy()[case]
    brute = k_nearest(p, k, rng_range, method="brute")
    paths = {"kdtree": k_nearest(p, k, rng_range, method="kdtree")}
    if graph_kernels.HAVE_NUMBA:
        paths["grid"] = k_nearest(p, k, rng_range, method="grid", compiled=True)
    for name, nb in paths.items():
        for field in ("slots", "mask", "rel"):
            np.testing.assert_array_equal(getattr(nb, field), getattr(brute, field),
                                          err_msg=f"{name} {field}")


def test_neighbour_range_cuts_long_links():
    p = np.array([[0.0, 0.0], [0.1, 0.0], [1.0, 0.0], [1.05, 0.0]])
    nb = k_nearest(p, 2, neighbour_range=0.2)
    edges = edges_from_slots(nb.slots, nb.mask)
    np.testing.assert_array_equal(edges, [[0, 1], [2, 3]])
    assert nb.mask.tolist() == [[True, False]] * 4
    np.testing.assert_array_equal(nb.rel[~nb.mask], 0.0)


def test_env_graph_matches_observation_and_scales_to_1000():
    env = swarm_comm_v0.parallel_env(n_robots=1000, neighbours=3)
    obs, _ = env.reset(seed=0)
    for _ in range(3):
        obs, *_ = env.step({a: env.action_space(a).high for a in env.agents})
    edges = env.communication_edges()
    _check_edges(edges, 1000)
    assert np.all(degrees(edges, 1000) >= 3)
    nb = k_nearest(env.poses[:, :2], 3, method="brute")
    np.testing.assert_array_equal(env.neighbour_slots, nb.slots)
    mask_obs = np.stack([obs[a] for a in env.agents])[:, 7 + 6:]
    np.testing.assert_array_equal(mask_obs, env.neighbour_mask.astype(np.float32))


def test_large_edges_equal_np_unique_for_any_slots():
    rng = np.random.default_rng(6)
    for _ in range(100):                                    # arbitrary slots: self-loops, repeats, masks
        n, k = int(rng.integers(65, 400)), int(rng.integers(0, 9))
        slots, mask = rng.integers(0, n, (n, k)), rng.uniform(size=(n, k)) < 0.7
        got = edges_from_slots(slots, mask)
        i = np.broadcast_to(np.arange(n)[:, None], slots.shape)[mask]     # np.unique of the pair codes
        code = np.unique(np.minimum(i, slots[mask]).astype(np.int64) * n + np.maximum(i, slots[mask]))
        want = np.stack([code // n, code % n], axis=1)
        assert got.dtype == np.intp
        np.testing.assert_array_equal(got, want)
