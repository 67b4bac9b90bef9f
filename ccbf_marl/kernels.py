"""The compiled filter (sampled, continuous and off modes) for the unicycle under the built-in barriers,
robot by robot in one pass (sampled mode):

    ω ← clip(ω_nom);  d ← displacement(θ, ω);  D² ← the admissible disc of the barrier;
    [v_lo, v_hi] ← {v : ‖p − o + v·d‖² ≤ D²} ∩ [0, v_max];  v ← clip(v_nom, v_lo, v_hi);
    verify the exact condition at v; else fall back to v = 0 if that verifies, else report infeasible.

The numba backend's mirror (docs/design.md §4) of :class:`ccbf_marl.safety_filter.SafetyFilter`
(``_sampled``, ``_continuous``, ``condition_holds``), :func:`ccbf_marl.solvers.line_disc_interval` and the
built-in barriers' ``phi`` and ``sampled_sq_radius``, held to them by ``tests/ccbf_marl/test_kernels.py``
and ``tests/test_backends.py``. Why compiled: at n = 8 the numpy filter is dozens of small array calls,
each paying numpy's fixed cost per call; here one loop visits each robot once.
"""

from __future__ import annotations

import math

import numpy as np

from ccbf_marl import dynamics, threads
from ccbf_marl.barriers import builtin
from ccbf_marl.barriers.builtin import DISC
from ccbf_marl.solvers import CLIPPED, INFEASIBLE, INVALID_NOMINAL, OK, SHRINK

# Units of rounding the verification of the condition allows, relative to the quantities involved
# (safety_filter's module docstring): lhs ≥ rhs − ROUNDING·(|lhs| + |rhs| + n·|Φ'(c)|·(|w| + |φ⁺| + |φ|)).
ROUNDING = 8.0 * float(np.finfo(np.float64).eps)

try:  # optional compiled path
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

OFF, SAMPLED, CONTINUOUS = 0, 1, 2
MODE_CODES = {"off": OFF, "sampled": SAMPLED, "continuous": CONTINUOUS}   # the filter's mode names → codes


def _phi_k(x, y, P):
    """φ at the position ``(x, y)`` of the radial barrier with parameters ``P`` (its ``radial_params``, a
    ``builtin.RADIAL_PARAMS`` record: ``OrBarrier.phi``, ``max(r² − ‖p − o‖², 0)``, or
    ``RadialProbabilityBarrier.phi``, ``log(1 − p_max·e^{−‖p − o‖²/R²})``).
    :func:`ccbf_marl.backend.formulas_match` holds it to the barrier object's own ``phi``."""
    p = P[0]
    if p["kind"] == DISC:
        return disc_phi(x - p["ox"], y - p["oy"], p["r2"])
    return gaussian_log_failure(x - p["ox"], y - p["oy"], p["r2"], p["p_max"])


def _outer_k(c, P):
    """Φ(c) of the radial barrier with parameters ``P`` (``c − ε``, or ``1 − q − ε − e^c``), and |Φ'(c)|.
    :func:`ccbf_marl.backend.formulas_match` holds it to the barrier object's own ``outer``."""
    p = P[0]
    if p["kind"] == DISC:
        return c - p["eps"], 1.0
    e = math.exp(c)
    return 1.0 - p["q"] - p["eps"] - e, e


def _robot(x, y, th, w, phi, v_raw, om_raw, n, rho, gamma, dt, vmax, wmax, P, mode):
    """One robot (plain Python floats; compiled by numba when available). Returns (v, ω, status, est,
    |Δv|, clipped, dx, dy). ``mode``: OFF (sanitise and clip only), SAMPLED (``w`` is the mixed value) or
    CONTINUOUS (eq. 16; ``w`` is the robot's y). ``(dx, dy)`` is the unit-speed arc ``d(θ, ω)`` the
    sampled mode predicted with, NaN where none was computed."""
    p = P[0]
    ox, oy, s2, eps = p["ox"], p["oy"], p["r2"], p["eps"]
    # estimate Σ_m Φ_m(n·w) and the fallback's verdict (it keeps φ: Φ(nw) ≥ ρΦ(nw) ⟺ Φ(nw) ≥ 0)
    est = _outer_k(n * w, P)[0]
    rhs = rho * est
    om_ok = math.isfinite(om_raw)
    om = min(max(om_raw if om_ok else 0.0, -wmax), wmax)
    if not (om_ok and math.isfinite(v_raw)):
        return 0.0, om, INVALID_NOMINAL, est, 0.0, False, math.nan, math.nan
    v_nom = min(max(v_raw, 0.0), vmax)
    clipped = v_nom != v_raw or om != om_raw
    status = CLIPPED if clipped else OK
    if mode == OFF:
        return v_nom, om, status, est, 0.0, clipped, math.nan, math.nan
    if mode == CONTINUOUS:
        v, om, status, est, dv, clipped = _continuous(x, y, th, w, v_nom, om, n, gamma, vmax, P, est, status,
                                                      clipped)
        return v, om, status, est, dv, clipped, math.nan, math.nan
    dx, dy = arc(om, th, dt)             # the reference's own formula (ccbf_marl.dynamics.arc), compiled
    # the admissible disc ‖p⁺ − o‖² ≤ D² (OrBarrier / RadialProbabilityBarrier.sampled_sq_radius)
    if p["kind"] == DISC:
        tau = (rho * (n * w - eps) + eps) / n - w + phi
        d2 = math.inf if tau <= 0.0 else s2 - tau
    else:
        arg = (1.0 - p["q"] - eps) - rhs
        if arg <= 0.0:
            d2 = -1.0
        else:
            tau = math.log(arg) / n - w + phi
            if tau >= 0.0:
                d2 = math.inf
            else:
                d2 = -s2 * math.log(-math.expm1(tau) / p["p_max"])
    rx, ry = x - ox, y - oy
    lo, hi, ok = 0.0, vmax, True
    if d2 != math.inf:
        A = dx * dx + dy * dy
        B = rx * dx + ry * dy
        C = rx * rx + ry * ry - d2
        disc = B * B - A * C
        zero_geo = C <= 0.0
        if disc >= 0.0 and A > 0.0:
            sq = math.sqrt(disc)
            qq = -(B + math.copysign(sq, B))
            r1 = qq / A
            r2 = C / qq if qq != 0.0 else r1
            vlo, vhi = min(r1, r2), max(r1, r2)
            ok = True
        else:
            vlo, vhi = 0.0, 0.0
            ok = zero_geo
        if zero_geo:
            vlo, vhi = min(vlo, 0.0), max(vhi, 0.0)
        if vhi > 0.0:
            vhi = max(vhi * (1.0 - SHRINK) - SHRINK * 1e-3, 0.0)
        lo, hi = max(vlo, 0.0), min(vhi, vmax)
        ok = ok and lo <= hi
    v = min(max(v_nom, lo), hi) if ok else 0.0
    if ok:  # verify the exact condition at v with the model's one-step map
        ok = _holds(x, y, v, dx, dy, w, phi, n, rhs, P)
    if not ok:
        v = 0.0
        if not _holds(x, y, 0.0, 0.0, 0.0, w, phi, n, rhs, P):   # the fallback keeps φ: Φ(nw) ≥ ρΦ(nw)
            status = INFEASIBLE
    if v != v_nom and _holds(x, y, v_nom, dx, dy, w, phi, n, rhs, P):
        v = v_nom  # a nominal that meets the condition is kept (the closed form may round a boundary case)
        status = CLIPPED if clipped else OK
    return v, om, status, est, abs(v - v_nom), clipped, dx, dy


def _continuous(x, y, th, yi, v_nom, om, n, gamma, vmax, P, est, status, clipped):
    """Eq. (16) for the unicycle: ``a_v·v ≥ b`` with ``a_v = Φ'(n y)·∂φ/∂p·(cos θ, sin θ)`` (ω does not
    enter: φ depends on the position only) and ``b = −γ·Φ(n y)``; v nearest the nominal in [0, v_max]."""
    p = P[0]
    rx, ry, s2 = x - p["ox"], y - p["oy"], p["r2"]
    q2 = rx * rx + ry * ry
    if p["kind"] == DISC:
        gx, gy = (-2.0 * rx, -2.0 * ry) if q2 <= s2 else (0.0, 0.0)   # d_φ of eq. (20)
        dphi_outer = 1.0
    else:
        prob = p["p_max"] * math.exp(-q2 / s2)
        c = 2.0 * prob / (s2 * (1.0 - prob))                           # ∂/∂p log(1 − p(x))
        gx, gy = c * rx, c * ry
        dphi_outer = -math.exp(n * yi)
    av = dphi_outer * (gx * math.cos(th) + gy * math.sin(th))
    b = -gamma * est
    lo, hi = 0.0, vmax
    if av > 0.0:
        lo = max(b / av, 0.0)
    elif av < 0.0:
        hi = min(b / av, vmax)
    ok = (lo <= hi) if av != 0.0 else (b <= 0.0)
    v = min(max(v_nom, lo), hi) if ok else 0.0
    if ok:
        ok = av * v >= b - ROUNDING * (abs(b) + abs(av) * abs(v))
    if not ok:
        v = 0.0
        status = INFEASIBLE
    return v, om, status, est, abs(v - v_nom), clipped


def _holds(x, y, v, dx, dy, w, phi, n, rhs, P):
    """The sampled condition at speed v, to the rounding of the quantities involved
    (SafetyFilter.condition_holds for one robot; the next value ``w + (φ⁺ − φ)`` as the consensus forms
    it)."""
    phi1 = _phi_k(x + v * dx, y + v * dy, P)
    lhs, grad = _outer_k(n * (w + (phi1 - phi)), P)
    scale = abs(lhs) + abs(rhs) + grad * n * (abs(w) + abs(phi1) + abs(phi))
    return lhs >= rhs - ROUNDING * scale


def _phi_rows(x, P, out):
    """:func:`_phi_k` of every row of ``x`` into ``out`` ``(N, 1, 1)`` (:func:`radial_phi`; returning it would
    cost numba an unpickle per call)."""
    for i in range(x.shape[0]):
        out[i, 0, 0] = _phi_k(x[i, 0], x[i, 1], P)


def _run(x, w, phi, u, n, rho, gamma, dt, vmax, wmax, P, mode, out_u, out_status, out_est, out_delta,
         out_clipped, out_intervened):
    """Every row through :func:`_robot`; returns how many rows have a non-finite state or value (skipped)."""
    bad = 0
    for i in range(x.shape[0]):
        if not (math.isfinite(x[i, 0]) and math.isfinite(x[i, 1]) and math.isfinite(x[i, 2])
                and math.isfinite(w[i, 0, 0])):
            bad += 1
            continue
        v, om, st, est, dv, cl, _, _ = _robot(x[i, 0], x[i, 1], x[i, 2], w[i, 0, 0], phi[i, 0, 0], u[i, 0],
                                              u[i, 1], n, rho, gamma, dt, vmax, wmax, P, mode)
        out_u[i, 0], out_u[i, 1], out_status[i], out_est[i], out_delta[i] = v, om, st, est, dv
        out_clipped[i], out_intervened[i] = cl, dv > 0.0 and st != INVALID_NOMINAL
    return bad


def _run_blocks(blocks, x, w, phi, u, n, rho, gamma, dt, vmax, wmax, P, mode, out_u, out_status, out_est,
                out_delta, out_clipped, out_intervened):
    """:func:`_run` on ``blocks`` contiguous blocks of rows, one per thread (:mod:`ccbf_marl.threads`)."""
    size, bad = -(-x.shape[0] // blocks), 0
    for b in numba.prange(blocks):
        r = slice(b * size, (b + 1) * size)
        bad += _run(x[r], w[r], phi[r], u[r], n, rho, gamma, dt, vmax, wmax, P, mode, out_u[r], out_status[r],
                    out_est[r], out_delta[r], out_clipped[r], out_intervened[r])
    return bad


# the unicycle's formulas, the reference's own functions (compiled below): the filter predicts with
# exactly the move the env's compiled step makes (envs.swarm_comm.world_kernels uses these too)
arc, wrap_angle = dynamics.arc, dynamics.wrap_angle
disc_phi, gaussian_log_failure = builtin.disc_phi, builtin.gaussian_log_failure   # the barriers' φ

if numba is not None:
    # (inlined: numba does not inline calls between compiled functions, and a call per robot dominated)
    inline = numba.njit(cache=True, inline="always")
    arc, wrap_angle = inline(dynamics.arc), inline(dynamics.wrap_angle)
    disc_phi, gaussian_log_failure = inline(builtin.disc_phi), inline(builtin.gaussian_log_failure)
    _phi_k, _outer_k, _holds, _continuous, _robot = map(inline, (_phi_k, _outer_k, _holds, _continuous,
                                                                 _robot))
    _run, _phi_rows = numba.njit(cache=True)(_run), numba.njit(cache=True)(_phi_rows)
    _run_blocks = numba.njit(cache=True, parallel=True)(_run_blocks)


def sampled_unicycle_radial(x, w, phi, u, n, rho, dt, vmax, wmax, params, mode=SAMPLED, gamma=0.0):
    """The compiled filter for all rows (the numba backend's mirror of :class:`~ccbf_marl.safety_filter.
    SafetyFilter` for the unicycle under the built-in radial barriers). Returns ``u (N, 2)``, ``status (N,)
    int8``, ``estimate (N,)``, ``delta (N,)`` (``|v − v_nom|``: ω is never changed beyond its clip),
    ``clipped (N,) bool``, ``intervened (N,) bool`` (``delta > 0`` on a valid nominal).

    Args: ``x`` ``(N, 3)`` poses; ``w`` and ``phi`` ``(N, 1, 1)``: mixed values, φ at x; ``u`` ``(N, 2)``
    nominals; ``n`` swarm size; ``rho`` ``exp(−nγdt)``; ``params`` the barrier's ``radial_params``; ``mode``
    ``SAMPLED`` (``w`` mixed), ``CONTINUOUS`` (eq. 16 with ``gamma``; ``w`` the robots' y) or ``OFF`` (the
    same sanitising, clipping and telemetry, no filtering)."""
    if numba is None:
        raise ImportError("the compiled filter needs numba: pip install 'ccbf-marl[fast]'")
    N = x.shape[0]
    out_u, out_status, out_est = np.empty((N, 2)), np.empty(N, dtype=np.int8), np.empty(N)
    out_delta, out_clipped, out_intervened = np.empty(N), np.empty(N, dtype=np.bool_), np.empty(N, np.bool_)
    args = (np.ascontiguousarray(x, dtype=np.float64),   # (read-only poses: a type of its own, compiled once)
            np.ascontiguousarray(w, dtype=np.float64),
            np.ascontiguousarray(phi, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
            float(n), float(rho), float(gamma), float(dt), float(vmax), float(wmax), params, int(mode), out_u,
            out_status, out_est, out_delta, out_clipped, out_intervened)
    if threads.run(_run, _run_blocks, N, args):   # (numba's threads cannot raise: the count comes back)
        raise ValueError("a non-finite state or consensus value")   # (SafetyFilter names the robot)
    return out_u, out_status, out_est, out_delta, out_clipped, out_intervened


def radial_phi(x, params):
    """``(N, 1, 1)`` φ of a built-in radial barrier (the mirror of ``OrBarrier.phi`` and
    ``RadialProbabilityBarrier.phi``) from its ``radial_params``, at the rows of ``x`` ``(N, ≥ 2)``."""
    out = np.empty((x.shape[0], 1, 1))
    _phi_rows(np.ascontiguousarray(x, dtype=np.float64), params, out)
    return out


HAVE_NUMBA = numba is not None   # whether the compiled mirror can run here (ccbf_marl.backend decides)
