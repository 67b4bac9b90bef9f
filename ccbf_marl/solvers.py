"""Exact small projections, vectorised over robots, and an OSQP adapter for the general QP.

Every routine solves *one small problem per row* and returns ``(u, ok)``: the minimiser and a
``(n,)`` mask of the rows where the feasible set is non-empty. Callers must still verify the answer
against the original constraint (:mod:`ccbf_marl.safety_filter` does).

Why hand-written: the per-robot QPs of eq. (16) have 2 variables and one constraint; a general QP
solver's fixed cost per problem is orders of magnitude above these closed forms (``scripts/bench_filter.py``
times a per-robot OSQP loop against them).
OSQP stays available (``solver="osqp"``) for the general case and as a cross-check in the tests.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys

import numpy as np
import osqp
import scipy.sparse as sp

from ccbf_marl.types import BoolArray, FloatArray

# -- statuses: codes in arrays, names at the edge ---------------------------------------------------
OK, CLIPPED, INFEASIBLE, SOLVER_FAILED, INVALID_NOMINAL, ROBOT_FAILED = range(6)
STATUS_NAMES = ("ok", "clipped", "infeasible", "solver_failed", "invalid_nominal", "robot_failed")
FALLBACK_STATUSES = (INFEASIBLE, SOLVER_FAILED)


def is_fallback(status):
    """Rows whose filter found no admissible action (the codes of ``FALLBACK_STATUSES``)."""
    return (status == INFEASIBLE) | (status == SOLVER_FAILED)

# Floating-point slack of the projections: the sets are shrunk by this relative amount so that a
# boundary solution verifies despite rounding. It is far below the barriers' margin (1e-6).
SHRINK = 1e-12


def project_box_halfspace(z: FloatArray, lo: FloatArray, hi: FloatArray, a: FloatArray, b: FloatArray
                          ) -> tuple[FloatArray, BoolArray]:
    """``argmin ‖u − z‖²`` s.t. ``lo ≤ u ≤ hi`` and ``a·u ≥ b``, row by row, exactly.

    KKT: ``u(λ) = clip(z + λa, lo, hi)`` with the smallest ``λ ≥ 0`` such that ``a·u(λ) ≥ b``.
    ``f(λ) = a·u(λ)`` is continuous, non-decreasing and piecewise linear with breakpoints where a
    coordinate reaches a bound, so λ is found exactly by evaluating f at the sorted breakpoints and
    interpolating on the crossing segment. ("Project onto the line, then clip" is wrong whenever the
    clip moves the point off the line.)

    Args:
        z: ``(n, c)`` points to project. lo, hi: ``(c,)`` or ``(n, c)`` box. a: ``(n, c)``. b: ``(n,)``.
    Returns:
        ``u (n, c)`` and ``ok (n,)``; rows with an empty feasible set get ``clip(z)`` and ``ok=False``.
    """
    lo = np.broadcast_to(lo, z.shape)
    hi = np.broadcast_to(hi, z.shape)
    u0 = np.clip(z, lo, hi)
    f0 = np.einsum("ic,ic->i", a, u0)
    umax = np.where(a > 0, hi, lo)
    fmax = np.einsum("ic,ic->i", a, umax)
    need = f0 < b
    ok = ~need | (fmax >= b)
    u = u0.copy()
    rows = np.flatnonzero(need & ok)
    if rows.size:
        zr, ar, lr, hr, br = z[rows], a[rows], lo[rows], hi[rows], b[rows]
        with np.errstate(divide="ignore", invalid="ignore"):
            t = np.concatenate([(lr - zr) / ar, (hr - zr) / ar], axis=1)
        t = np.where(np.isfinite(t) & (t > 0), t, np.inf)
        t = np.sort(t, axis=1)
        t_fin = np.where(np.isfinite(t), t, 0.0)
        # f at each breakpoint (rows × breakpoints); inf breakpoints evaluate like the last finite one
        ut = np.clip(zr[:, None, :] + t_fin[:, :, None] * ar[:, None, :], lr[:, None, :], hr[:, None, :])
        ft = np.einsum("ikc,ic->ik", ut, ar)
        ft = np.where(np.isfinite(t), ft, np.inf)
        k = np.argmax(ft >= br[:, None], axis=1)           # first breakpoint at or past b
        idx = np.arange(rows.size)
        t_hi, f_hi = t_fin[idx, k], ft[idx, k]
        t_lo = np.where(k > 0, t_fin[idx, np.maximum(k - 1, 0)], 0.0)
        f_lo = np.where(k > 0, ft[idx, np.maximum(k - 1, 0)], f0[rows])
        lam = t_lo + (br - f_lo) * (t_hi - t_lo) / (f_hi - f_lo)
        lam = np.where(f_hi - f_lo > 0, lam, t_hi)
        lam = np.minimum(np.maximum(lam, t_lo), t_hi)
        u[rows] = np.clip(zr + lam[:, None] * ar, lr, hr)
    return u, ok


def line_disc_interval(rel: FloatArray, d: FloatArray, d2: FloatArray
                       ) -> tuple[FloatArray, FloatArray, BoolArray]:
    """The interval of ``v`` with ``‖rel + v·d‖² ≤ D²``, row by row.

    ``|d|²v² + 2(rel·d)v + |rel|² − D² ≤ 0``, solved with the cancellation-free quadratic formula.
    ``D² = inf`` gives ``(−inf, inf)``; an empty set gives ``ok=False``. Where ``v = 0`` is admissible
    (``|rel|² ≤ D²``) the interval is widened to contain 0 against rounding: the barrier estimate
    converges to 0, and then ``|rel|² → D²`` and both roots to 0.
    """
    A = np.einsum("ic,ic->i", d, d)
    B = np.einsum("ic,ic->i", rel, d)
    finite = np.isfinite(d2)
    C = np.einsum("ic,ic->i", rel, rel) - np.where(finite, d2, 0.0)
    disc = B * B - A * C
    ok = (disc >= 0.0) & (A > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        sq = np.sqrt(np.where(ok, disc, 0.0))
        qq = -(B + np.copysign(sq, B))                      # roots: qq/A and C/qq
        r1 = np.where(A > 0, qq / A, np.nan)
        r2 = np.where(qq != 0, C / qq, r1)
    zero_ok = finite & (C <= 0.0)
    vlo = np.where(finite, np.minimum(r1, r2), -np.inf)
    vhi = np.where(finite, np.maximum(r1, r2), np.inf)
    vlo = np.where(zero_ok, np.minimum(vlo, 0.0), vlo)
    vhi = np.where(zero_ok, np.maximum(vhi, 0.0), vhi)
    # shrink the upper end (the one a nominal is projected onto) so a boundary solution verifies
    vhi = np.where(finite & (vhi > 0), np.maximum(vhi * (1.0 - SHRINK) - SHRINK * 1e-3, 0.0), vhi)
    ok = ~finite | ok | zero_ok
    return vlo, vhi, ok


def _project_disc(z: FloatArray, c: FloatArray, r: FloatArray) -> FloatArray:
    rel = z - c
    dist = np.linalg.norm(rel, axis=1)
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(dist > r, r / dist, 1.0)
    return c + rel * scale[:, None]


def _in_disc(u: FloatArray, c: FloatArray, r: FloatArray) -> BoolArray:
    return np.sum((u - c) ** 2, axis=1) <= r * r * (1.0 + 4 * SHRINK) + 1e-300


def project_two_discs(z: FloatArray, c0: FloatArray, r0: FloatArray, c1: FloatArray, r1: FloatArray
                      ) -> tuple[FloatArray, BoolArray]:
    """``argmin ‖u − z‖`` over the intersection of two discs (radius ``inf`` = the plane), row by row.

    In the plane the nearest point of ``A ∩ B`` is the projection onto A if that lies in B, else the
    projection onto B if that lies in A, else the nearer of the two points where the circles cross.
    """
    r0 = np.broadcast_to(r0, z.shape[:1]).astype(float)
    r1 = np.broadcast_to(r1, z.shape[:1]).astype(float)
    c0 = np.broadcast_to(c0, z.shape)
    c1 = np.broadcast_to(c1, z.shape)
    already = _in_disc(z, c0, r0) & _in_disc(z, c1, r1)    # keeps the projection idempotent
    r0 = np.where(np.isfinite(r0), r0 * (1.0 - SHRINK), r0)
    r1 = np.where(np.isfinite(r1), r1 * (1.0 - SHRINK), r1)
    p = _project_disc(z, c0, r0)
    q = _project_disc(z, c1, r1)
    p_ok, q_ok = _in_disc(p, c1, r1), _in_disc(q, c0, r0)
    u = np.where(already[:, None], z, np.where(p_ok[:, None], p, q))
    ok = already | p_ok | q_ok
    rows = np.flatnonzero(~ok)
    if rows.size:
        a, b, ra, rb = c0[rows], c1[rows], r0[rows], r1[rows]
        e = b - a
        dist = np.linalg.norm(e, axis=1)
        cross = (dist <= ra + rb) & (dist >= np.abs(ra - rb)) & (dist > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            e = e / dist[:, None]
            t = (ra**2 - rb**2 + dist**2) / (2.0 * dist)
            h = np.sqrt(np.maximum(ra**2 - t**2, 0.0))
        m = a + t[:, None] * e
        perp = np.stack([-e[:, 1], e[:, 0]], axis=1)
        x1, x2 = m + h[:, None] * perp, m - h[:, None] * perp
        zr = z[rows]
        pick = np.sum((x1 - zr) ** 2, axis=1) <= np.sum((x2 - zr) ** 2, axis=1)
        u[rows] = np.where(pick[:, None], x1, x2)
        ok[rows] = cross
    return u, ok


def project_disc_halfspace(z: FloatArray, c: FloatArray, r: FloatArray, a: FloatArray, b: FloatArray
                           ) -> tuple[FloatArray, BoolArray]:
    """``argmin ‖u − z‖`` s.t. ``‖u − c‖ ≤ r`` and ``a·u ≥ b`` in the plane, row by row."""
    r = np.broadcast_to(r, z.shape[:1]).astype(float) * (1.0 - SHRINK)
    c = np.broadcast_to(c, z.shape)
    aa = np.einsum("ic,ic->i", a, a)
    b_eff = b + SHRINK * (1.0 + np.abs(b))

    def in_half(u):
        return np.einsum("ic,ic->i", a, u) >= b

    with np.errstate(divide="ignore", invalid="ignore"):
        step = np.where(aa > 0, np.maximum(b_eff - np.einsum("ic,ic->i", a, z), 0.0) / aa, 0.0)
    p = z + step[:, None] * a                               # projection onto the half-plane
    p_ok = _in_disc(p, c, r) & (in_half(p) | (aa > 0))
    q = _project_disc(z, c, r)
    q_ok = in_half(q)
    u = np.where(p_ok[:, None], p, q)
    ok = p_ok | q_ok
    rows = np.flatnonzero(~ok & (aa > 0))
    if rows.size:
        ar, cr, rr, br = a[rows], c[rows], r[rows], b_eff[rows]
        norm = np.sqrt(aa[rows])
        n_hat = ar / norm[:, None]
        off = (br - np.einsum("ic,ic->i", ar, cr)) / norm     # signed offset of the line a·u = b from c
        h = np.sqrt(np.maximum(rr**2 - off**2, 0.0))
        foot = cr + off[:, None] * n_hat
        perp = np.stack([-n_hat[:, 1], n_hat[:, 0]], axis=1)
        x1, x2 = foot + h[:, None] * perp, foot - h[:, None] * perp
        zr = z[rows]
        pick = np.sum((x1 - zr) ** 2, axis=1) <= np.sum((x2 - zr) ** 2, axis=1)
        u[rows] = np.where(pick[:, None], x1, x2)
        ok[rows] = np.abs(off) <= rr
    return u, ok


_LIBC = ctypes.CDLL(None) if sys.platform != "win32" else None


@contextlib.contextmanager
def quiet_c_stdout():
    """Silence C-level stdout for the duration (fd 1 → /dev/null).

    OSQP 1.x prints "Polishing not needed - no active set detected at optimal point" on every solve
    with an empty active set, ignoring ``verbose=False`` (osqp/osqp issue #785, open). A controller
    that solves at every control step must not spam the user's terminal, so the adapter solves inside this.
    """
    if _LIBC is None:  # pragma: no cover - no fd juggling on Windows
        yield
        return
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        _LIBC.fflush(None)
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


class OSQPBoxHalfspace:
    """All robots' ``min ‖u_i − z_i‖²`` s.t. ``a_i·u_i ≥ b_i``, ``lo ≤ u_i ≤ hi`` as one block-diagonal
    OSQP problem, set up once and updated each call (the sparsity pattern is fixed, explicit zeros kept).

    Answers are checked, never trusted: OSQP's "no solution" iterate is finite garbage and "solved"
    means solved to its tolerance, so a row counts as solved only if OSQP says ``solved`` *and* the
    point verifies against box and constraint within ``tol``.
    """

    def __init__(self, n: int, c: int, lo: FloatArray, hi: FloatArray, eps: float = 1e-10,
                 max_iter: int = 20000) -> None:
        self.n, self.c = n, c
        self.lo, self.hi = np.asarray(lo, float), np.asarray(hi, float)
        N = n * c
        cols = np.arange(N)
        # column j = i*c + k holds a_ik (row i) and the box row n + j
        indices = np.stack([cols // c, n + cols], axis=1).ravel()
        indptr = np.arange(0, 2 * N + 1, 2)
        data = np.ones(2 * N)
        A = sp.csc_matrix((data, indices, indptr), shape=(n + N, N))
        P = sp.identity(N, format="csc")
        self._l = np.concatenate([np.zeros(n), np.tile(self.lo, n)])
        self._u = np.concatenate([np.full(n, np.inf), np.tile(self.hi, n)])
        self.prob = osqp.OSQP()
        self.prob.setup(P, np.zeros(N), A, self._l, self._u, eps_abs=eps, eps_rel=eps, polishing=True,
                        max_iter=max_iter, verbose=False)
        self.eps = eps
        self.tol = 1e3 * eps

    def solve(self, z: FloatArray, a: FloatArray, b: FloatArray) -> tuple[FloatArray, BoolArray, str]:
        """Returns ``u (n, c)``, a per-row verified mask, and OSQP's status text."""
        Ax = np.stack([a.ravel(), np.ones(a.size)], axis=1).ravel()
        self._l[: self.n] = b
        self.prob.update(q=-z.ravel(), l=self._l, Ax=Ax)
        with quiet_c_stdout():
            res = self.prob.solve(raise_error=False)
        status = str(res.info.status)
        x = np.asarray(res.x, dtype=float).reshape(self.n, self.c)
        good = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        x = np.clip(x, self.lo, self.hi)                    # within tolerance of the box: snap onto it
        verified = (np.all(np.isfinite(x), axis=1) & good
                    & (np.einsum("ic,ic->i", a, x) >= b - self.tol * (1.0 + np.abs(b))))
        return x, verified, status
