"""Compiled loops of the consensus state (numba, optional): the mixing step and the observation fields.

:meth:`ccbf_marl.consensus.ConsensusFilter.mix` is a dozen numpy calls (validation, degrees, weights, the
flows, one ``bincount`` pair per component): at n = 8 each pays numpy's fixed cost per call, and at
E·n = 8192 stacked rows each pass re-reads the arrays. These loops do the same arithmetic: the
numba backend's mirror (docs/design.md §4) of :func:`ccbf_marl.consensus.mixing_weights` and
:func:`ccbf_marl.consensus.mix` and of :meth:`ccbf_marl.shield_core.ShieldCore.features`
(``tests/ccbf_marl/test_consensus_kernels.py``, ``tests/test_backends.py``).
"""

from __future__ import annotations

import numpy as np

from ccbf_marl import consensus, threads

try:
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

edge_weight = consensus.edge_weight   # the reference's formula; compiled below

HAVE_NUMBA = numba is not None


def _mix(flat, edges, kdt, out):
    """``out = W·flat`` over ``edges`` (``ConsensusFilter.mix``); returns −1, or the first invalid edge."""
    n, K = flat.shape
    m_edges = edges.shape[0]
    deg = np.zeros(n)
    for m in range(m_edges):
        i, j = edges[m, 0], edges[m, 1]
        if i < 0 or j <= i or j >= n:
            return m
        deg[i] += 1.0
        deg[j] += 1.0
    into_lo = np.zeros((n, K))
    into_hi = np.zeros((n, K))
    for m in range(m_edges):
        i, j = edges[m, 0], edges[m, 1]
        eps = edge_weight(kdt, deg[i], deg[j])
        for c in range(K):
            f = eps * (flat[j, c] - flat[i, c])
            into_lo[i, c] += f
            into_hi[j, c] += -f
    for i in range(n):
        for c in range(K):
            out[i, c] = flat[i, c] + (into_lo[i, c] + into_hi[i, c])
    return -1


def _features(lo, hi, y, est, slots, mask, ylo, yhi, elo, ehi, out, col0):
    """``ShieldCore.features`` of rows ``lo:hi`` into ``out[:, col0:]``: own y, own estimate, neighbours' y
    (0 if masked), each clipped to its bounds (``ylo``/``yhi`` per y column, ``elo``/``ehi``)."""
    K = y.shape[1]
    k = slots.shape[1]
    for i in range(lo, hi):
        for c in range(K):
            out[i, col0 + c] = min(max(y[i, c], ylo[c]), yhi[c])
        out[i, col0 + K] = min(max(est[i], elo), ehi)
        base = col0 + K + 1
        for s in range(k):
            j = slots[i, s]
            on = 1.0 if mask[i, s] else 0.0
            for c in range(K):
                out[i, base + s * K + c] = min(max(y[j, c] * on, ylo[c]), yhi[c])


def _features_blocks(blocks, lo, hi, y, est, slots, mask, ylo, yhi, elo, ehi, out, col0):
    """:func:`_features` on ``blocks`` contiguous blocks of rows, one per thread (ccbf_marl.threads)."""
    size = -(-(hi - lo) // blocks)
    for b in numba.prange(blocks):
        _features(lo + b * size, min(lo + (b + 1) * size, hi), y, est, slots, mask, ylo, yhi, elo, ehi, out,
                  col0)


if HAVE_NUMBA:
    edge_weight = numba.njit(cache=True, inline="always")(consensus.edge_weight)
    _mix = numba.njit(cache=True)(_mix)
    _features = numba.njit(cache=True)(_features)
    _features_blocks = numba.njit(cache=True, parallel=True)(_features_blocks)


def mix(flat: np.ndarray, edges: np.ndarray, kdt: float) -> tuple[np.ndarray, int]:
    """``(w (n, K), bad)``: the mixed values, and −1 or the index of the first edge not ``0 ≤ i < j < n``
    (then ``w`` is undefined and the caller raises). ``edges`` must be an ``(E, 2)`` integer array."""
    out = np.empty(flat.shape)   # (flat is float64; np.empty_like dispatches through Python)
    bad = _mix(flat, edges, float(kdt), out)
    return out, int(bad)


def features(y, est, slots, mask, ylo, yhi, elo, ehi, out, col0=0) -> np.ndarray:
    """Fill ``out[:, col0:col0 + K(1 + k) + 1]`` (float32) with the shield's fields, y columns clipped to
    ``[ylo, yhi]`` (``(K,)`` float64) and the estimate to ``[elo, ehi]``; returns ``out``."""
    rows = y.shape[0]
    threads.run(_features, _features_blocks, rows, (0, rows, y, est, slots, mask, np.asarray(ylo, np.float64),
                                                    np.asarray(yhi, np.float64), float(elo), float(ehi), out,
                                                    int(col0)))
    return out
