"""The consensus filter of eq. (15), exact in sampled time (docs/design.md §3).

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

from collections import deque

import numpy as np

from ccbf_marl.backend import Backend
from ccbf_marl.backend import resolve as resolve_backend
from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.errors import ConfigError, check_positive, fixed
from ccbf_marl.types import BoolArray, Edges, FloatArray, Locals, States

_INTP = np.dtype(np.intp)   # the edge lists' dtype (ConsensusFilter.mix's compiled call takes it as it is)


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


def edge_weight(kdt: float, deg_i: FloatArray, deg_j: FloatArray) -> FloatArray:
    """``ε_ij = min(k_L·dt, 1/(1 + max(deg_i, deg_j)))``; arrays or scalars (the compiled mixing of
    :mod:`ccbf_marl.consensus_kernels` calls its numba twin)."""
    return np.minimum(kdt, 1.0 / (1.0 + np.maximum(deg_i, deg_j)))


def mixing_weights(edges: Edges, n: int, k_L: float, dt: float) -> FloatArray:
    """``(E,)`` per-edge weights :func:`edge_weight` (module docstring)."""
    deg = degrees(edges, n)
    return edge_weight(k_L * dt, deg[edges[:, 0]], deg[edges[:, 1]])


def mix(y: Locals, edges: Edges, eps: FloatArray) -> Locals:
    """``w = W y``: move ``ε_ij (y_j − y_i)`` along every edge. Exactly conservative up to rounding."""
    flat = y.reshape(y.shape[0], -1)
    flow = eps[:, None] * (flat[edges[:, 1]] - flat[edges[:, 0]])      # (E, K), into i, out of j
    return apply_flows(flat, edges, flow, -flow).reshape(y.shape)


def apply_flows(flat: FloatArray, edges: Edges, into_i: FloatArray, into_j: FloatArray) -> FloatArray:
    """``flat`` ``(n, K)`` plus, per edge ``(i, j)``, ``into_i`` added to row i and ``into_j`` to row j."""
    n = flat.shape[0]
    w = flat.copy()
    for k in range(flat.shape[1]):                           # K = M·l is small; bincount beats add.at
        w[:, k] += np.bincount(edges[:, 0], into_i[:, k], n) + np.bincount(edges[:, 1], into_j[:, k], n)
    return w


EXCHANGES = ("handshake", "naive")
MAX_AGE = 64  # the message delay (steps) the handshake's history starts sized for; it grows beyond (grow)


def grow(history: deque, age: int) -> deque:
    """``history`` with room for the values of ``age + 1`` steps ago (its length grows with the messages'
    age, one step at a time, so no value a later message needs has been dropped)."""
    if history.maxlen is not None and history.maxlen < age + 2:
        return deque(history, maxlen=age + 2)
    return history
MAX_TRACKED = 4096  # largest swarm whose per-neighbour flows are tracked (dense n² floats)


class ConsensusFilter:
    """State ``y`` ``(n, M, l)`` of eq. (15) for all robots, stepped as in the module docstring.

    Args:
        barrier: gives ``φ``.
        k_L: consensus gain of eq. (15), ``> 0``.
        dt: control period in seconds, ``> 0``.
        track_flows: keep each robot's net flow per neighbour (for failure recovery, :meth:`remove`).
        backend: ``"numpy"``, ``"numba"``, ``"auto"`` or ``None`` (:mod:`ccbf_marl.backend`): numba mixes
            on a perfect channel with the compiled mirror :func:`ccbf_marl.consensus_kernels.mix`.
    """

    # fixed when the filter is built (the shield's gain check and its filter take them then)
    barrier, k_L, dt, backend = (fixed(f, "build another ConsensusFilter for another value")
                                 for f in ("barrier", "k_L", "dt", "backend"))

    def __init__(self, barrier: ConsensusBarrier, k_L: float, dt: float, track_flows: bool = False,
                 backend: str | Backend | None = None) -> None:
        self._backend = resolve_backend(backend)
        self._compiled = self._backend.compiled   # (read per step)
        self._barrier = barrier
        self._k_L = check_positive("k_L", k_L)
        self._dt = check_positive("dt", dt)
        self.track_flows = bool(track_flows)
        self.y: Locals | None = None
        self.w: Locals | None = None
        self._phi: Locals | None = None
        self.flows: FloatArray | None = None   # (n, n, K): net amount row i received from row j so far
        self._history: deque = deque(maxlen=MAX_AGE + 1)

    def reset(self, x: States) -> Locals:
        """``y_i(0) = φ_i(x_i(0))``."""
        self._phi = self._barrier.phi(x)
        self.y = self._phi.copy()
        self.w = None
        self._history.clear()
        if self.track_flows:
            n = x.shape[0]
            if n > MAX_TRACKED:
                raise ConfigError(f"failure recovery keeps each robot's net flow per neighbour as a dense "
                                  f"(n, n) array; n={n} exceeds {MAX_TRACKED} (about "
                                  f"{n * n * 8 / 1e9:.1f} GB). Use fewer robots or an env without failures.")
            self.flows = np.zeros((n, n, self._barrier.n_terms * self._barrier.width))
        return self.y

    def reset_rows(self, x: States, rows) -> None:
        """Restart the robots ``rows`` (e.g. one finished env of a batch) at ``y_i = φ_i(x_i)``."""
        if self.y is None:
            raise RuntimeError("ConsensusFilter.reset_rows before reset(x)")
        phi = self._barrier.phi(x[rows])
        self._phi[rows] = phi
        self.y[rows] = phi

    def resync(self, x: States, live: BoolArray | None = None) -> Locals:
        """Re-synchronise after the states were set from outside the dynamics (a teleport, not a move).

        Every live robot's value becomes the live robots' average of ``φ(x)``: ``Σ_live y = Σ_live φ``
        holds again and every estimate ``Σ_m Φ_m(n·y_i)`` equals the swarm's ``B(x)`` at once (y is then
        in both B and B₊ of Theorems 1–2 whenever ``B(x) ≥ 0``). A failed robot holds its own φ. With
        flow tracking the redistribution is recorded as the pairwise flows ``(φ_j − φ_i)/n_live`` of a
        complete averaging step, so a later failure still hands back exactly what it should.
        """
        if self.y is None:
            raise RuntimeError("ConsensusFilter.resync before reset(x)")
        phi = self._barrier.phi(x)
        n = phi.shape[0]
        live = np.ones(n, dtype=bool) if live is None else np.asarray(live, dtype=bool)
        flat = phi.reshape(n, -1)
        y = flat.copy()
        idx = np.flatnonzero(live)
        if idx.size:
            y[idx] = flat[idx].mean(axis=0)
        self._phi, self.y, self.w = phi, y.reshape(phi.shape), None
        self._history.clear()
        if self.flows is not None:
            self.flows[:] = 0.0
            self.flows[np.ix_(idx, idx)] = (flat[idx][None, :, :] - flat[idx][:, None, :]) / max(idx.size, 1)
        return self.y

    def mix(self, edges: Edges, edge_mask: BoolArray | None = None) -> Locals:
        """Mix over the links of this step (``edge_mask`` selects those used) and return ``w``."""
        if self.y is None:
            raise RuntimeError("ConsensusFilter.mix before reset(x)")
        n = self.y.shape[0]
        if (self._compiled and edge_mask is None and self.flows is None and type(edges) is np.ndarray
                and edges.dtype is _INTP and edges.ndim == 2 and edges.shape[1] == 2):
            # the compiled mirror of mixing_weights + mix (numba backend; it imports this module, hence
            # the import here; this form skips importlib's Python-level from-list step)
            import ccbf_marl.consensus_kernels as consensus_kernels

            w, bad = consensus_kernels.mix(np.ascontiguousarray(self.y.reshape(n, -1)), edges,
                                           self._k_L * self._dt)
            if bad < 0:
                self.w = w.reshape(self.y.shape)
                return self.w
        e = check_edges(edges, n)
        if edge_mask is not None:
            mask = np.asarray(edge_mask, dtype=bool)
            if mask.shape != (e.shape[0],):
                raise ConfigError(f"edge_mask must have shape ({e.shape[0]},), got {mask.shape}")
            e = e[mask]
        eps = mixing_weights(e, n, self._k_L, self._dt)
        flat = self.y.reshape(n, -1)
        flow = eps[:, None] * (flat[e[:, 1]] - flat[e[:, 0]])
        self._record(e, flow, -flow)
        self.w = apply_flows(flat, e, flow, -flow).reshape(self.y.shape)
        return self.w

    def mix_received(self, edges: Edges, values: FloatArray, ok: BoolArray, exchange: str = "handshake",
                     age: int = 0) -> Locals:
        """Mix with what actually arrived: ``values`` ``(E, 2, K)`` (``[:, 0]`` what i received from j,
        ``[:, 1]`` what j received from i — possibly noisy), ``ok`` ``(E, 2)``, sent ``age`` steps ago.

        ``"handshake"``: a link is used only when both ends heard each other; its lower-index end
        computes the flow ``f = s·ε_ij (ŷ_j(t−a) − y_i(t−a))`` from the received value and *its own value
        of the same age* (kept in a short history), and sends ``f`` back on the same link, so both ends
        apply the same ``±f`` and ``Σ y = Σ φ`` survives any loss, delay or noise pattern. With a delay
        ``a`` this is the delayed consensus ``y⁺ = y − s·L_ε y(t−a)``, stable when ``s·λ_max(L_ε) <
        2 sin(π/(2(2a+1)))``; ``λ_max(L_ε) < 2`` for these weights, so ``s = sin(π/(2(2a+1)))`` (1 without
        delay) keeps it stable for any graph. This is the documented conservative mode for stale messages:
        the sum is exact, but the mixed value is no longer a convex combination of the current ones, so
        Theorem 2's "mixing never lowers the minimum" can fail; a robot whose estimate then drops below 0
        gets the fallback, and that is counted.
        ``"naive"``: every robot mixes in whatever it received, ``w_i = y_i + Σ_{j heard} ε_ij (ŷ_j − y_i)``;
        a one-sided loss, a delay or noise then breaks the sum (shown by the tests and the benchmark).
        """
        if self.y is None:
            raise RuntimeError("ConsensusFilter.mix_received before reset(x)")
        n = self.y.shape[0]
        e = check_edges(edges, n)
        flat = self.y.reshape(n, -1)
        values = np.asarray(values, dtype=float).reshape(len(e), 2, flat.shape[1])   # (E may be 0)
        ok = np.asarray(ok, dtype=bool).reshape(len(e), 2)
        self._history = grow(self._history, int(age))
        self._history.append(flat.copy())
        if exchange == "handshake":
            both = ok[:, 0] & ok[:, 1]
            e, values = e[both], values[both]
            a = min(int(age), len(self._history) - 1)
            own = self._history[-1 - a]                                # y(t − a), this robot's own past
            scale = float(np.sin(np.pi / (2 * (2 * a + 1))))
            eps = scale * mixing_weights(e, n, self._k_L, self._dt)
            into_i = eps[:, None] * (values[:, 0] - own[e[:, 0]])
            into_j = -into_i
        elif exchange == "naive":
            eps = mixing_weights(e, n, self._k_L, self._dt)
            into_i = (eps * ok[:, 0])[:, None] * (values[:, 0] - flat[e[:, 0]])
            into_j = (eps * ok[:, 1])[:, None] * (values[:, 1] - flat[e[:, 1]])
        else:
            raise ConfigError(f"exchange must be one of {EXCHANGES}, got {exchange!r}")
        self._record(e, into_i, into_j)
        self.w = apply_flows(flat, e, into_i, into_j).reshape(self.y.shape)
        return self.w

    def _record(self, e: Edges, into_i: FloatArray, into_j: FloatArray) -> None:
        if self.flows is not None and len(e):
            np.add.at(self.flows, (e[:, 0], e[:, 1]), into_i)
            np.add.at(self.flows, (e[:, 1], e[:, 0]), into_j)

    def remove(self, robots) -> None:
        """Take failed ``robots`` out of the consensus and restore ``Σ_live y = Σ_live φ``.

        Every neighbour i returns the net amount it received from a failed robot j (``y_i −= F_ij``),
        and j's own value is reset to ``φ_j``: with a conservative exchange (``F_ji = −F_ij``) the total
        is unchanged and the failed robot holds exactly its own term, so the survivors' values sum to
        the survivors' terms. Needs ``track_flows=True``.
        """
        if self.flows is None:
            raise RuntimeError("ConsensusFilter.remove needs track_flows=True (set at construction)")
        robots = np.atleast_1d(np.asarray(robots, dtype=np.intp))
        n = self.y.shape[0]
        flat = self.y.reshape(n, -1)
        for j in robots:
            flat -= self.flows[:, j]
            self.flows[:, j] = 0.0
            self.flows[j, :] = 0.0
            flat[j] = self._phi[j].reshape(-1)

    def update(self, x_next: States, phi_next: Locals | None = None) -> Locals:
        """``y ← w + φ(x⁺) − φ(x)`` after the robots moved; returns the new ``y``. ``phi_next``: ``φ(x⁺)``
        if the caller has it (the shield: as its filter computes it, :meth:`SafetyFilter.phi`)."""
        if self.w is None:
            raise RuntimeError("ConsensusFilter.update before mix(edges)")
        phi_next = self._barrier.phi(x_next) if phi_next is None else phi_next
        self.y = self.w + (phi_next - self._phi)
        self._phi = phi_next
        self.w = None
        return self.y

    @property
    def phi(self) -> Locals:
        """``φ(x)`` at the current state (cached from the last reset/update)."""
        return self._phi
