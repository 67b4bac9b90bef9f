"""Helpers for the library-only tests (no env): a brute-force k-NN graph and random swarms."""

from __future__ import annotations

import numpy as np


def knn_edges(p: np.ndarray, k: int) -> np.ndarray:
    """Undirected k-nearest-neighbour edges (union of both directions), i < j, unique."""
    n = len(p)
    if n < 2:
        return np.zeros((0, 2), dtype=np.intp)
    d = ((p[:, None] - p[None]) ** 2).sum(-1)
    np.fill_diagonal(d, np.inf)
    k = min(k, n - 1)
    idx = np.argsort(d, axis=1, kind="stable")[:, :k]
    i = np.repeat(np.arange(n), k)
    j = idx.ravel()
    return np.unique(np.stack([np.minimum(i, j), np.maximum(i, j)], axis=1), axis=0).astype(np.intp)


def random_graph(rng: np.random.Generator, n: int, p: float = 0.3) -> np.ndarray:
    """An Erdős–Rényi graph as an edge array."""
    i, j = np.triu_indices(n, 1)
    keep = rng.uniform(size=i.size) < p
    return np.stack([i[keep], j[keep]], axis=1).astype(np.intp)


def swarm_near(rng: np.random.Generator, n: int, center=(0.0, 0.0), radius: float = 0.3) -> np.ndarray:
    """Poses uniform in a disc about ``center`` with uniform headings."""
    r = radius * np.sqrt(rng.uniform(size=n))
    a = rng.uniform(0, 2 * np.pi, n)
    x = np.empty((n, 3))
    x[:, 0] = center[0] + r * np.cos(a)
    x[:, 1] = center[1] + r * np.sin(a)
    x[:, 2] = rng.uniform(-np.pi, np.pi, n)
    return x


def go_to_goal(x: np.ndarray, goal, v_max: float = 0.1, w_max: float = 1.0, k_w: float = 2.0) -> np.ndarray:
    """Plain unicycle go-to-goal (for library tests; the real heuristic lives in agents)."""
    rel = np.asarray(goal) - x[:, :2]
    h = np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], axis=1)
    ang = np.arctan2(h[:, 0] * rel[:, 1] - h[:, 1] * rel[:, 0], (h * rel).sum(1))
    return np.stack([np.clip((h * rel).sum(1), 0, v_max), np.clip(k_w * ang, -w_max, w_max)], axis=1)
