"""Compiled k-nearest-neighbour selection for small swarms (numba, optional).

The numpy brute-force path of :mod:`envs.swarm_comm.graph` sorts a full ``(n, n)`` distance matrix;
for the small swarms of training (n ≤ 64, often thousands of copies) numpy's per-call overhead and the
sort dominate the env step. This loop selects the k nearest per robot directly, in the same order —
by ``(squared distance, index)``, the order of a stable argsort — with the same float operations, so
its output equals the numpy path bit for bit (``tests/envs/test_graph_kernels.py``).
"""

from __future__ import annotations

import numpy as np

try:
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None


def _knn(p, k, r2, slots, mask, rel):
    """``p`` ``(E, n, 2)``; fills ``slots`` (local indices), ``mask`` and ``rel`` ``(E, n, k[, 2])``.
    ``r2 < 0`` means no range cut. Slots past ``n − 1`` or beyond the range hold the robot itself."""
    E, n = p.shape[0], p.shape[1]
    k_eff = min(k, n - 1)
    best_d = np.empty(k_eff)
    best_j = np.empty(k_eff, dtype=np.int64)
    for e in range(E):
        for i in range(n):
            cnt = 0
            for j in range(n):
                if j == i:
                    continue
                dx = p[e, j, 0] - p[e, i, 0]
                dy = p[e, j, 1] - p[e, i, 1]
                d = dx * dx + dy * dy
                if cnt < k_eff:
                    pos = cnt
                    cnt += 1
                elif d < best_d[k_eff - 1]:   # strictly nearer: an equal distance keeps the lower index
                    pos = k_eff - 1
                else:
                    continue
                while pos > 0 and best_d[pos - 1] > d:
                    best_d[pos] = best_d[pos - 1]
                    best_j[pos] = best_j[pos - 1]
                    pos -= 1
                best_d[pos] = d
                best_j[pos] = j
            for s in range(k):
                if s < k_eff and (r2 < 0.0 or best_d[s] <= r2):
                    j = best_j[s]
                    slots[e, i, s] = j
                    mask[e, i, s] = True
                    rel[e, i, s, 0] = p[e, j, 0] - p[e, i, 0]
                    rel[e, i, s, 1] = p[e, j, 1] - p[e, i, 1]
                else:
                    slots[e, i, s] = i
                    mask[e, i, s] = False
                    rel[e, i, s, 0] = 0.0
                    rel[e, i, s, 1] = 0.0


def _edges(slots, mask, out):
    """Undirected edges of ``E`` stacked swarms from local ``slots``/``mask`` ``(E, n, k)`` into ``out``
    ``(E·n·k, 2)`` (stacked-row indices, ``i < j``, unique, lexicographic); returns how many."""
    E, n, k = slots.shape
    adj = np.zeros((n, n), dtype=np.bool_)
    m = 0
    for e in range(E):
        adj[:, :] = False
        for i in range(n):
            for s in range(k):
                if mask[e, i, s]:
                    j = slots[e, i, s]
                    adj[i, j] = True
                    adj[j, i] = True
        for i in range(n):
            for j in range(i + 1, n):
                if adj[i, j]:
                    out[m, 0] = e * n + i
                    out[m, 1] = e * n + j
                    m += 1
    return m


HAVE_NUMBA = numba is not None
if HAVE_NUMBA:
    _knn_jit = numba.njit(cache=True)(_knn)
    _edges_jit = numba.njit(cache=True)(_edges)


def edges_small(slots: np.ndarray, mask: np.ndarray, backend: str = "auto") -> np.ndarray:
    """``(E', 2)`` intp edges for local ``slots``/``mask`` ``(E, n, k)`` of stacked swarms."""
    E, n, k = slots.shape
    out = np.empty((E * n * k, 2), dtype=np.intp)
    run = _edges_jit if (HAVE_NUMBA and backend == "auto") else _edges
    m = run(np.ascontiguousarray(slots, dtype=np.int64), np.ascontiguousarray(mask), out)
    return out[:m]


def knn_small(p: np.ndarray, k: int, neighbour_range: float | None, backend: str = "auto"):
    """``(slots (E, n, k) local int64, mask (E, n, k), rel (E, n, k, 2))`` for ``p`` ``(E, n, 2)``."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    E, n, _ = p.shape
    slots = np.empty((E, n, k), dtype=np.int64)
    mask = np.empty((E, n, k), dtype=np.bool_)
    rel = np.empty((E, n, k, 2))
    r2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    run = _knn_jit if (HAVE_NUMBA and backend == "auto") else _knn
    run(p, int(k), r2, slots, mask, rel)
    return slots, mask, rel
