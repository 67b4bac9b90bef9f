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
