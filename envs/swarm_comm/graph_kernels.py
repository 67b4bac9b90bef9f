"""Compiled k-nearest-neighbour selection and edge extraction: the numba backend's mirror (docs/design.md §4)
of :func:`envs.swarm_comm.graph.k_nearest` and :func:`~envs.swarm_comm.graph.edges_from_slots_batched`
(one large swarm's edges are numpy's: :func:`~envs.swarm_comm.graph.edges_from_slots`).

Both searches select each robot's k nearest by the key ``(squared distance, index)``, the order of the
reference's stable argsort, with the reference's distance formula (each loop writes its insertion out;
:func:`_fill`):

* :func:`knn_small` (n ≤ ``BRUTE_MAX`` = 64, often thousands of copies in training): every pair;
  :func:`edges_small` reads the undirected union off an adjacency matrix.
* :func:`knn_grid` (one large swarm): a cell grid over the bounding box (uniform lines, or the
  coordinates' quantiles for a clumped swarm), searched in square rings of cells around the robot's own
  until the k-th distance is inside the searched block. Why hand-written: at n = 1000 it is faster than
  SciPy's cKDTree (``scripts/bench_speed.py`` prints both), and the shielded n = 1000 step has a
  millisecond in all. A swarm so clumped that a cell of both grids holds more than
  ``GRID_GIVE_UP`` times the mean gets ``None``, and the caller takes the KD-tree.

``tests/envs/test_graph_kernels.py`` holds both to the numpy brute force, ties and range cuts included.
"""

from __future__ import annotations

import math

import numpy as np

from ccbf_marl import threads

try:
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

GRID_PPC = 2.0        # mean robots per grid cell
GRID_GIVE_UP = 32.0   # a cell with more than this × GRID_PPC robots: too clumped for a grid (the KD-tree)
SLACK = 1e-9          # relative: what the block's edge distance gives up for the rounding of the distances


def _fill(p, i, k, cnt, r2, best_d, best_j, slots, mask, rel, row0):
    """Robot i's slots (as rows ``row0 + j`` of the caller's stack) from its top ``cnt`` candidates: beyond
    the range (``r2 ≥ 0``) or past them the slot holds the robot itself, masked, with a zero offset."""
    for s in range(k):
        if s < cnt and (r2 < 0.0 or best_d[s] <= r2):
            j = best_j[s]
            slots[i, s] = row0 + j
            mask[i, s] = True
            rel[i, s, 0] = p[j, 0] - p[i, 0]
            rel[i, s, 1] = p[j, 1] - p[i, 1]
        else:
            slots[i, s] = row0 + i
            mask[i, s] = False
            rel[i, s, 0] = 0.0
            rel[i, s, 1] = 0.0


def _knn(p, k, r2, e0, slots, mask, rel):
    """``p`` ``(E, n, 2)``, swarms ``e0…e0 + E − 1`` of a stack; fills ``slots`` (stacked-row indices
    ``e·n + j``), ``mask`` and ``rel`` ``(E, n, k[, 2])`` by brute force. ``r2 < 0`` means no range cut."""
    E, n = p.shape[0], p.shape[1]
    k_eff = min(k, n - 1)
    best_d = np.empty(max(k_eff, 1))
    best_j = np.empty(max(k_eff, 1), dtype=np.int64)
    for e in range(E):
        pe = p[e]
        for i in range(n):
            xi, yi = pe[i, 0], pe[i, 1]
            cnt = 0
            for j in range(n):
                if j == i:
                    continue
                dx = pe[j, 0] - xi
                dy = pe[j, 1] - yi
                d = dx * dx + dy * dy
                # the insertion of _ring_search for candidates in increasing j (an equal distance keeps
                # the lower index), which needs no index comparison
                if cnt < k_eff:
                    pos = cnt
                    cnt += 1
                elif d < best_d[k_eff - 1]:
                    pos = k_eff - 1
                else:
                    continue
                while pos > 0 and best_d[pos - 1] > d:
                    best_d[pos] = best_d[pos - 1]
                    best_j[pos] = best_j[pos - 1]
                    pos -= 1
                best_d[pos] = d
                best_j[pos] = j
            _fill(pe, i, k, cnt, r2, best_d, best_j, slots[e], mask[e], rel[e], (e0 + e) * n)


def _knn_blocks(blocks, p, k, r2, e0, slots, mask, rel):
    """:func:`_knn` on ``blocks`` contiguous blocks of swarms, one per thread (:mod:`ccbf_marl.threads`)."""
    size = -(-p.shape[0] // blocks)
    for b in numba.prange(blocks):
        r = slice(b * size, (b + 1) * size)
        _knn(p[r], k, r2, e0 + b * size, slots[r], mask[r], rel[r])


def _edges(slots, mask, out):
    """Undirected edges of ``E`` stacked swarms from ``slots``/``mask`` ``(E, n, k)`` (stacked-row indices)
    into ``out`` ``(E·n·k, 2)`` (stacked-row indices, ``i < j``, unique, lexicographic); returns how many."""
    E, n, k = slots.shape
    adj = np.zeros((n, n), dtype=np.bool_)
    m = 0
    for e in range(E):
        adj[:, :] = False
        for i in range(n):
            for s in range(k):
                if mask[e, i, s]:
                    j = slots[e, i, s] - e * n
                    adj[i, j] = True
                    adj[j, i] = True
        for i in range(n):
            for j in range(i + 1, n):
                if adj[i, j]:
                    out[m, 0] = e * n + i
                    out[m, 1] = e * n + j
                    m += 1
    return m


def _lines(v, g, quantile):
    """``g + 1`` grid lines over the values ``v``: uniform over their range, or at their quantiles (for a
    clumped swarm); the outer two at ∓inf, so every value falls in a cell."""
    lines = np.empty(g + 1)
    if quantile:
        srt = np.sort(v)
        for c in range(1, g):
            lines[c] = srt[(c * len(v)) // g]
    else:
        lo, width = v.min(), (v.max() - v.min()) / g
        for c in range(1, g):
            lines[c] = lo + c * width
    lines[0], lines[g] = -math.inf, math.inf
    return lines


def _grid(p, ppc, give_up):
    """The grid of the ring search (module docstring): ``(gx, gy, bx, by, cell, start, items)`` with uniform
    lines, or quantile lines where a uniform cell holds more than ``give_up·ppc`` robots; ``gx = 0`` where
    both do."""
    n = p.shape[0]
    wx, wy = p[:, 0].max() - p[:, 0].min(), p[:, 1].max() - p[:, 1].min()
    area = max(wx * wy, max(wx, wy) ** 2 / n)              # (a swarm on a line has no area)
    h = math.sqrt(area * ppc / n) if area > 0.0 else 1.0
    gx, gy = min(int(wx / h) + 1, 2 * n), min(int(wy / h) + 1, 2 * n)
    cell = np.empty(n, dtype=np.int64)
    for quantile in (False, True):
        bx, by = _lines(p[:, 0], gx, quantile), _lines(p[:, 1], gy, quantile)
        count = np.zeros(gx * gy + 1, dtype=np.int64)
        for i in range(n):   # (by comparisons with the lines themselves, so the bounds below are exact)
            cx, cy = np.searchsorted(bx, p[i, 0], "right") - 1, np.searchsorted(by, p[i, 1], "right") - 1
            cell[i] = cy * gx + cx
            count[cell[i] + 1] += 1
        if count.max() <= give_up * ppc:
            break
    else:
        gx = 0
    start = np.cumsum(count)                               # robots of cell c: items[start[c]:start[c + 1]]
    items = np.empty(n, dtype=np.int64)
    fill = start[:-1].copy()
    for i in range(n):
        items[fill[cell[i]]] = i
        fill[cell[i]] += 1
    return gx, gy, bx, by, cell, start, items


def _ring_search(lo, hi, p, k, r2, gx, gy, bx, by, cell, start, items, slots, mask, rel):
    """Robots ``lo…hi − 1``: search the rings of cells around each robot's own until the k-th distance is
    inside the searched block (module docstring), then fill its slots."""
    k_eff = min(k, p.shape[0] - 1)
    best_d = np.empty(max(k_eff, 1))
    best_j = np.empty(max(k_eff, 1), dtype=np.int64)
    for i in range(lo, hi):
        cx, cy = cell[i] % gx, cell[i] // gx
        cnt, r = 0, 0
        while True:
            for qy in range(max(cy - r, 0), min(cy + r, gy - 1) + 1):
                edge_row = qy == cy - r or qy == cy + r
                for qx in range(max(cx - r, 0), min(cx + r, gx - 1) + 1):
                    if not (edge_row or qx == cx - r or qx == cx + r):
                        continue                           # inside the ring: searched already
                    c = qy * gx + qx
                    for t in range(start[c], start[c + 1]):
                        j = items[t]
                        dx = p[j, 0] - p[i, 0]
                        dy = p[j, 1] - p[i, 1]
                        d = dx * dx + dy * dy
                        # insert (d, j) into the sorted top k_eff by the key (distance, index); written out,
                        # not a helper: numba's inline="always" call ran far slower (bench_speed's k-NN rows)
                        if j == i:
                            continue
                        if cnt < k_eff:
                            pos = cnt
                            cnt += 1
                        elif d < best_d[k_eff - 1] or (d == best_d[k_eff - 1] and j < best_j[k_eff - 1]):
                            pos = k_eff - 1
                        else:
                            continue
                        while pos > 0 and (best_d[pos - 1] > d
                                           or (best_d[pos - 1] == d and best_j[pos - 1] > j)):
                            best_d[pos], best_j[pos] = best_d[pos - 1], best_j[pos - 1]
                            pos -= 1
                        best_d[pos], best_j[pos] = d, j
            # a robot beyond the block of rings 0…r is at least as far as the block's nearest edge line
            b = min(p[i, 0] - bx[max(cx - r, 0)], bx[min(cx + r + 1, gx)] - p[i, 0],
                    p[i, 1] - by[max(cy - r, 0)], by[min(cy + r + 1, gy)] - p[i, 1]) * (1.0 - SLACK)
            b2 = b * b
            if b == math.inf or (cnt == k_eff and best_d[k_eff - 1] < b2) or (r2 >= 0.0 and r2 < b2):
                break
            r += 1
        _fill(p, i, k, cnt, r2, best_d, best_j, slots, mask, rel, 0)


def _ring_search_blocks(blocks, lo, hi, p, k, r2, gx, gy, bx, by, cell, start, items, slots, mask, rel):
    """:func:`_ring_search` on ``blocks`` contiguous blocks of robots, one per thread (ccbf_marl.threads)."""
    size = -(-(hi - lo) // blocks)
    for b in numba.prange(blocks):
        _ring_search(lo + b * size, min(lo + (b + 1) * size, hi), p, k, r2, gx, gy, bx, by, cell, start,
                     items, slots, mask, rel)


HAVE_NUMBA = numba is not None
if HAVE_NUMBA:
    # (inlined into the loops: a call per candidate would cost more than the candidate)
    _fill = numba.njit(cache=True, inline="always")(_fill)
    _knn, _edges = numba.njit(cache=True)(_knn), numba.njit(cache=True)(_edges)
    _knn_blocks = numba.njit(cache=True, parallel=True)(_knn_blocks)
    _lines, _grid, _ring_search = map(numba.njit(cache=True), (_lines, _grid, _ring_search))
    _ring_search_blocks = numba.njit(cache=True, parallel=True)(_ring_search_blocks)


def edges_small(slots: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(E', 2)`` intp edges for ``slots``/``mask`` ``(E, n, k)`` of stacked swarms (stacked-row indices)."""
    E, n, k = slots.shape
    out = np.empty((E * n * k, 2), dtype=np.intp)
    m = _edges(np.ascontiguousarray(slots, dtype=np.int64), np.ascontiguousarray(mask), out)
    return out[:m]


def _buffers(shape: tuple[int, ...], k: int):
    return (np.empty((*shape, k), dtype=np.int64), np.empty((*shape, k), dtype=np.bool_),
            np.empty((*shape, k, 2)))


def knn_small(p: np.ndarray, k: int, neighbour_range: float | None):
    """``(slots (E, n, k) int64 stacked-row indices e·n + j, mask (E, n, k), rel (E, n, k, 2))`` for ``p``
    ``(E, n, 2)``."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    slots, mask, rel = _buffers(p.shape[:2], k)
    r2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    threads.run(_knn, _knn_blocks, p.shape[0] * p.shape[1], (p, int(k), r2, 0, slots, mask, rel))
    return slots, mask, rel


def knn_grid(p: np.ndarray, k: int, neighbour_range: float | None, points_per_cell: float = GRID_PPC,
             give_up: float = GRID_GIVE_UP):
    """``(slots (n, k) int64, mask (n, k), rel (n, k, 2))`` for one swarm ``p`` ``(n, 2)`` by the grid
    search, or ``None`` where it is too clumped for a grid (module docstring). Raises ``ValueError`` for
    non-finite positions, as the KD-tree does."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    if not np.isfinite(p).all():
        raise ValueError("positions must be finite (no nan or inf)")
    slots, mask, rel = _buffers(p.shape[:1], k)
    r2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    grid = _grid(p, float(points_per_cell), float(give_up))
    if grid[0] == 0:
        return None
    n = p.shape[0]
    threads.run(_ring_search, _ring_search_blocks, n, (0, n, p, int(k), r2, *grid, slots, mask, rel))
    return slots, mask, rel
