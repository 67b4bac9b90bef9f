"""Compiled k-nearest-neighbour selection and edge extraction (numba, optional).

Small swarms (n ≤ ``BRUTE_MAX`` = 64, often thousands of copies in training): the numpy brute-force path
of :mod:`envs.swarm_comm.graph` sorts a full ``(n, n)`` distance matrix, and numpy's per-call overhead
and the sort dominate the env step. :func:`knn_small` selects the k nearest per robot directly, in the
same order — by ``(squared distance, index)``, the order of a stable argsort — with the same float
operations, so its output equals the numpy path bit for bit; :func:`edges_small` reads the undirected
union off an adjacency matrix.

Large swarms (n > 64): :func:`knn_grid` bins the robots into a cell grid and settles most robots from
the 3×3 block of cells around their own (uniform grid lines; quantile lines for clustered swarms;
``None`` where both grids are badly unbalanced, and the caller takes the KD-tree); :func:`edges_large`
builds the sorted edge list with two counting sorts instead of ``np.unique`` of pair codes. Both give
exactly the numpy brute-force / ``np.unique`` results (``tests/envs/test_graph_kernels.py``). This
module is the numba backend's mirror (docs/design.md §4) of :func:`envs.swarm_comm.graph.k_nearest` and
``edges_from_slots``.
"""

from __future__ import annotations

import math

import numpy as np

try:
    import numba
    from numba.extending import register_jitable
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

    def register_jitable(fn):
        return fn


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


# Large swarms: an exact k-NN on a cell grid. Why hand-written: scipy's cKDTree took 1.07 ms per call at
# n = 1000, k = 4 against the grid's 0.18 ms (measured 2026-12-18, one process), which made the shielded
# n = 1000 step about 2× slower. This kernel computes every candidate's squared distance with the brute
# path's formula and selects by the exact lexicographic key (d, j), ties included.
#
# Grid lines bx[0..gx], by[0..gy] (bx[0] = −inf, bx[gx] = +inf): column c holds x in [bx[c], bx[c+1]),
# assigned by exact comparisons. Rounding is monotone, so a robot beyond a grid line at computed distance
# g = fl(|p_x − bx|) has fl(dx·dx) ≥ fl(g·g) and hence d ≥ fl(g·g): every distance bound below is exact,
# without rounding slack. The lines are uniform over the bounding box (cells of GRID_PPC robots on
# average, measured best for k = 1…10). When that grid is badly unbalanced — a dense cluster plus
# stragglers, as when a swarm gathers at its goal — they are placed at the x and y quantiles instead
# (the better balanced of the two grids is used); if both are far out of balance (a long diagonal line
# of thousands of robots, say) knn_grid returns None and k_nearest takes the KD-tree.
GRID_PPC = (0.75, 0.25)  # mean robots per cell: a + b·k (k = 6: the 3×3 block settles ~90% of robots)
GRID_SMAX = 32          # most candidates ranked by the O(m²) count (at least 3k); more: ring search
GRID_REBUILD = 2.0      # try quantile lines if the expected 3×3-block population exceeds this × uniform's
GRID_GIVE_UP = 24.0     # the KD-tree fallback if both grids exceed this (measured break-even: ~20–30)


def _grid_auto(p, k, r2, ppc, slots, mask, rel):
    """:func:`knn_grid`'s ``lines="auto"`` choice: uniform lines; if that grid is unbalanced, quantile
    lines, or whichever of the two is better balanced. Returns False, writing nothing, if both are too
    unbalanced for a grid (the caller takes an exact selection that needs none)."""
    load_uniform = _knn_grid(p, k, r2, ppc, 0, GRID_REBUILD, slots, mask, rel)
    if load_uniform >= 0.0:
        load_quantile = _knn_grid(p, k, r2, ppc, 1, min(GRID_REBUILD, load_uniform), slots, mask, rel)
        if load_quantile >= 0.0:
            if min(load_uniform, load_quantile) > GRID_GIVE_UP:
                return False
            mode = 0 if load_uniform <= load_quantile else 1   # neither balanced: the better one after all
            _knn_grid(p, k, r2, ppc, mode, np.inf, slots, mask, rel)
    return True


def _line_index(lines, g, v):
    """The last of the grid lines ``lines[0..g−1]`` at or below ``v`` (binary search; 0 if none)."""
    lo = 0
    hi = g - 1
    while lo < hi:
        mid = (lo + hi + 1) // 2
        if lines[mid] <= v:
            lo = mid
        else:
            hi = mid - 1
    return lo


@register_jitable   # plain Python here; compiled into _grid_auto's compiled build
def _knn_grid(p, k, r2, ppc, mode, balance, slots, mask, rel):
    """Exact k-NN of ``p`` ``(n, 2)`` by a cell grid; fills ``slots``/``mask``/``rel`` ``(n, k[, 2])``
    exactly like the brute force (order by ``(d, index)``; ``r2 < 0``: no range cut; slots past
    ``n − 1`` or beyond the range hold the robot itself). ``ppc``: target mean robots per cell;
    ``mode`` 0: uniform grid lines, 1: quantile lines. Returns −1 when done, or, writing nothing, the
    grid's load if that exceeds ``balance``: its expected 3×3-block population per robot over that of
    uniformly spread robots (``9·ppc + 1``).

    Search, per robot: the 3×3 block of cells around its own is scanned and every candidate nearer
    than the block's nearest open side (distance ``lim``; all robots outside the block are at least
    that far) is kept — a branch-free compaction. If at least k were kept (or ``lim`` exceeds the
    range), they contain the answer: each is ranked by counting the kept candidates below it in
    ``(d, j)`` order (a vectorised O(m²) count), and ranks ``< k`` are the slots. Otherwise (sparse
    surroundings, dense clumps) Chebyshev rings of cells are searched outward, keeping the k best in
    ``(d, j)`` order by insertion (cells are not visited in index order, hence the lexicographic
    key), skipping rows and cells farther than the current k-th, until the k-th is nearer than the
    scanned block's nearest open side (strictly, so nothing unseen can tie), the block's side is
    beyond the range, or every cell is scanned.
    """
    n = p.shape[0]
    if n == 0:
        return -1.0
    k_eff = min(k, n - 1)
    u1 = np.uint64(1)
    # -- grid lines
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
    inv_h = 0.0
    h = 0.0
    if mode == 0:
        w = x1 - x0
        ht = y1 - y0
        cells = max(1.0, n / ppc)
        h = math.sqrt(w) * math.sqrt(ht / cells) if w >= 0.0 and ht >= 0.0 else math.nan
        h = max(h, max(w, ht) / cells)              # thin or zero-area boxes: a row of cells
        if math.isfinite(h) and h > 0.0:
            inv_h = 1.0 / h
            gx = min(int(w * inv_h) + 1, 2 * n + 1)
            gy = min(int(ht * inv_h) + 1, 2 * n + 1)
        else:                                       # all coincident (or non-finite): one cell
            gx = 1
            gy = 1
    else:
        gx = max(1, int(math.sqrt(n / ppc)))
        gy = gx
    bx = np.empty(gx + 1)
    by = np.empty(gy + 1)
    bx[0] = -np.inf
    bx[gx] = np.inf
    by[0] = -np.inf
    by[gy] = np.inf
    if mode == 0:
        for c in range(1, gx):
            bx[c] = x0 + c * h
        for c in range(1, gy):
            by[c] = y0 + c * h
    else:
        sx = np.sort(p[:, 0])
        sy = np.sort(p[:, 1])
        for c in range(1, gx):
            bx[c] = sx[(c * n) // gx]
        for c in range(1, gy):
            by[c] = sy[(c * n) // gy]
    # -- cell of each robot (exact: bx[col] <= x < bx[col + 1]), counting sort into CSR order
    n_cells = gx * gy
    cell = np.empty(n, dtype=np.int64)
    start = np.zeros(n_cells + 2, dtype=np.int64)
    for i in range(n):
        x = p[i, 0]
        y = p[i, 1]
        if mode == 0:
            cx = min(max(int((x - x0) * inv_h), 0), gx - 1) if x == x else 0
            cy = min(max(int((y - y0) * inv_h), 0), gy - 1) if y == y else 0
        else:
            cx = _line_index(bx, gx, x)
            cy = _line_index(by, gy, y)
        while cx > 0 and x < bx[cx]:
            cx -= 1
        while cx < gx - 1 and x >= bx[cx + 1]:
            cx += 1
        while cy > 0 and y < by[cy]:
            cy -= 1
        while cy < gy - 1 and y >= by[cy + 1]:
            cy += 1
        c = cy * gx + cx
        cell[i] = c
        start[c + 1] += 1
    # balance: the expected 3×3-block population per robot (≈ 9·ppc + 1 for uniformly spread robots)
    load = 0
    for cy in range(gy):
        for cx in range(gx):
            m_c = start[cy * gx + cx + 1]
            if m_c == 0:
                continue
            blk = 0
            for yy in range(max(cy - 1, 0), min(cy + 1, gy - 1) + 1):
                for xx in range(max(cx - 1, 0), min(cx + 1, gx - 1) + 1):
                    blk += start[yy * gx + xx + 1]
            load += m_c * blk
    ratio = load / ((9.0 * ppc + 1.0) * n)
    if n > 1 and ratio > balance:
        return ratio
    for c in range(n_cells):
        start[c + 1] += start[c]
    fill = start[:n_cells].copy()
    ids = np.empty(n, dtype=np.int64)
    xs = np.empty(n)
    ys = np.empty(n)
    for i in range(n):
        c = cell[i]
        t = fill[c]
        fill[c] = t + 1
        ids[t] = i
        xs[t] = p[i, 0]
        ys[t] = p[i, 1]
    # -- search. Best list: bd/bj[1..k] sorted by (d, j), (inf, n) = empty; bd[0] = −inf guards the
    # insertion, slot k + 1 takes ranks ≥ k. db/jb: the kept candidates, padded with (inf, n).
    bd = np.empty(k + 2)
    bj = np.empty(k + 2, dtype=np.int64)
    db = np.empty(n + 4)
    jb = np.empty(n + 4, dtype=np.int64)
    blo = np.empty(3, dtype=np.int64)
    bhi = np.empty(3, dtype=np.int64)
    rlo = np.empty(4 * (gx + gy) + 8, dtype=np.int64)
    rhi = np.empty(4 * (gx + gy) + 8, dtype=np.int64)
    smax = np.uint64(max(GRID_SMAX, 3 * k))
    for cy in range(gy):
        for cx in range(gx):
            c = cy * gx + cx
            if start[c] == start[c + 1]:
                continue
            xlo = max(cx - 1, 0)
            xhi = min(cx + 1, gx - 1)
            nb = 0
            for yy in range(max(cy - 1, 0), min(cy + 1, gy - 1) + 1):
                blo[nb] = start[yy * gx + xlo]
                bhi[nb] = start[yy * gx + xhi + 1]
                nb += 1
            for q in range(start[c], start[c + 1]):
                i = ids[q]
                pix = xs[q]
                piy = ys[q]
                uq = np.uint64(q)
                bd[0] = -np.inf
                for s in range(1, k + 2):
                    bd[s] = np.inf
                    bj[s] = n
                kk = k_eff if k_eff > 0 else 0
                # nearest open side of the 3×3 block (one with cells beyond it)
                gap = np.inf
                if cx > 1:
                    gap = min(gap, pix - bx[cx - 1])
                if cx + 2 < gx:
                    gap = min(gap, bx[cx + 2] - pix)
                if cy > 1:
                    gap = min(gap, piy - by[cy - 1])
                if cy + 2 < gy:
                    gap = min(gap, by[cy + 2] - piy)
                lim2 = gap * gap
                m = np.uint64(0)
                for g in range(nb):
                    for t in range(np.uint64(blo[g]), np.uint64(bhi[g])):
                        dx = xs[t] - pix
                        dy = ys[t] - piy
                        d = dx * dx + dy * dy
                        if t == uq:
                            d = np.inf
                        db[m] = d
                        jb[m] = ids[t]
                        m += np.uint64(d < lim2)
                if kk > 0 and m <= smax and (m >= np.uint64(kk) or (r2 >= 0.0 and lim2 > r2)):
                    mp = (m + np.uint64(3)) & ~np.uint64(3)
                    for u in range(m, mp + np.uint64(2)):
                        db[u] = np.inf
                        jb[u] = n
                    for u in range(np.uint64(0), m, np.uint64(2)):   # two ranks per pass over the kept
                        du0 = db[u]
                        ju0 = jb[u]
                        du1 = db[u + u1]
                        ju1 = jb[u + u1]
                        rk0 = 0
                        rk1 = 0
                        for v in range(mp):
                            dv = db[v]
                            jv = jb[v]
                            rk0 += (dv < du0) | ((dv == du0) & (jv < ju0))
                            rk1 += (dv < du1) | ((dv == du1) & (jv < ju1))
                        s0 = np.uint64(min(rk0, k) + 1)
                        bd[s0] = du0
                        bj[s0] = ju0
                        s1 = np.uint64(min(rk1, k) + 1)
                        bd[s1] = du1
                        bj[s1] = ju1
                    kk = 0                                  # settled: skip the ring search
                worst = np.inf
                worst_j = n
                ukk = np.uint64(kk)
                r = 1
                while kk > 0:
                    nseg = 0
                    xlo2 = max(cx - r, 0)
                    xhi2 = min(cx + r, gx - 1)
                    for yy in range(max(cy - r, 0), min(cy + r, gy - 1) + 1):
                        if r == 1:                          # the whole 3×3 block
                            rlo[nseg] = start[yy * gx + xlo2]
                            rhi[nseg] = start[yy * gx + xhi2 + 1]
                            nseg += 1
                            continue
                        ey = 0.0                            # distance to row yy (0: the robot's row)
                        if yy > cy:
                            ey = by[yy] - piy
                        elif yy < cy:
                            ey = piy - by[yy + 1]
                        ey2 = ey * ey
                        if yy == cy - r or yy == cy + r:    # a whole row of the ring, unless too far
                            if ey2 <= worst:
                                rlo[nseg] = start[yy * gx + xlo2]
                                rhi[nseg] = start[yy * gx + xhi2 + 1]
                                nseg += 1
                        else:                               # its two side cells, unless too far
                            if cx - r >= 0:
                                ex = pix - bx[cx - r + 1]
                                if ex * ex + ey2 <= worst:
                                    cc = yy * gx + cx - r
                                    rlo[nseg] = start[cc]
                                    rhi[nseg] = start[cc + 1]
                                    nseg += 1
                            if cx + r < gx:
                                ex = bx[cx + r] - pix
                                if ex * ex + ey2 <= worst:
                                    cc = yy * gx + cx + r
                                    rlo[nseg] = start[cc]
                                    rhi[nseg] = start[cc + 1]
                                    nseg += 1
                    for g in range(nseg):
                        for t in range(np.uint64(rlo[g]), np.uint64(rhi[g])):
                            dx = xs[t] - pix
                            dy = ys[t] - piy
                            d = dx * dx + dy * dy
                            if d <= worst and t != uq:
                                j = ids[t]
                                if d < worst or j < worst_j:
                                    pos = ukk
                                    while bd[pos - u1] > d or (bd[pos - u1] == d and bj[pos - u1] > j):
                                        bd[pos] = bd[pos - u1]
                                        bj[pos] = bj[pos - u1]
                                        pos -= u1
                                    bd[pos] = d
                                    bj[pos] = j
                                    worst = bd[ukk]
                                    worst_j = bj[ukk]
                    gap = np.inf                            # nearest open side of the scanned block
                    if cx - r > 0:
                        gap = min(gap, pix - bx[cx - r])
                    if cx + r + 1 < gx:
                        gap = min(gap, bx[cx + r + 1] - pix)
                    if cy - r > 0:
                        gap = min(gap, piy - by[cy - r])
                    if cy + r + 1 < gy:
                        gap = min(gap, by[cy + r + 1] - piy)
                    if gap == np.inf:                       # every cell scanned
                        break
                    lim2 = gap * gap
                    if worst < lim2:                        # k held, nothing unseen can beat or tie
                        break
                    if r2 >= 0.0 and lim2 > r2:             # whatever is unseen would be masked
                        break
                    r += 1
                for s in range(k):
                    j = bj[s + 1]
                    if j < n and (r2 < 0.0 or bd[s + 1] <= r2):
                        slots[i, s] = j
                        mask[i, s] = True
                        rel[i, s, 0] = p[j, 0] - p[i, 0]
                        rel[i, s, 1] = p[j, 1] - p[i, 1]
                    else:
                        slots[i, s] = i
                        mask[i, s] = False
                        rel[i, s, 0] = 0.0
                        rel[i, s, 1] = 0.0
    return -1.0


def _edges_large(slots, mask, out):
    """Undirected edges of one swarm from ``slots``/``mask`` ``(n, k)`` into ``out`` ``(n·k, 2)``:
    ``(lo, hi)`` unique and lexicographic — what ``np.unique`` of the pair codes gives — in O(n·k) with
    two counting sorts instead of a comparison sort: the pairs are bucketed by ``hi``; walking the
    ``hi`` in ascending order and appending each pair to its ``lo``'s bucket leaves every ``lo`` bucket
    sorted, with duplicates adjacent, so one branch-free pass emits them. Returns the edge count, or
    −1 if a slot is out of ``[0, n)``."""
    n, k = slots.shape
    sf = slots.ravel()
    mf = mask.ravel()
    lo_a = np.empty(n * k, dtype=np.uint64)
    hi_a = np.empty(n * k, dtype=np.uint64)
    by_hi = np.zeros(n + 1, dtype=np.int64)
    by_lo = np.zeros(n + 1, dtype=np.int64)
    u1 = np.uint64(1)
    npair = np.uint64(0)
    t = np.uint64(0)
    for i in range(n):
        for _ in range(k):
            if mf[t]:
                j = sf[t]
                if j < 0 or j >= n:
                    return -1
                a = np.uint64(min(i, j))
                b = np.uint64(max(i, j))
                lo_a[npair] = a
                hi_a[npair] = b
                by_lo[a + u1] += 1
                by_hi[b + u1] += 1
                npair += u1
            t += u1
    for i in range(n):
        by_hi[i + 1] += by_hi[i]
        by_lo[i + 1] += by_lo[i]
    lo_of = np.empty(npair, dtype=np.uint64)        # the lo ends, grouped by hi
    fill = by_hi[:n].astype(np.uint64)
    for t in range(npair):
        b = hi_a[t]
        lo_of[fill[b]] = lo_a[t]
        fill[b] += u1
    hi_of = np.empty(npair, dtype=np.int64)         # the hi ends, grouped by lo, ascending
    fill = by_lo[:n].astype(np.uint64)
    for h in range(n):
        for t in range(np.uint64(by_hi[h]), np.uint64(by_hi[h + 1])):
            a = lo_of[t]
            hi_of[fill[a]] = h
            fill[a] += u1
    m = np.uint64(0)
    for lo in range(n):
        prev = -1
        for t in range(np.uint64(by_lo[lo]), np.uint64(by_lo[lo + 1])):
            h = hi_of[t]
            out[m, 0] = lo
            out[m, 1] = h
            m += np.uint64(h != prev)
            prev = h
    return np.int64(m)


HAVE_NUMBA = numba is not None
if HAVE_NUMBA:
    _line_index = numba.njit(cache=True)(_line_index)
    _knn = numba.njit(cache=True)(_knn)
    _edges = numba.njit(cache=True)(_edges)
    _knn_grid = numba.njit(cache=True)(_knn_grid)
    _grid_auto = numba.njit(cache=True)(_grid_auto)
    _edges_large = numba.njit(cache=True)(_edges_large)


def edges_small(slots: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(E', 2)`` intp edges for local ``slots``/``mask`` ``(E, n, k)`` of stacked swarms."""
    E, n, k = slots.shape
    out = np.empty((E * n * k, 2), dtype=np.intp)
    m = _edges(np.ascontiguousarray(slots, dtype=np.int64), np.ascontiguousarray(mask), out)
    return out[:m]


def knn_small(p: np.ndarray, k: int, neighbour_range: float | None):
    """``(slots (E, n, k) local int64, mask (E, n, k), rel (E, n, k, 2))`` for ``p`` ``(E, n, 2)``."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    E, n, _ = p.shape
    slots = np.empty((E, n, k), dtype=np.int64)
    mask = np.empty((E, n, k), dtype=np.bool_)
    rel = np.empty((E, n, k, 2))
    r2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    _knn(p, int(k), r2, slots, mask, rel)
    return slots, mask, rel


def knn_grid(p: np.ndarray, k: int, neighbour_range: float | None, points_per_cell: float | None = None,
             lines: str = "auto"):
    """``(slots (n, k) int64, mask (n, k), rel (n, k, 2))`` for ``p`` ``(n, 2)`` by the cell-grid search
    (the k-NN of ``k_nearest(p, k, neighbour_range, method="brute")``), or ``None`` where the swarm is too
    unbalanced for a grid (the caller then takes the KD-tree).

    ``points_per_cell``: mean robots per grid cell (default ``GRID_PPC[0] + GRID_PPC[1]·k``).
    ``lines``: ``"auto"`` (uniform grid lines; if that grid is unbalanced, quantile lines or whichever
    of the two is better balanced; ``None`` if both are far out of balance), or ``"uniform"`` /
    ``"quantile"`` to force one (for tests; a forced grid is used however unbalanced). Raises
    ``ValueError`` for non-finite positions."""
    p = np.ascontiguousarray(p, dtype=np.float64)
    if not np.isfinite(p).all():
        raise ValueError("positions must be finite (no nan or inf)")
    n = p.shape[0]
    slots = np.empty((n, k), dtype=np.int64)
    mask = np.empty((n, k), dtype=np.bool_)
    rel = np.empty((n, k, 2))
    r2 = -1.0 if neighbour_range is None else float(neighbour_range) ** 2
    ppc = GRID_PPC[0] + GRID_PPC[1] * k if points_per_cell is None else float(points_per_cell)
    args = (p, int(k), r2, ppc)
    if lines == "auto":
        if not _grid_auto(*args, slots, mask, rel):
            return None
    elif lines in ("uniform", "quantile"):
        _knn_grid(*args, 0 if lines == "uniform" else 1, np.inf, slots, mask, rel)
    else:
        raise ValueError(f"lines must be 'auto', 'uniform' or 'quantile', got {lines!r}")
    return slots, mask, rel


def edges_large(slots: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """``(E, 2)`` intp edges ``i < j`` (unique, lexicographic) of one swarm's ``slots``/``mask`` ``(n, k)``
    — the ``np.unique`` pair-code result of :func:`envs.swarm_comm.graph.edges_from_slots`."""
    n, k = slots.shape
    out = np.empty((n * k, 2), dtype=np.intp)
    m = _edges_large(np.ascontiguousarray(slots, dtype=np.int64), np.ascontiguousarray(mask, dtype=np.bool_),
                     out)
    if m < 0:
        raise ValueError(f"slots must lie in [0, {n})")
    return out[:m]
