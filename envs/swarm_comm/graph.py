"""The inter-robot communication graph: undirected k-nearest neighbours, optionally cut at a range.

Robot i's *slots* are its k nearest other robots, nearest first (ties broken by the lower index); they
feed the observation. The communication graph is the union of both directions: ``{i, j}`` is an edge iff
j is among i's k nearest or i among j's (and, with ``neighbour_range``, ``‖p_i − p_j‖ ≤ range``). Without
a range cut every robot has degree ≥ ``min(k, n − 1)``.

The reference searches by brute-force squared distances for ``n ≤ BRUTE_MAX`` and with
:class:`scipy.spatial.cKDTree` above. The compiled mirror (the numba backend,
:mod:`envs.swarm_comm.graph_kernels`) runs the same brute force compiled and, above ``BRUTE_MAX``, an exact
cell-grid search (its speed against the KD-tree: the ``k-NN`` rows of ``scripts/bench_speed.py``). All
paths select by the same key, ``(squared distance, index)``, exact ties included (:func:`_tree`).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ccbf_marl.types import BoolArray, Edges, FloatArray, IntArray, Positions
from envs.swarm_comm import graph_kernels

BRUTE_MAX = 64
TREE_SPARE = 2      # candidates the KD-tree returns beyond the k needed, to rank exact ties (_tree)
TIE_SLACK = 1e-9    # relative: a distance this close to the k-th may be a tie the tree's rounding split


class Neighbours(NamedTuple):
    """Each robot's k neighbour slots.

    Attributes:
        slots: ``(n, k)`` intp neighbour indices, nearest first; masked slots hold the robot's own index.
        mask: ``(n, k)`` bool, True where the slot holds a real neighbour.
        rel: ``(n, k, 2)`` float64 world-frame offsets ``p_j − p_i`` (zero where masked).
    """

    slots: IntArray
    mask: BoolArray
    rel: FloatArray


def _sq(r: FloatArray) -> FloatArray:
    return r[..., 0] * r[..., 0] + r[..., 1] * r[..., 1]


def _brute(p: FloatArray, k_eff: int) -> tuple[IntArray, FloatArray, FloatArray]:
    """``E`` swarms ``p`` ``(E, n, 2)``: each robot's ``k_eff`` nearest others ``(E, n, k_eff)`` (local
    indices), their squared distances and offsets ``p_j − p_i``, ordered by ``(distance, index)``."""
    n = p.shape[1]
    rel = p[:, None, :, :] - p[:, :, None, :]                 # (E, n, n, 2): p_j − p_i
    d2 = _sq(rel)
    idx = np.arange(n)
    d2[:, idx, idx] = np.inf
    cand = np.argsort(d2, axis=2, kind="stable")[:, :, :k_eff]   # stable: ties by the lower index
    return cand, np.take_along_axis(d2, cand, 2), np.take_along_axis(rel, cand[..., None], 2)


def _tree(p: Positions, k_eff: int) -> tuple[IntArray, FloatArray, FloatArray]:
    """:func:`_brute` for one large swarm ``(n, 2)`` with :class:`scipy.spatial.cKDTree` (``(n, k_eff)``), in
    the same ``(distance, index)`` order, exact ties included (a lattice start has them everywhere).

    The tree breaks ties as it finds them, so it is asked for ``TREE_SPARE`` candidates more than needed
    and they are ranked by the reference's key (``_sq`` of the offsets, then the index). Where the
    candidates' last distance is within rounding of the k-th (ties may reach past what the tree returned),
    every robot within that distance is fetched and ranked the same way."""
    n = p.shape[0]
    tree = cKDTree(p)
    m = min(k_eff + 1 + TREE_SPARE, n)
    _, found = tree.query(p, k=m)
    cand, d2, rel = _ranked(p, found.reshape(n, m), np.arange(n), k_eff)
    reach = d2[:, -1] * (1.0 + TIE_SLACK)                 # the k-th key, widened by the rounding
    last = _sq(p[found[:, -1]] - p)                       # the farthest candidate the tree returned
    for i in np.flatnonzero((last <= reach) & (m < n)):   # (ties may continue past it: rare, a lattice)
        near = np.asarray(tree.query_ball_point(p[i], np.sqrt(reach[i]) * (1.0 + TIE_SLACK)), dtype=np.intp)
        cand[i], d2[i], rel[i] = (a[0] for a in _ranked(p, near[None], np.array([i]), k_eff))
    return cand, d2, rel


def _ranked(p: Positions, found: IntArray, rows: IntArray, k_eff: int):
    """Of each row's candidates ``found`` ``(r, m)`` (the robot itself possibly among them), the ``k_eff``
    first by ``(squared distance, index)``: ``(cand, d2, rel)``, each ``(r, k_eff[, 2])``."""
    rel = p[found] - p[rows][:, None, :]
    d2 = np.where(found == rows[:, None], np.inf, _sq(rel))   # (not itself: coincident robots tie with it)
    order = np.lexsort((found, d2), axis=1)[:, :k_eff]
    cand = np.take_along_axis(found, order, 1)
    return cand, np.take_along_axis(d2, order, 1), np.take_along_axis(rel, order[..., None], 1)


def _slots(cand: IntArray, d2: FloatArray, rel: FloatArray, k: int, neighbour_range: float | None):
    """Candidates ``(..., n, k_eff)`` nearest first → ``(slots, mask, rel)`` of ``k`` slots: beyond the
    range, and past ``n − 1``, a slot holds the robot's own (local) index, masked, with a zero offset."""
    own = np.arange(cand.shape[-2])[:, None]      # each row's own local index, broadcast over slots
    if neighbour_range is None:
        ok = np.ones(cand.shape, dtype=bool)
    else:
        ok = d2 <= neighbour_range**2
        cand, rel = np.where(ok, cand, own), np.where(ok[..., None], rel, 0.0)
    pad = k - cand.shape[-1]
    if pad:
        own = np.broadcast_to(own, (*cand.shape[:-1], pad))
        cand = np.concatenate([cand, own], axis=-1)
        ok = np.concatenate([ok, np.zeros(own.shape, dtype=bool)], axis=-1)
        rel = np.concatenate([rel, np.zeros((*own.shape, 2))], axis=-2)
    return cand.astype(np.intp, copy=False), ok, rel


def k_nearest(positions: Positions, k: int, neighbour_range: float | None = None,
              method: str = "auto", compiled: bool = False) -> Neighbours:
    """Each robot's k nearest other robots.

    Args:
        positions: ``(n, 2)`` robot positions.
        k: slots per robot; with ``n − 1 < k`` the extra slots are masked.
        neighbour_range: if given, neighbours farther than this are masked.
        method: ``"auto"`` (brute force for ``n ≤ BRUTE_MAX``, else the KD-tree, or compiled the cell
            grid), ``"brute"``, ``"kdtree"`` or ``"grid"`` (compiled only).
        compiled: run the compiled mirror (:mod:`envs.swarm_comm.graph_kernels`; the numba backend).
    """
    p = np.asarray(positions, dtype=np.float64)
    n = p.shape[0]
    k_eff = min(k, n - 1)
    if method not in ("auto", "brute", "kdtree", "grid"):
        raise ValueError(f"method must be 'auto', 'brute', 'kdtree' or 'grid', got {method!r}")
    if method == "auto":
        method = "brute" if n <= BRUTE_MAX else ("grid" if compiled else "kdtree")
    if method == "grid":
        if not compiled:
            raise ValueError("method='grid' is the compiled mirror's search; it needs compiled=True")
        found = graph_kernels.knn_grid(p, k, neighbour_range) if k_eff > 0 else None
        if found is not None:
            return Neighbours(found[0].astype(np.intp, copy=False), found[1], found[2])
        method = "kdtree"                         # a swarm too clumped for a grid
    if method == "kdtree" and k_eff > 0:
        return Neighbours(*_slots(*_tree(p, k_eff), k, neighbour_range))
    slots, mask, rel = _small(p[None], k, neighbour_range, compiled)     # brute force, one swarm
    return Neighbours(slots[0], mask[0], rel[0])


def _small(p: FloatArray, k: int, neighbour_range: float | None, compiled: bool):
    """``(slots, mask, rel)`` ``(E, n, k[, 2])`` of ``E`` swarms ``(E, n, 2)`` by brute force (compiled:
    its mirror); slots index the stacked rows ``e·n + j``."""
    E, n, _ = p.shape
    if compiled:
        slots, mask, rel = graph_kernels.knn_small(p, k, neighbour_range)
        return slots.astype(np.intp, copy=False), mask, rel
    if n > 1:
        slots, mask, rel = _slots(*_brute(p, min(k, n - 1)), k, neighbour_range)
    else:
        slots, _, rel = _slots(np.empty((E, n, 0), np.intp), np.empty((E, n, 0)), np.empty((E, n, 0, 2)), k,
                               None)
        mask = np.zeros(slots.shape, dtype=bool)                    # a lone robot: every slot masked
    return slots + (np.arange(E, dtype=np.intp) * n)[:, None, None], mask, rel


def edges_from_slots(slots: IntArray, mask: BoolArray, compiled: bool = False) -> Edges:
    """``(E, 2)`` intp undirected edges ``(i, j)``, ``i < j``, unique, sorted lexicographically;
    ``compiled``: the compiled mirror (:mod:`envs.swarm_comm.graph_kernels`) for small swarms."""
    n = slots.shape[0]
    if n <= BRUTE_MAX:  # small swarms: a symmetric adjacency matrix beats sorting the pair codes
        return edges_from_slots_batched(slots, mask, n, compiled=compiled)
    keep = np.asarray(mask, dtype=bool).ravel()
    i = np.repeat(np.arange(n, dtype=np.int64), slots.shape[1])[keep]
    j = np.asarray(slots, dtype=np.int64).ravel()[keep]
    # the pair codes, sorted, each once (np.unique's own steps, without its overhead)
    code = np.sort(np.minimum(i, j) * n + np.maximum(i, j))
    first = np.ones(code.size, dtype=bool)
    np.not_equal(code[1:], code[:-1], out=first[1:])
    return np.stack(np.divmod(code[first], n), axis=1).astype(np.intp, copy=False)


def k_nearest_batched(positions: FloatArray, k: int, neighbour_range: float | None = None,
                      compiled: bool = False) -> Neighbours:
    """:func:`k_nearest` for ``E`` swarms at once: ``positions`` ``(E, n, 2)``.

    Returns slots that index the *stacked* rows ``e·n + i`` (so one edge list serves the whole batch),
    and ``(E·n, k)`` mask and ``(E·n, k, 2)`` offsets. Swarms up to ``BRUTE_MAX`` robots take one brute
    force pass for all; larger ones :func:`k_nearest` each.
    """
    p = np.asarray(positions, dtype=np.float64)
    E, n, _ = p.shape
    if n > BRUTE_MAX:
        parts = [k_nearest(p[e], k, neighbour_range, compiled=compiled) for e in range(E)]
        if E == 1:  # one swarm: its local rows are the stacked rows
            return parts[0]
        slots = np.stack([q.slots for q in parts]) + (np.arange(E, dtype=np.intp) * n)[:, None, None]
        return Neighbours(slots.reshape(E * n, k), np.concatenate([q.mask for q in parts]),
                          np.concatenate([q.rel for q in parts]))
    slots, mask, rel = _small(p, k, neighbour_range, compiled)
    return Neighbours(slots.reshape(E * n, k), mask.reshape(E * n, k), rel.reshape(E * n, k, 2))


def edges_from_slots_batched(slots: IntArray, mask: BoolArray, n: int, compiled: bool = False) -> Edges:
    """:func:`edges_from_slots` for ``E`` stacked swarms of ``n`` robots (``slots`` index stacked rows).

    One ``(E, n, n)`` adjacency pass instead of sorting ``E·n·k`` pair codes; the result is the same:
    unique edges ``i < j`` in lexicographic order of the stacked rows (swarms never connect).
    """
    rows = slots.shape[0]
    E = rows // n
    if n > BRUTE_MAX:
        return edges_from_slots(slots, mask, compiled=compiled)
    if compiled:
        return graph_kernels.edges_small(slots.reshape(E, n, -1), mask.reshape(E, n, -1))
    local = (slots - (np.arange(rows, dtype=np.intp) // n * n)[:, None]).reshape(E, n, -1)
    adj = np.zeros((E, n, n), dtype=bool)
    adj[np.arange(E)[:, None, None], np.arange(n)[None, :, None], local] = mask.reshape(E, n, -1)
    adj |= adj.transpose(0, 2, 1)
    adj &= np.triu(np.ones((n, n), dtype=bool), 1)
    e, i, j = np.nonzero(adj)
    return np.stack([e * n + i, e * n + j], axis=1).astype(np.intp, copy=False)


GRAPHS = ("knn", "knn_connected")


def connect_components(positions: Positions, edges: Edges, neighbour_range: float | None = None) -> Edges:
    """Add the fewest shortest links that make the graph connected (``graph="knn_connected"``).

    The k-NN union can split a swarm into closed groups; consensus then tracks each group's average,
    not the swarm's, and a group may hold back forever although the swarm is safe (a liveness failure;
    safety is unaffected because W stays doubly stochastic). While there are several components, the
    smallest one is joined to the nearest robot outside it (a Borůvka step). With ``neighbour_range`` a
    bridge longer than the range is not added (robots out of range cannot talk), so the graph may stay
    split. Returns the edges ``i < j``, unique, sorted.
    """
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    p = np.asarray(positions, dtype=np.float64)
    n = p.shape[0]
    extra: list[tuple[int, int]] = []
    while n > 1:
        e = np.vstack([edges, np.array(extra, dtype=np.intp).reshape(-1, 2)])
        graph = coo_matrix((np.ones(len(e)), (e[:, 0], e[:, 1])), shape=(n, n))
        n_comp, labels = connected_components(graph, directed=False)
        if n_comp == 1:
            break
        c = int(np.argmin(np.bincount(labels)))
        inside, outside = np.flatnonzero(labels == c), np.flatnonzero(labels != c)
        dist, j = cKDTree(p[outside]).query(p[inside], k=1)
        m = int(np.argmin(dist))
        if neighbour_range is not None and dist[m] > neighbour_range:
            break
        a, b = int(inside[m]), int(outside[j[m]])
        extra.append((min(a, b), max(a, b)))
    if not extra:
        return edges
    out = np.unique(np.vstack([edges, np.array(extra, dtype=np.intp)]), axis=0)
    return out.astype(np.intp, copy=False)
