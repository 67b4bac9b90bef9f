"""The consensus filter of eq. (15), exact in sampled time (DESIGN.md §3).

Each robot i holds ``y_i`` (``(M, l)``), starting at ``φ_i(x_i(0))``. One control step:

1. **mix** over the current undirected graph ``G_k``:
   ``w_i = y_i + Σ_{j∈N_i} ε_ij·(y_j − y_i)``, i.e. ``w = W y`` with ``W = I − L_ε(G_k)``;
2. the robot moves (the safety filter uses ``w_i``);
3. **innovate**: ``y_i ← w_i + φ_i(x_i⁺) − φ_i(x_i)``.

Weights. ``ε_ij = min(k_L·dt, 1/(1 + max(deg_i, deg_j)))`` on every edge. The first entry is the Euler
step of eq. (15), so for ``k_L·dt·(1 + deg_max) ≤ 1`` this *is* the paper's filter; the second is the
Metropolis–Hastings bound, which keeps W symmetric, non-negative and doubly stochastic for any degree
(each row's off-diagonal sum is ``≤ deg_i/(1 + deg_i) < 1``). Robot i needs ``deg_j`` of each neighbour,
so a message is ``(y_j, deg_j)``: still local. Because every edge moves ``ε_ij(y_j − y_i)`` from one end to
the other, ``Σ_i y_i = Σ_i φ_i(x_i)`` holds at every step up to rounding.

An ``edge_mask`` drops links for this step (e.g. links that not both ends heard); dropping an edge on
both ends keeps W symmetric and doubly stochastic, so the guarantee survives.
"""

from __future__ import annotations

import numpy as np

from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.errors import ConfigError, check_positive
from ccbf_marl.types import BoolArray, Edges, FloatArray, Locals, States


def check_edges(edges: Edges, n: int) -> Edges:
    """Validate an ``(E, 2)`` integer edge array with ``0 ≤ i < j < n``."""
    e = np.asarray(edges)
    if e.size == 0:
        return np.zeros((0, 2), dtype=np.intp)
    if e.ndim != 2 or e.shape[1] != 2 or not np.issubdtype(e.dtype, np.integer):
        raise ConfigError(f"edges must be an (E, 2) integer array, got shape {e.shape} dtype {e.dtype}")
    lo, hi = e[:, 0], e[:, 1]
    if ((lo >= hi) | (lo < 0) | (hi >= n)).any():
        raise ConfigError(f"edges must satisfy 0 <= i < j < n={n} (each undirected edge once)")
    return e.astype(np.intp, copy=False)


def degrees(edges: Edges, n: int) -> FloatArray:
    """``(n,)`` node degrees of the undirected graph."""
    return (np.bincount(edges[:, 0], minlength=n) + np.bincount(edges[:, 1], minlength=n)).astype(float)


def mixing_weights(edges: Edges, n: int, k_L: float, dt: float) -> FloatArray:
    """``(E,)`` per-edge weights ``ε_ij = min(k_L·dt, 1/(1 + max(deg_i, deg_j)))`` (module docstring)."""
    deg = degrees(edges, n)
    return np.minimum(k_L * dt, 1.0 / (1.0 + np.maximum(deg[edges[:, 0]], deg[edges[:, 1]])))


def mix(y: Locals, edges: Edges, eps: FloatArray) -> Locals:
    """``w = W y``: move ``ε_ij (y_j − y_i)`` along every edge. Exactly conservative up to rounding."""
    n = y.shape[0]
    flat = y.reshape(n, -1)
    i, j = edges[:, 0], edges[:, 1]
    flow = eps[:, None] * (flat[j] - flat[i])               # (E, K)
    w = flat.copy()
    for k in range(flat.shape[1]):                           # K = M·l is small; bincount beats add.at
        w[:, k] += np.bincount(i, flow[:, k], n) - np.bincount(j, flow[:, k], n)
    return w.reshape(y.shape)


class ConsensusFilter:
    """State ``y`` ``(n, M, l)`` of eq. (15) for all robots, stepped as in the module docstring.

    Args:
        barrier: gives ``φ``.
        k_L: consensus gain of eq. (15), ``> 0``.
        dt: control period in seconds, ``> 0``.
    """

    def __init__(self, barrier: ConsensusBarrier, k_L: float, dt: float) -> None:
        self.barrier = barrier
        self.k_L = check_positive("k_L", k_L)
        self.dt = check_positive("dt", dt)
        self.y: Locals | None = None
        self.w: Locals | None = None
        self._phi: Locals | None = None

    def reset(self, x: States) -> Locals:
        """``y_i(0) = φ_i(x_i(0))``."""
        self._phi = self.barrier.phi(x)
        self.y = self._phi.copy()
        self.w = None
        return self.y

    def reset_rows(self, x: States, rows) -> None:
        """Restart the robots ``rows`` (e.g. one finished env of a batch) at ``y_i = φ_i(x_i)``."""
        if self.y is None:
            raise RuntimeError("ConsensusFilter.reset_rows before reset(x)")
        phi = self.barrier.phi(x[rows])
        self._phi[rows] = phi
        self.y[rows] = phi

    def mix(self, edges: Edges, edge_mask: BoolArray | None = None) -> Locals:
        """Mix over the links of this step (``edge_mask`` selects those used) and return ``w``."""
        if self.y is None:
            raise RuntimeError("ConsensusFilter.mix before reset(x)")
        n = self.y.shape[0]
        e = check_edges(edges, n)
        if edge_mask is not None:
            mask = np.asarray(edge_mask, dtype=bool)
            if mask.shape != (e.shape[0],):
                raise ConfigError(f"edge_mask must have shape ({e.shape[0]},), got {mask.shape}")
            e = e[mask]
        self.w = mix(self.y, e, mixing_weights(e, n, self.k_L, self.dt))
        return self.w

    def update(self, x_next: States) -> Locals:
        """``y ← w + φ(x⁺) − φ(x)`` after the robots moved; returns the new ``y``."""
        if self.w is None:
            raise RuntimeError("ConsensusFilter.update before mix(edges)")
        phi_next = self.barrier.phi(x_next)
        self.y = self.w + (phi_next - self._phi)
        self._phi = phi_next
        self.w = None
        return self.y

    @property
    def phi(self) -> Locals:
        """``φ(x)`` at the current state (cached from the last reset/update)."""
        return self._phi
