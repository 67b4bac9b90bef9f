"""The compiled k-NN and edge kernels (the numba backend's mirror) equal the numpy brute force, ties and
range cuts included."""

from __future__ import annotations

import numpy as np
import pytest

from envs.swarm_comm import graph_kernels
from envs.swarm_comm.graph import k_nearest

pytestmark = pytest.mark.skipif(not graph_kernels.HAVE_NUMBA, reason="the compiled mirror needs numba")


def _numpy_edges(slots, mask):
    """The pair-code reference of edges_from_slots, written out here so it cannot take the kernel."""
    n = slots.shape[0]
    i = np.broadcast_to(np.arange(n)[:, None], slots.shape)[mask]
    j = slots[mask]
    code = np.unique(np.minimum(i, j).astype(np.int64) * n + np.maximum(i, j))
    return np.stack([code // n, code % n], axis=1)


def test_knn_kernel_equals_the_numpy_brute_force():
    rng = np.random.default_rng(0)
    for trial in range(200):
        n, k, E = int(rng.integers(1, 40)), int(rng.integers(1, 5)), 3
        p = rng.uniform(-0.5, 0.5, (E, n, 2))
        if trial % 4 == 0:
            p = np.round(p * 4) / 4                            # exact ties and coincident robots
        cut = None if trial % 2 else 0.3
        slots, mask, rel = graph_kernels.knn_small(p, k, cut)      # slots index the stacked rows e·n + j
        every = []
        for e in range(E):
            ref = k_nearest(p[e], k, cut, method="brute")
            np.testing.assert_array_equal(slots[e] - e * n, ref.slots)
            np.testing.assert_array_equal(mask[e], ref.mask)
            np.testing.assert_array_equal(rel[e], ref.rel)
            every.append(_numpy_edges(ref.slots, ref.mask) + e * n)
        got = graph_kernels.edges_small(slots, mask)                # all swarms at once, stacked rows
        np.testing.assert_array_equal(got, np.concatenate(every).reshape(-1, 2))


def _swarm(rng, n, kind):
    """Positions of the kinds the grid must get exactly right."""
    if kind == "uniform":
        return rng.uniform(-3.0, 3.0, (n, 2))
    if kind == "disc":                                      # the env's spread: uniform in a disc
        r, t = 3.0 * np.sqrt(rng.uniform(size=n)), rng.uniform(0.0, 2.0 * np.pi, n)
        return np.column_stack([r * np.cos(t), r * np.sin(t)])
    if kind == "gathered":                                  # most at the goal, stragglers far out
        p = rng.normal(0.0, 0.05, (n, 2)) + 3.0
        p[: n // 10] = rng.uniform(-5.0, 5.0, (n // 10, 2))
        return p
    if kind == "duplicates":                                # every position held by ~3 robots
        return rng.uniform(-2.0, 2.0, (n // 3 + 1, 2))[rng.integers(0, n // 3 + 1, n)]
    if kind == "lattice":                                   # integer grid: exact distance ties everywhere
        return rng.integers(0, int(np.sqrt(n)) + 2, (n, 2)).astype(float)
    if kind == "line":                                      # a zero-area bounding box
        return np.column_stack([rng.uniform(-3.0, 3.0, n), np.full(n, 0.5)])
    if kind == "diagonal":
        t = rng.uniform(0.0, 4.0, n)
        return np.column_stack([t, 0.5 * t - 1.0])
    if kind == "offset":                                    # far from the origin, tiny spacing: rounding
        return 1.0e6 + rng.uniform(0.0, 1.0e-3, (n, 2))
    raise ValueError(kind)


KINDS = ["uniform", "disc", "gathered", "duplicates", "lattice", "line", "diagonal", "offset"]


@pytest.mark.parametrize("kind", KINDS)
def test_grid_equals_the_brute_force(kind):
    rng = np.random.default_rng(3)
    scale = 1e-4 if kind == "offset" else 1.0
    searched = 0
    for n, ks in ((65, (1, 6, 10)), (300, (1, 3, 10)), (2000, (4,))):
        p = _swarm(rng, n, kind)
        for k in ks:
            for cut in (None, 0.35 * scale):
                ref = k_nearest(p, k, cut, method="brute")
                found = graph_kernels.knn_grid(p, k, cut)
                if found is None:                           # too clumped: k_nearest takes the KD-tree
                    continue
                searched += 1
                msg = f"{kind} n={n} k={k} cut={cut}"
                np.testing.assert_array_equal(found[0], ref.slots, err_msg=msg)
                np.testing.assert_array_equal(found[1], ref.mask, err_msg=msg)
                np.testing.assert_array_equal(found[2], ref.rel, err_msg=msg)
    assert searched >= 10, f"the grid gave up on {kind}"


def test_a_clump_goes_to_the_kd_tree_with_the_same_graph():
    """A dense clump in a wide box takes the quantile grid (exact); robots stacked on a few points are too
    clumped for either grid, and k_nearest takes the KD-tree."""
    rng = np.random.default_rng(5)
    p = np.zeros((500, 2))
    p[:450] = rng.normal(0.0, 1e-3, (450, 2))               # 450 robots in one uniform cell of a wide box
    p[450:] = rng.uniform(-50.0, 50.0, (50, 2))
    found, brute = graph_kernels.knn_grid(p, 4, None), k_nearest(p, 4, None, method="brute")
    assert found is not None
    np.testing.assert_array_equal(found[0], brute.slots)
    stacked = rng.uniform(-1.0, 1.0, (4, 2))[rng.integers(0, 4, 500)]
    assert graph_kernels.knn_grid(stacked, 4, None) is None
    auto = k_nearest(stacked, 4, None, compiled=True)
    assert np.all(auto.slots != np.arange(500)[:, None]) and np.all(auto.mask)
    np.testing.assert_array_equal(auto.rel, 0.0)            # (equally near robots: any of them)


def test_auto_dispatch_takes_the_grid_above_brute_max_with_the_same_graph():
    from envs.swarm_comm.graph import BRUTE_MAX, edges_from_slots, edges_from_slots_batched, k_nearest_batched
    rng = np.random.default_rng(2)
    p = rng.uniform(-4.0, 4.0, (BRUTE_MAX + 200, 2))
    auto, tree = k_nearest(p, 6, None, compiled=True), k_nearest(p, 6, None, method="kdtree")
    np.testing.assert_array_equal(auto.slots, tree.slots)    # no ties in random reals: the tree agrees
    want = _numpy_edges(auto.slots, auto.mask)
    np.testing.assert_array_equal(edges_from_slots(auto.slots, auto.mask, compiled=True), want)
    np.testing.assert_array_equal(edges_from_slots(auto.slots, auto.mask), want)
    n = 20                                                   # stacked small swarms, compiled and numpy
    nb = k_nearest_batched(rng.uniform(-3.0, 3.0, (3, n, 2)), 4, 1.0, compiled=True)
    want = _numpy_edges(nb.slots, nb.mask)
    np.testing.assert_array_equal(edges_from_slots_batched(nb.slots, nb.mask, n, compiled=True), want)
    np.testing.assert_array_equal(edges_from_slots_batched(nb.slots, nb.mask, n), want)
    with pytest.raises(ValueError, match="'grid'"):
        k_nearest(p, 6, None, method="octree")
    p[5, 1] = np.nan                                        # like the KD-tree: finite positions only
    with pytest.raises(ValueError, match="finite"):
        graph_kernels.knn_grid(p, 3, None)
