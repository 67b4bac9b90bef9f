"""The compiled k-NN and edge kernels equal the numpy paths bit for bit (ties and range cuts included)."""

from __future__ import annotations

import numpy as np
import pytest

from envs.swarm_comm import graph_kernels
from envs.swarm_comm.graph import k_nearest

BACKENDS = ["python"] + (["auto"] if graph_kernels.HAVE_NUMBA else [])


def _numpy_edges(slots, mask):
    """The pair-code reference of edges_from_slots, written out here so it cannot take the kernel."""
    n = slots.shape[0]
    i = np.broadcast_to(np.arange(n)[:, None], slots.shape)[mask]
    j = slots[mask]
    code = np.unique(np.minimum(i, j).astype(np.int64) * n + np.maximum(i, j))
    return np.stack([code // n, code % n], axis=1)


@pytest.mark.parametrize("backend", BACKENDS)
def test_knn_kernel_equals_the_numpy_brute_force(backend):
    rng = np.random.default_rng(0)
    for trial in range(200 if backend == "auto" else 40):
        n, k, E = int(rng.integers(1, 40)), int(rng.integers(1, 5)), 3
        p = rng.uniform(-0.5, 0.5, (E, n, 2))
        if trial % 4 == 0:
            p = np.round(p * 4) / 4                            # exact ties and coincident robots
        cut = None if trial % 2 else 0.3
        slots, mask, rel = graph_kernels.knn_small(p, k, cut, backend=backend)
        for e in range(E):
            ref = k_nearest(p[e], k, cut, method="brute")
            np.testing.assert_array_equal(slots[e], ref.slots)
            np.testing.assert_array_equal(mask[e], ref.mask)
            np.testing.assert_array_equal(rel[e], ref.rel)
            got = graph_kernels.edges_small(slots[e][None], mask[e][None], backend=backend)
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
@pytest.mark.parametrize("backend", BACKENDS)
def test_grid_knn_and_large_edges_equal_the_numpy_paths(kind, backend):
    rng = np.random.default_rng(1)
    sizes = (65, 300, 2000) if backend == "auto" else (65, 120)
    for n in sizes:
        for k in (1, 3, 10):
            for cut in (None, 0.4):
                p = _large_swarm(rng, n, kind)
                ref = k_nearest(p, k, cut, method="brute")
                slots, mask, rel = graph_kernels.knn_grid(p, k, cut, backend=backend)
                np.testing.assert_array_equal(slots, ref.slots, err_msg=f"{kind} n={n} k={k} cut={cut}")
                np.testing.assert_array_equal(mask, ref.mask)
                np.testing.assert_array_equal(rel, ref.rel)
                got = graph_kernels.edges_large(ref.slots, ref.mask, backend=backend)
                np.testing.assert_array_equal(got, _numpy_edges(ref.slots, ref.mask))


@pytest.mark.skipif(not graph_kernels.HAVE_NUMBA, reason="no numba")
def test_auto_dispatch_takes_the_grid_above_brute_max_with_the_same_graph():
    from envs.swarm_comm.graph import BRUTE_MAX, edges_from_slots
    rng = np.random.default_rng(2)
    p = rng.uniform(-4.0, 4.0, (BRUTE_MAX + 200, 2))
    auto, tree = k_nearest(p, 6, None), k_nearest(p, 6, None, method="kdtree")
    np.testing.assert_array_equal(auto.slots, tree.slots)    # no ties in random reals: the tree agrees
    want = _numpy_edges(auto.slots, auto.mask)
    np.testing.assert_array_equal(edges_from_slots(auto.slots, auto.mask), want)
    with pytest.raises(ValueError, match="'grid'"):
        k_nearest(p, 6, None, method="octree")
