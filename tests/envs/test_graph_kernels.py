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
        slots, mask, rel = graph_kernels.knn_small(p, k, cut)
        for e in range(E):
            ref = k_nearest(p[e], k, cut, method="brute")
            np.testing.assert_array_equal(slots[e], ref.slots)
            np.testing.assert_array_equal(mask[e], ref.mask)
            np.testing.assert_array_equal(rel[e], ref.rel)
            got = graph_kernels.edges_small(slots[e][None], mask[e][None])
            np.testing.assert_array_equal(got, _numpy_edges(ref.slots, ref.mask))


def _large_swarm(rng, n, kind):
    if kind == "uniform":
        return rng.uniform(-3.0, 3.0, (n, 2))
    if kind == "ties":                                      # integer grid: many exactly equal distances
        return np.round(rng.uniform(-3.0, 3.0, (n, 2)) * 2.0) / 2.0
    if kind == "line":                                      # a zero-area bounding box
        return np.column_stack([rng.uniform(-3.0, 3.0, n), np.full(n, 0.5)])
    p = rng.normal(0.0, 0.01, (n, 2))                       # clustered, a third coincident
    p[: n // 3] = p[0]
    p[-3:] += 50.0                                          # and a far outlier group (a sparse grid)
    return p


@pytest.mark.parametrize("kind", ["uniform", "ties", "line", "clustered"])
def test_grid_knn_and_large_edges_equal_the_numpy_paths(kind):
    rng = np.random.default_rng(1)
    for n in (65, 300, 2000):
        for k in (1, 3, 10):
            for cut in (None, 0.4):
                p = _large_swarm(rng, n, kind)
                ref = k_nearest(p, k, cut, method="brute")
                slots, mask, rel = graph_kernels.knn_grid(p, k, cut, lines="quantile")
                np.testing.assert_array_equal(slots, ref.slots, err_msg=f"{kind} n={n} k={k} cut={cut}")
                np.testing.assert_array_equal(mask, ref.mask)
                np.testing.assert_array_equal(rel, ref.rel)
                got = graph_kernels.edges_large(ref.slots, ref.mask)
                np.testing.assert_array_equal(got, _numpy_edges(ref.slots, ref.mask))


def test_auto_dispatch_takes_the_grid_above_brute_max_with_the_same_graph():
    from envs.swarm_comm.graph import BRUTE_MAX, edges_from_slots
    rng = np.random.default_rng(2)
    p = rng.uniform(-4.0, 4.0, (BRUTE_MAX + 200, 2))
    auto, tree = k_nearest(p, 6, None, compiled=True), k_nearest(p, 6, None, method="kdtree")
    np.testing.assert_array_equal(auto.slots, tree.slots)    # no ties in random reals: the tree agrees
    want = _numpy_edges(auto.slots, auto.mask)
    np.testing.assert_array_equal(edges_from_slots(auto.slots, auto.mask, compiled=True), want)
    np.testing.assert_array_equal(edges_from_slots(auto.slots, auto.mask), want)
    with pytest.raises(ValueError, match="'grid'"):
        k_nearest(p, 6, None, method="octree")


def _swarm(rng, n, kind):
    """Positions of the kinds the grid must get exactly right (and that pick each of its paths)."""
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
    if kind == "diagonal":                                  # a line no grid can balance: the KD-tree
        t = rng.uniform(0.0, 4.0, n)
        return np.column_stack([t, 0.5 * t - 1.0])
    if kind == "stacked":                                   # all on four points: ties beyond any margin
        return rng.uniform(-1.0, 1.0, (4, 2))[rng.integers(0, 4, n)]
    if kind == "offset":                                    # far from the origin, tiny spacing: rounding
        return 1.0e6 + rng.uniform(0.0, 1.0e-3, (n, 2))
    raise ValueError(kind)


def _assert_brute(p, k, cut, **kw):
    ref = k_nearest(p, k, cut, method="brute")
    found = graph_kernels.knn_grid(p, k, cut, **kw)
    if found is None:        # too unbalanced for a grid (auto only): k_nearest takes the KD-tree then
        assert kw.get("lines", "auto") == "auto"
        return ref
    slots, mask, rel = found
    msg = f"n={len(p)} k={k} cut={cut} {kw}"
    np.testing.assert_array_equal(slots, ref.slots, err_msg=msg)
    np.testing.assert_array_equal(mask, ref.mask, err_msg=msg)
    np.testing.assert_array_equal(rel, ref.rel, err_msg=msg)
    return ref


KINDS = ["disc", "gathered", "duplicates", "lattice", "diagonal", "offset"]


@pytest.mark.parametrize("kind", KINDS)
def test_grid_equals_the_brute_force_on_many_swarms(kind):
    rng = np.random.default_rng(3)
    scale = 1e-4 if kind == "offset" else 1.0
    for n, ks, seeds in ((65, (1, 6, 10), 4), (100, (1, 6, 10), 3), (500, (1, 6, 10), 2), (2000, (6,), 1)):
        for _ in range(seeds):
            p = _swarm(rng, n, kind)
            for k in ks:
                for cut in (None, 0.35 * scale):
                    ref = _assert_brute(p, k, cut)
                    got = graph_kernels.edges_large(ref.slots, ref.mask)
                    np.testing.assert_array_equal(got, _numpy_edges(ref.slots, ref.mask))


@pytest.mark.parametrize("lines", ["uniform", "quantile"])
def test_every_grid_path_is_exact_when_forced(lines):
    rng = np.random.default_rng(4)
    for kind in [*KINDS, "stacked"]:
        for n, k in ((70, 6), (300, 1), (300, 10), (66, 70)):   # the last: n − 1 < k, padded slots
            p = _swarm(rng, n, kind)
            for cut in (None, 0.5):
                _assert_brute(p, k, cut, lines=lines)
    with pytest.raises(ValueError, match="'quantile'"):
        graph_kernels.knn_grid(p, 3, None, lines="octree")
    p[5, 1] = np.nan                                        # like the KD-tree: finite positions only
    with pytest.raises(ValueError, match="finite"):
        graph_kernels.knn_grid(p, 3, None)


def test_the_grid_rebuilds_for_clusters_and_gives_up_on_long_lines():
    """``auto`` keeps the uniform lines for an even spread, takes quantile lines for a gathered swarm and
    gives up (the KD-tree) on a long diagonal line: the kernel reports a grid's load (vs uniform spread)
    when it exceeds the given balance, and searches otherwise (returns −1)."""
    rng = np.random.default_rng(5)
    k, ppc = 6, graph_kernels.GRID_PPC[0] + graph_kernels.GRID_PPC[1] * 6

    def load(p, mode):
        out = (np.empty((len(p), k), np.int64), np.empty((len(p), k), bool), np.empty((len(p), k, 2)))
        return graph_kernels._knn_grid(p, k, -1.0, ppc, mode, 0.0, *out)

    disc, gathered = _swarm(rng, 1000, "disc"), _swarm(rng, 1000, "gathered")
    assert load(disc, 0) < graph_kernels.GRID_REBUILD
    assert load(gathered, 0) > graph_kernels.GRID_GIVE_UP > graph_kernels.GRID_REBUILD > load(gathered, 1)
    line = _swarm(rng, 60000, "diagonal")                 # load grows like √n along a line
    assert min(load(line, 0), load(line, 1)) > graph_kernels.GRID_GIVE_UP


def test_large_edges_equal_np_unique_for_any_slots():
    from envs.swarm_comm.graph import BRUTE_MAX, edges_from_slots, edges_from_slots_batched, k_nearest_batched
    rng = np.random.default_rng(6)
    for _ in range(100):                                    # arbitrary slots: self-loops, repeats, masks
        n, k = int(rng.integers(1, 400)), int(rng.integers(0, 9))
        slots, mask = rng.integers(0, n, (n, k)), rng.uniform(size=(n, k)) < 0.7
        got = graph_kernels.edges_large(slots, mask)
        assert got.dtype == np.intp
        np.testing.assert_array_equal(got, _numpy_edges(slots, mask))
    n = BRUTE_MAX + 36                                      # stacked swarms above BRUTE_MAX
    nb = k_nearest_batched(rng.uniform(-3.0, 3.0, (3, n, 2)), 6, 1.0)
    want = _numpy_edges(nb.slots, nb.mask)
    np.testing.assert_array_equal(edges_from_slots_batched(nb.slots, nb.mask, n, compiled=True), want)
    np.testing.assert_array_equal(edges_from_slots(nb.slots, nb.mask, compiled=True), want)
    with pytest.raises(ValueError, match="slots must lie"):
        graph_kernels.edges_large(np.full((80, 2), 80), np.ones((80, 2), dtype=bool))
