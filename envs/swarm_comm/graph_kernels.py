"""Compiled k-nearest-neighbour selection and edge extraction (numba, optional).

Small swarms (n ≤ ``BRUTE_MAX`` = 64, often thousands of copies in training): the numpy brute-force path
of :mod:`envs.swarm_comm.graph` sorts a full ``(n, n)`` distance matrix, and numpy's per-call overhead
and the sort dominate the env step. :func:`knn_small` selects the k nearest per robot directly, in the
same order — by ``(squared distance, index)``, the order of a stable argsort — with the same float
operations, so its output equals the numpy path bit for bit; :func:`edges_small` reads the undirected
union off an adjacency matrix.

Large swarms (n > 64): :func:`knn_grid` bins the robots into a uniform cell grid and searches rings of
cells outward; :func:`edges_large` buckets the pairs by their lower end instead of sorting pair codes.
Both give exactly the numpy brute-force / ``np.unique`` results (``tests/envs/test_graph_kernels.py``).
"""

from __future__ import annotations

import math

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



# Large swarms: an exact k-NN on a uniform cell grid. scipy's cKDTree costs ~2 ms per call at n = 1000,
# most of it per-call overhead (tree build, Python-level query set-up) and the lexsort that restores the
# exact (distance, index) order afterwards; its own order is only as exact as its internal distance
# arithmetic. A hand-written grid search does both in one pass: it computes every candidate's squared
# distance with the brute path's formula and keeps the k best by the *lexicographic* key (d, j), so it
# equals the brute force bit for bit, ties included, at a few hundred nanoseconds per robot.
GRID_POINTS_PER_CELL = 2.0  # mean robots per cell; about k/3 — 9 cells of ring 1 hold ~3k candidates


def _knn_grid(p, k, r2, ppc, slots, mask, rel):
    """Exact k-NN of ``p`` ``(n, 2)`` by a cell grid; fills ``slots``/``mask``/``rel`` ``(n, k[, 2])``
    exactly like the brute force (order by ``(d, index)``; ``r2 < 0``: no range cut; slots past
    ``n − 1`` or beyond the range hold the robot itself). ``ppc``: target mean robots per cell.

    Robots are binned into square cells of side h (about ``ppc`` robots per cell, at most ~3n cells),
    counting-sorted into CSR order, and each robot scans Chebyshev rings of cells around its own. Cells
    are not visited in index order, so a candidate enters the best-k list if ``(d, j)`` is below the
    worst's lexicographically. After ring r every robot not yet scanned lies outside the scanned block,
    at least ``L`` away (the robot's distance to the block's nearer open side, shrunk by a rounding
    slack); the search stops once k are held and ``best_d[k−1] < L²`` (strictly, so an unseen robot
    cannot tie), once ``L² > r2`` (whatever is unseen would be masked), or when every cell is scanned.
    """
    n = p.shape[0]
    k_eff = min(k, n - 1)
    if n == 0:
        return
    # -- grid geometry
    x0 = p[0, 0]
    x1 = p[0, 0]
    y0 = p[0, 1]
    y1 = p[0, 1]
    for i in range(1, n):
        x = p[i, 0]
        y = p[i, 1]
        if x < x0:
            x0 = x
        if x > x1:
            x1 = x
        if y < y0:
            y0 = y
        if y > y1:
            y1 = y
    w = x1 - x0
    ht = y1 - y0
    cells = max(1.0, n / ppc)
    h = math.sqrt(w) * math.sqrt(ht / cells) if w >= 0.0 and ht >= 0.0 else math.nan
    h = max(h, max(w, ht) / cells)                  # thin or zero-area boxes: a row of cells
    if math.isfinite(h) and h > 0.0:
        inv_h = 1.0 / h
        gx = min(int(w * inv_h) + 1, 4 * n + 1)
        gy = min(int(ht * inv_h) + 1, 4 * n + 1)
    else:                                           # all coincident, or non-finite: one cell (brute)
        h = 1.0
        inv_h = 0.0
        gx = 1
        gy = 1
        if not (math.isfinite(x0) and math.isfinite(x1) and math.isfinite(y0) and math.isfinite(y1)):
            x0 = 0.0
            y0 = 0.0
    n_cells = gx * gy
    # rounding slack of the block-distance bound, in cell units (binning error ~ eps·(gx + gy))
    slack = 1e-12 * (gx + gy + 2)
    # -- counting sort into CSR: cell c holds sorted positions start[c] .. start[c+1]
    tx = np.empty(n)
    ty = np.empty(n)
    cell = np.empty(n, dtype=np.int64)
    start = np.zeros(n_cells + 1, dtype=np.int64)
    for i in range(n):
        a = (p[i, 0] - x0) * inv_h
        b = (p[i, 1] - y0) * inv_h
        tx[i] = a
        ty[i] = b
        cx = min(max(int(a), 0), gx - 1) if a == a else 0
        cy = min(max(int(b), 0), gy - 1) if b == b else 0
        c = cy * gx + cx
        cell[i] = c
        start[c + 1] += 1
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:n_cells].copy()
    order = np.empty(n, dtype=np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    for i in range(n):
        c = cell[i]
        t = fill[c]
        fill[c] = t + 1
        order[t] = i
        xs[t] = p[i, 0]
        ys[t] = p[i, 1]
    # -- search, robot by robot in cell order (neighbouring robots share cells: cache-friendly)
    best_d = np.empty(max(k_eff, 1))
    best_j = np.empty(max(k_eff, 1), dtype=np.int64)
    r_all = max(gx, gy)
    for q in range(n):
        i = order[q]
        c = cell[i]
        cx = c % gx
        cy = c // gx
        pix = xs[q]
        piy = ys[q]
        cnt = 0
        r = 0
        while k_eff > 0:
            ylo = max(cy - r, 0)
            yhi = min(cy + r, gy - 1)
            xlo = max(cx - r, 0)
            xhi = min(cx + r, gx - 1)
            for yy in range(ylo, yhi + 1):
                edge_row = yy == cy - r or yy == cy + r
                xx = xlo
                while xx <= xhi:
                    if not edge_row and xx != cx - r and xx != cx + r:
                        xx = cx + r                 # interior of the block: scanned in earlier rings
                        if xx > xhi:
                            break
                    cc = yy * gx + xx
                    for t in range(start[cc], start[cc + 1]):
                        j = order[t]
                        if j == i:
                            continue
                        dx = xs[t] - pix
                        dy = ys[t] - piy
                        d = dx * dx + dy * dy
                        if cnt < k_eff:
                            pos = cnt
                            cnt += 1
                        elif d < best_d[k_eff - 1] or (d == best_d[k_eff - 1] and j < best_j[k_eff - 1]):
                            pos = k_eff - 1
                        else:
                            continue
                        while pos > 0 and (best_d[pos - 1] > d
                                           or (best_d[pos - 1] == d and best_j[pos - 1] > j)):
                            best_d[pos] = best_d[pos - 1]
                            best_j[pos] = best_j[pos - 1]
                            pos -= 1
                        best_d[pos] = d
                        best_j[pos] = j
                    xx += 1
            # distance (in cells) to the nearest side of the scanned block that has cells beyond it
            gap = np.inf
            if cx - r > 0:
                gap = min(gap, tx[i] - (cx - r))
            if cx + r + 1 < gx:
                gap = min(gap, (cx + r + 1) - tx[i])
            if cy - r > 0:
                gap = min(gap, ty[i] - (cy - r))
            if cy + r + 1 < gy:
                gap = min(gap, (cy + r + 1) - ty[i])
            if gap == np.inf or r >= r_all:         # every cell scanned
                break
            lim = (gap - slack) * h
            if lim > 0.0:
                lim2 = lim * lim * (1.0 - 1e-12)
                if cnt == k_eff and best_d[k_eff - 1] < lim2:
                    break
                if r2 >= 0.0 and lim2 > r2:
                    break
            r += 1
        for s in range(k):
            if s < cnt and (r2 < 0.0 or best_d[s] <= r2):
                j = best_j[s]
                slots[i, s] = j
                mask[i, s] = True
                rel[i, s, 0] = p[j, 0] - p[i, 0]
                rel[i, s, 1] = p[j, 1] - p[i, 1]
            else:
                slots[i, s] = i
                mask[i, s] = False
                rel[i, s, 0] = 0.0
                rel[i, s, 1] = 0.0


def _edges_large(slots, mask, out):
    """Undirected edges of one swarm from ``slots``/``mask`` ``(n, k)`` into ``out`` ``(n·k, 2)``:
    ``(lo, hi)`` unique, lexicographic — what ``np.unique`` of the pair codes gives, in O(n·k).
    Each pair is bucketed by its lower end (CSR: count, prefix sum, fill); each bucket holds the
    higher ends, a handful, which are insertion-sorted and de-duplicated. Returns the edge count, or
    −1 if a slot is out of ``[0, n)``."""
    n, k = slots.shape
    start = np.zeros(n + 1, dtype=np.int64)
    for i in range(n):
        for s in range(k):
            if mask[i, s]:
                j = slots[i, s]
                if j < 0 or j >= n:
                    return -1
                start[min(i, j) + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    hi = np.empty(start[n], dtype=np.int64)
    for i in range(n):
        for s in range(k):
            if mask[i, s]:
                j = slots[i, s]
                lo = min(i, j)
                hi[fill[lo]] = max(i, j)
                fill[lo] += 1
    m = 0
    for i in range(n):
        a = start[i]
        b = start[i + 1]
        for t in range(a + 1, b):                   # insertion sort of the bucket
            v = hi[t]
            u = t
            while u > a and hi[u - 1] > v:
                hi[u] = hi[u - 1]
                u -= 1
            hi[u] = v
        for t in range(a, b):
            if t == a or hi[t] != hi[t - 1]:
                out[m, 0] = i
                out[m, 1] = hi[t]
                m += 1
    return m

HAVE_NUMBA = numba is not None
if HAVE_NUMBA:
    _knn_jit = numba.njit(cache=True)(_knn)
    _edges_jit = numba.njit(cache=True)(_edges)
    _knn_grid_jit = numba.njit(cache=True)(_knn_grid)
    _edges_large_jit = numba.njit(cache=True)(_edges_large)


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


def knn_grid(p: np.ndarray, k: int, neighbour_range: float | None, backend: str = "auto",
             points_per_cell: float = GRID_POINTS_PER_CELL):
    """``(slots (n, k) int64, mask (n, k), rel (n, k, 2))`` for ``p`` ``(n, 2)`` by the cell-grid search;
    equal bit for bit to ``k_nearest(p, k, neighbour_range, method="brute")``."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    n = p.shape[0]
    slots = np.empty((n, k), dtype=np.int64)
    mask = np.empty((n, k), dtype=np.bool_)
    rel = np.empty((n, k, 2))
    r2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    run = _knn_grid_jit if (HAVE_NUMBA and backend == "auto") else _knn_grid
    run(p, int(k), r2, float(points_per_cell), slots, mask, rel)
    return slots, mask, rel


def edges_large(slots: np.ndarray, mask: np.ndarray, backend: str = "auto") -> np.ndarray:
    """``(E, 2)`` intp edges ``i < j`` (unique, lexicographic) of one swarm's ``slots``/``mask`` ``(n, k)``
    — the ``np.unique`` pair-code result of :func:`envs.swarm_comm.graph.edges_from_slots`."""
    n, k = slots.shape
    out = np.empty((n * k, 2), dtype=np.intp)
    run = _edges_large_jit if (HAVE_NUMBA and backend == "auto") else _edges_large
    m = run(np.ascontiguousarray(slots, dtype=np.int64), np.ascontiguousarray(mask, dtype=np.bool_), out)
    if m < 0:
        raise ValueError(f"slots must lie in [0, {n})")
    return out[:m]
