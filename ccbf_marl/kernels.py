"""Fused filter (sampled, continuous and off modes) for the unicycle under the built-in radial barriers.

The general filter (:mod:`ccbf_marl.safety_filter`) is written for any barrier and model and spends most
of its time in numpy's per-call overhead (tens of small array operations per call). For the case that
matters most — sampled mode, unicycle, the OR or Gaussian-probability barrier — this module does the same
computation robot by robot in one pass:

    ω ← clip(ω_nom);  d ← displacement(θ, ω);  D² ← the admissible disc of the barrier;
    [v_lo, v_hi] ← {v : ‖p − o + v·d‖² ≤ D²} ∩ [0, v_max];  v ← clip(v_nom, v_lo, v_hi);
    verify the exact condition at v; else fall back to v = 0 if that verifies, else report infeasible.

Two implementations with identical semantics: a numba kernel (``pip install ccbf-marl[fast]``), used
when numba imports, and a numpy one otherwise; ``tests/ccbf_marl/test_kernels.py`` holds both to the
general filter. Why numba: at n = 8 numpy's ~1 µs per call alone exceeds the 10 µs budget of a whole
call; a compiled loop costs ~10 ns per robot.
"""

from __future__ import annotations

import math
import os
import time
import types

import numpy as np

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
    """φ at the position ``(x, y)`` of the radial barrier with parameters ``P`` (``OrBarrier.phi``:
    ``max(r² − ‖p − o‖², 0)``; ``RadialProbabilityBarrier.phi``: ``log(1 − p_max·e^{−‖p − o‖²/R²})``).
    :func:`formulas_match` holds it to the barrier object's own ``phi``."""
    px, py = x - P[1], y - P[2]
    q2 = px * px + py * py
    if P[0] == 0.0:
        return max(P[3] - q2, 0.0)
    return math.log1p(-P[5] * math.exp(-q2 / P[3]))


def _outer_k(c, P):
    """Φ(c) of the radial barrier with parameters ``P`` (``c − ε``, or ``1 − q − ε − e^c``), and |Φ'(c)|.
    :func:`formulas_match` holds it to the barrier object's own ``outer``."""
    if P[0] == 0.0:
        return c - P[4], 1.0
    e = math.exp(c)
    return 1.0 - P[6] - P[4] - e, e


def _robot(x, y, th, w, phi, v_raw, om_raw, n, rho, gamma, dt, vmax, wmax, P, mode):
    """One robot (plain Python floats; compiled by numba when available). Returns (v, ω, status, est,
    |Δv|, clipped, dx, dy). ``mode``: OFF (sanitise and clip only), SAMPLED (``w`` is the mixed value) or
    CONTINUOUS (eq. 16; ``w`` is the robot's y). ``(dx, dy)`` is the unit-speed arc ``d(θ, ω)`` the
    sampled mode predicted with (``envs.swarm_comm.shielded_kernels`` moves the robot along it), NaN where
    none was computed."""
    kind, ox, oy, s2, eps = P[0], P[1], P[2], P[3], P[4]
    # estimate Σ_m Φ_m(n·w) and the fallback's verdict (it keeps φ: Φ(nw) ≥ ρΦ(nw) ⟺ Φ(nw) ≥ 0)
    est = _outer_k(n * w, P)[0]
    rhs = rho * est
    zero_ok = _holds(x, y, 0.0, 0.0, 0.0, w, phi, n, rhs, P)   # the fallback keeps φ: Φ(nw) ≥ ρΦ(nw)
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
    half = 0.5 * om * dt
    sinc = math.sin(half) / half if half != 0.0 else 1.0
    s = dt * sinc
    dx, dy = s * math.cos(th + half), s * math.sin(th + half)
    # the admissible disc ‖p⁺ − o‖² ≤ D² (OrBarrier / RadialProbabilityBarrier.sampled_sq_radius)
    if kind == 0.0:
        tau = (rho * (n * w - eps) + eps) / n - w + phi
        d2 = math.inf if tau <= 0.0 else s2 - tau
    else:
        arg = (1.0 - P[6] - eps) - rhs
        if arg <= 0.0:
            d2 = -1.0
        else:
            tau = math.log(arg) / n - w + phi
            if tau >= 0.0:
                d2 = math.inf
            else:
                d2 = -s2 * math.log(-math.expm1(tau) / P[5])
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
        if not zero_ok:
            status = INFEASIBLE
    if v != v_nom and _holds(x, y, v_nom, dx, dy, w, phi, n, rhs, P):
        v = v_nom  # a nominal that meets the condition is kept (the closed form may round a boundary case)
        status = CLIPPED if clipped else OK
    return v, om, status, est, abs(v - v_nom), clipped, dx, dy


def _continuous(x, y, th, yi, v_nom, om, n, gamma, vmax, P, est, status, clipped):
    """Eq. (16) for the unicycle: ``a_v·v ≥ b`` with ``a_v = Φ'(n y)·∂φ/∂p·(cos θ, sin θ)`` (ω does not
    enter: φ depends on the position only) and ``b = −γ·Φ(n y)``; v nearest the nominal in [0, v_max]."""
    kind, ox, oy, s2 = P[0], P[1], P[2], P[3]
    rx, ry = x - ox, y - oy
    q2 = rx * rx + ry * ry
    if kind == 0.0:
        gx, gy = (-2.0 * rx, -2.0 * ry) if q2 <= s2 else (0.0, 0.0)   # d_φ of eq. (20)
        dphi_outer = 1.0
    else:
        p = P[5] * math.exp(-q2 / s2)
        c = 2.0 * p / (s2 * (1.0 - p))                                 # ∂/∂p log(1 − p(x))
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


def _run(x, w, phi, u, n, rho, gamma, dt, vmax, wmax, P, mode, out_u, out_status, out_est, out_delta,
         out_flags):
    """Every row through ``_row`` (the compiled ``_robot`` in the builds below; the plain one in
    ``_run_py``), over ``prange`` (threaded in the threaded build)."""
    for i in prange(x.shape[0]):
        v, om, st, est, dv, cl, _, _ = _row(x[i, 0], x[i, 1], x[i, 2], w[i], phi[i], u[i, 0], u[i, 1], n,
                                            rho, gamma, dt, vmax, wmax, P, mode)
        out_u[i, 0] = v
        out_u[i, 1] = om
        out_status[i] = st
        out_est[i] = est
        out_delta[i] = dv
        out_flags[i, 0] = cl                                   # clipped
        out_flags[i, 1] = dv > 0.0 and st != INVALID_NOMINAL   # intervened


def copy_function(fn, name: str, **globals_):
    """A copy of ``fn`` named ``name``, with ``globals_`` replacing some of its globals.

    Numba keys its on-disk cache by a function's qualified name, so each build of one source (serial,
    threaded) needs a name of its own, or each overwrites the other's cache and every new process compiles
    again. And a closure over numba dispatchers cannot be cached at all (a dispatcher's pickle holds a
    per-process id), hence module-level loops whose pieces are globals, swapped here for the plain build."""
    g = types.FunctionType(fn.__code__, {**fn.__globals__, **globals_}, name, fn.__defaults__, fn.__closure__)
    g.__qualname__ = name
    return g


class BuildChooser:
    """Runs the faster of two builds that give the same bits, a serial one (0) and a threaded one (1),
    by timing them as they run.

    Threads pay only where the other cores are free. On this project's 2-core machine two runs of
    ``scripts/bench_speed.py`` ten minutes apart timed the threaded fused step at 1024 × 8 at 1376 and
    5642 µs, and the threaded filter at n = 1000 at 88 and 248 µs, while their serial rows agreed
    (58 µs at 1 × 8): the host had the second core busy elsewhere, and the loop's end waits for its
    slowest thread. So each build's first call (compile or cache load) is left untimed, each is timed
    once more, then the faster one runs, its time a moving average, and every ``probe_every``-th call
    runs the other one, whose time is that latest call, so that a change of conditions switches back."""

    def __init__(self, probe_every: int = 50) -> None:
        self.probe_every = probe_every
        self.calls, self.seen, self.time = 0, [0, 0], [math.inf, math.inf]

    def pick(self) -> int:
        """The build to run next (0 serial, 1 threaded)."""
        self.calls += 1
        for b in (0, 1):
            if self.seen[b] < 2:
                return b
        best = int(self.time[1] < self.time[0])
        return 1 - best if self.calls % self.probe_every == 0 else best

    def record(self, build: int, seconds: float) -> None:
        """The wall time of a call of ``build`` (0 or 1)."""
        self.seen[build] += 1
        if self.seen[build] == 1:                # compile or cache load: not the loop's speed
            return
        faster = int(self.time[1] < self.time[0])
        if build == faster and math.isfinite(self.time[build]):
            self.time[build] = 0.8 * self.time[build] + 0.2 * seconds
        else:                                    # a probe, or a build's first timed call
            self.time[build] = seconds


_THREADS_PID: int | None = None   # the process that has run a threaded build


def threads_ok() -> bool:
    """Whether a threaded build may run in this process; if so, the process is noted as one that has
    run threads (ask only where one is about to run).

    Numba's threads run on GNU OpenMP here (its ``omp`` layer), and GNU OpenMP is not fork-safe: a
    process forked from one that has run a threaded loop is terminated by numba at its first threaded
    loop ("fork() called from a process already using GNU OpenMP"). So a fork of a process that has run
    threads (``multiprocessing``'s default start on Linux, ``SubprocVecEnv(start_method="fork")``)
    runs every loop serial: the same bits. Spawned processes start afresh."""
    global _THREADS_PID
    pid = os.getpid()
    if _THREADS_PID is None:
        _THREADS_PID = pid
    return _THREADS_PID == pid


def run_chosen(choosers: dict, key, builds, *args) -> None:
    """``builds[c](*args)`` with ``c`` the choice of ``choosers[key]`` (a :class:`BuildChooser`, made on
    first use), timed for it; the serial build where threads may not run (:func:`threads_ok`)."""
    if not threads_ok():
        builds[0](*args)
        return
    chooser = choosers.get(key)
    if chooser is None:
        if len(choosers) > 256:                  # many batch shapes: start over rather than grow
            choosers.clear()
        chooser = choosers[key] = BuildChooser()
    b = chooser.pick()
    t0 = time.perf_counter()
    builds[b](*args)
    chooser.record(b, time.perf_counter() - t0)


PARALLEL_MIN_ROWS = 20_000   # below this numba's thread pool costs more than it saves (the light loops)
# the filter's threaded build is a candidate from this many rows (BuildChooser picks): its rows are heavy
# enough (sin, sincos, sqrt, division) for two threads to pay on 2 cores with the second core free: 1.2×
# the serial speed at 100 rows, 1.6× at 300, 1.8× at 1000
FILTER_PARALLEL_MIN_ROWS = 256
_FILTER_CHOOSERS: dict = {}

if numba is not None:
    _phi_k = numba.njit(cache=True)(_phi_k)
    _outer_k = numba.njit(cache=True)(_outer_k)
    _holds = numba.njit(cache=True)(_holds)          # _robot (compiled or not) calls the compiled ones
    _continuous = numba.njit(cache=True)(_continuous)
    _robot_jit = numba.njit(cache=True, fastmath=False)(_robot)
    _row, prange = _robot_jit, numba.prange
    _run_jit = numba.njit(cache=True, fastmath=False)(_run)
    # rows are independent, so the parallel loop gives bit-identical results
    _run_par = numba.njit(cache=True, fastmath=False, parallel=True)(copy_function(_run, "_run_threaded"))
else:  # pragma: no cover
    _run_jit = _run_par = None
_run_py = copy_function(_run, "_run_py", _row=_robot, prange=range)   # the plain loop (tests, no numba)


def sampled_unicycle_radial(x, w, phi, u, n, rho, dt, vmax, wmax, params, backend="auto", mode=SAMPLED,
                            gamma=0.0):
    """The fused filter for all rows.

    Returns ``u (N, 2)``, ``status (N,) int8``, ``estimate (N,)``, ``delta (N,)`` (``|v − v_nom|``: ω is
    never changed beyond its clip), ``clipped (N,) bool`` and ``intervened (N,) bool`` (``delta > 0`` on
    a valid nominal).

    Args:
        x: ``(N, 3)`` poses; w: ``(N,)`` mixed consensus values; phi: ``(N,)`` φ at x; u: ``(N, 2)`` nominals.
        n: swarm size; rho: ``exp(−nγdt)``; params: the barrier's ``radial_params``.
        backend: ``"auto"`` (numba if installed), ``"numba"`` or ``"python"`` (the same loop uncompiled,
            for tests).
        mode: ``SAMPLED`` (``w`` the mixed values), ``CONTINUOUS`` (eq. 16 with ``gamma``; ``w`` the
            robots' y) or ``OFF`` (the same sanitising, clipping and telemetry, no filtering).
    """
    N = x.shape[0]
    out_u = np.empty((N, 2))
    out_status = np.empty(N, dtype=np.int8)
    out_est = np.empty(N)
    out_delta = np.empty(N)
    out_flags = np.empty((N, 2), dtype=np.bool_)
    if backend == "numba" and _run_jit is None:
        raise ImportError("backend='numba' needs numba: pip install 'ccbf-marl[fast]'")
    # (writable: an env's poses may come as a read-only view, a type of its own to numba, compiled again)
    args = (np.require(x, np.float64, ("C", "W")), np.ascontiguousarray(w, dtype=np.float64),
            np.ascontiguousarray(phi, dtype=np.float64), np.ascontiguousarray(u, dtype=np.float64),
            float(n), float(rho), float(gamma), float(dt), float(vmax), float(wmax), params, int(mode), out_u,
            out_status, out_est, out_delta, out_flags)
    if backend not in ("auto", "numba") or _run_jit is None:
        _run_py(*args)
    elif backend == "auto" and N >= FILTER_PARALLEL_MIN_ROWS and numba.get_num_threads() > 1:
        run_chosen(_FILTER_CHOOSERS, N, (_run_jit, _run_par), *args)
    else:
        _run_jit(*args)
    return out_u, out_status, out_est, out_delta, out_flags[:, 0], out_flags[:, 1]


def formulas_match(params, phi, outer) -> bool:
    """Whether the kernel's φ and Φ for ``params`` (:func:`_phi_k`, :func:`_outer_k`) are those of ``phi``
    (states ``(m, 3)`` → ``(m, 1, 1)``) and ``outer`` (``(m, 1, 1)`` → ``(m, 1)``), a barrier object's own.

    Checked on a fixed battery: positions uniform in the disc of 3 radii about the centre, on the circle
    itself, and far away; values of ``c`` of both signs at the scales ``n·y`` takes. Equal to the rounding
    (numpy's ``exp`` may differ from libm's by an ulp): a barrier whose formulas differ (a subclass that
    declares the closed form but changes φ, parameters edited after construction) fails by far more.
    """
    rng = np.random.default_rng(0)
    r = math.sqrt(params[3])
    ang = rng.uniform(-math.pi, math.pi, 320)
    rad = np.concatenate([3.0 * r * np.sqrt(rng.uniform(0.0, 1.0, 192)), np.full(64, r),
                          rng.uniform(10.0, 1e3, 64) * r])
    xs = np.column_stack([params[1] + rad * np.cos(ang), params[2] + rad * np.sin(ang), ang])
    c = np.concatenate([rng.uniform(-30.0, 1.0, 128), rng.uniform(-1.0, 1.0, 64) * params[3] * 100.0])
    try:
        b_phi = np.asarray(phi(xs), dtype=np.float64).reshape(len(xs))
        b_out = np.asarray(outer(c[:, None, None]), dtype=np.float64).reshape(len(c))
    except (ValueError, TypeError):          # a shape other than one scalar term: not this kernel's barrier
        return False
    k_phi = np.array([_phi_k(float(x), float(y), params) for x, y in xs[:, :2]])
    k_out = np.array([_outer_k(float(v), params)[0] for v in c])
    eps = float(np.finfo(np.float64).eps)

    def close(a, b):
        return bool(np.all(np.abs(a - b) <= 8.0 * eps * (np.abs(a) + np.abs(b)) + 1e-300))

    return close(k_phi, b_phi) and close(k_out, b_out)


HAVE_NUMBA = numba is not None
