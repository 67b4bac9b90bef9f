"""Robot i's filtered action depends only on its own state, own y and its neighbours' messages."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import SingleIntegrator, Unicycle, or_constraint, probability_constraint
from ccbf_marl.barriers import GaussianLink
from ccbf_marl.consensus import mix, mixing_weights
from ccbf_marl.safety_filter import SafetyFilter

from .util import knn_edges, swarm_near

BARRIERS = [or_constraint((0, 0), 0.5), probability_constraint(GaussianLink((0, 0), 0.5), 0.1)]


@pytest.mark.parametrize("barrier", BARRIERS, ids=["or", "probability"])
@pytest.mark.parametrize("mode", ["sampled", "continuous"])
@pytest.mark.parametrize("dyn", [Unicycle(), SingleIntegrator(0.1)], ids=["unicycle", "single"])
def test_perturbing_a_non_neighbour_leaves_robot_i_unchanged(barrier, mode, dyn):
    rng = np.random.default_rng(0)
    n, dt = 30, 0.01
    x = swarm_near(rng, n, radius=0.5)
    edges = knn_edges(x[:, :2], 3)
    y = barrier.phi(x)
    f = SafetyFilter(barrier, dyn, n, gamma=1.0, dt=dt, mode=mode)
    u_nom = dyn.clip(rng.uniform(dyn.control_low, dyn.control_high, size=(n, 2)))[0]

    def decide(x, y):
        w = mix(y, edges, mixing_weights(edges, n, 5.0, dt))
        return f(x, w if mode == "sampled" else y, u_nom).u

    base = decide(x, y)
    # two hops away: neither i's neighbour nor a neighbour's neighbour (the weights use deg_j)
    adj = np.zeros((n, n), dtype=bool)
    adj[edges[:, 0], edges[:, 1]] = adj[edges[:, 1], edges[:, 0]] = True
    for i in range(n):
        near = adj[i] | (adj[adj[i]].any(axis=0)) | (np.arange(n) == i)
        far = np.flatnonzero(~near)
        if not far.size:
            continue
        x2, y2 = x.copy(), y.copy()
        x2[far, :2] += rng.normal(size=(far.size, 2))         # the graph is held fixed
        y2[far] += rng.normal(size=y2[far].shape)
        np.testing.assert_array_equal(decide(x2, y2)[i], base[i])
