"""The consensus filter (15): mixing weights, exact sum conservation, convergence, errors."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import ConfigError, or_constraint, probability_constraint
from ccbf_marl.barriers import GaussianLink
from ccbf_marl.consensus import ConsensusFilter, degrees, mix, mixing_weights

from .util import knn_edges, random_graph, swarm_near


def mixing_matrix(edges, n, eps):
    W = np.eye(n)
    for (i, j), e in zip(edges, eps, strict=True):
        W[i, j] += e
        W[j, i] += e
        W[i, i] -= e
        W[j, j] -= e
    return W


@pytest.mark.parametrize(("k_L", "dt"), [(5.0, 0.02), (20.0, 0.1), (1000.0, 1.0)])
def test_mixing_matrix_is_symmetric_nonnegative_doubly_stochastic(k_L, dt):
    rng = np.random.default_rng(0)
    for _ in range(20):
        n = int(rng.integers(2, 40))
        edges = random_graph(rng, n, rng.uniform(0.05, 1.0))
        eps = mixing_weights(edges, n, k_L, dt)
        W = mixing_matrix(edges, n, eps)
        np.testing.assert_allclose(W, W.T)
        assert W.min() >= 0.0
        np.testing.assert_allclose(W.sum(axis=1), 1.0, atol=1e-12)
        y = rng.normal(size=(n, 2, 1))
        np.testing.assert_allclose(mix(y, edges, eps).reshape(n, -1), W @ y.reshape(n, -1), atol=1e-12)


def test_weights_are_the_paper_euler_step_when_small():
    rng = np.random.default_rng(1)
    edges = knn_edges(rng.normal(size=(20, 2)), 3)
    deg = degrees(edges, 20)
    eps = mixing_weights(edges, 20, 10.0, 0.02)
    small = (1 + np.maximum(deg[edges[:, 0]], deg[edges[:, 1]])) * 0.2 <= 1
    assert small.any() and not small.all()
    np.testing.assert_allclose(eps[small], 0.2)
    assert np.all(eps[~small] < 0.2)


def test_sum_conservation_over_random_switching_graphs():
    """Σ_i y_i = Σ_i φ_i(x_i) to 1e-12 relative over 10⁴ random steps."""
    rng = np.random.default_rng(2)
    barrier = probability_constraint(GaussianLink((0, 0), 0.5), 0.1)
    n = 12
    x = swarm_near(rng, n, radius=0.6)
    cf = ConsensusFilter(barrier, k_L=20.0, dt=0.1)
    cf.reset(x)
    for _ in range(10_000):
        edges = random_graph(rng, n, rng.uniform(0, 0.6))
        mask = rng.uniform(size=len(edges)) < 0.8
        cf.mix(edges, mask)
        x = x.copy()
        x[:, :2] += rng.normal(size=(n, 2)) * 0.02
        y = cf.update(x)
        phi = barrier.phi(x)
        scale = np.abs(phi).sum() + np.abs(y).sum()
        assert abs(y.sum() - phi.sum()) <= 1e-12 * scale


def test_consensus_tracks_the_average_on_a_connected_graph():
    rng = np.random.default_rng(3)
    barrier = or_constraint((0, 0), 1.0)
    x = swarm_near(rng, 10, radius=0.9)
    cf = ConsensusFilter(barrier, k_L=5.0, dt=0.05)
    cf.reset(x)
    edges = knn_edges(x[:, :2], 3)
    for _ in range(2000):
        cf.mix(edges)
        cf.update(x)
    np.testing.assert_allclose(cf.y[:, 0, 0], barrier.phi(x)[:, 0, 0].mean(), atol=1e-10)


def test_errors_are_clear():
    cf = ConsensusFilter(or_constraint((0, 0), 1.0), 5.0, 0.05)
    with pytest.raises(RuntimeError, match="before reset"):
        cf.mix(np.zeros((0, 2), dtype=int))
    cf.reset(np.zeros((3, 3)))
    with pytest.raises(RuntimeError, match="before mix"):
        cf.update(np.zeros((3, 3)))
    with pytest.raises(ConfigError, match="0 <= i < j < n=3"):
        cf.mix(np.array([[1, 0]]))
    with pytest.raises(ConfigError, match="edge_mask must have shape"):
        cf.mix(np.array([[0, 1]]), np.array([True, False]))
    with pytest.raises(ConfigError, match="k_L must be finite and > 0"):
        ConsensusFilter(or_constraint((0, 0), 1.0), 0.0, 0.05)
