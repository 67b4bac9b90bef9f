"""The per-robot safety filter of eq. (16), for all robots in one call.

Robot i's decision uses only its own state ``x_i``, its own consensus value (``y_i``, or the mixed
``w_i`` that its neighbours' messages gave it) and its own nominal action: every array below is
processed row by row and no row reads another (``tests/ccbf_marl/test_locality.py`` proves it).

Modes:

* ``"continuous"`` — eq. (16) as written: ``min ‖u − k‖²`` s.t.
  ``Σ_m ∇Φ_m(n y_im)ᵀ (∂φ_im/∂x) g(x_i) u ≥ −γ Σ_m Φ_m(n y_im)``, u in its bounds. Enforced once per
  step this keeps ``B ≥ 0`` only for small enough ``n·γ·dt`` (docs/design.md §3): it warns when
  ``n·γ·dt ≥ 1``.
* ``"sampled"`` (default) — the exact sampled-time condition of docs/design.md §3:
  ``Σ_m Φ_m(n·(w_im + φ_im(x_i⁺(u)) − φ_im(x_i))) ≥ ρ·Σ_m Φ_m(n·w_im)``, ``ρ = exp(−n·γ·dt)``, with
  ``x_i⁺(u)`` the model's own one-step map. For the unicycle the filter keeps ω (clipped) and picks
  the admissible v nearest the nominal; for the single integrator it projects u onto the admissible
  set. Radial barriers (the built-ins) give a disc, projected onto in closed form; any other barrier
  gets a bisection along the segment from the fallback (which is admissible whenever the robot's
  estimate is ≥ 0) to the nominal.
* ``"off"`` — no filtering; the nominal is still sanitised (non-finite → fallback, out of bounds →
  clipped) so nothing invalid reaches the env.

Every answer is re-verified against the original condition and the bounds; a row that fails gets the
model's fallback (unicycle: stop and keep turning; single integrator: stand still) and a status. The
general path verifies on the barrier object itself (its ``phi`` and ``outer``). The compiled kernel runs
only for a barrier whose class declares its closed form
(:attr:`~ccbf_marl.barriers.ConsensusBarrier.has_closed_form`, not inherited by subclasses) and whose
``phi`` and ``outer`` the kernel's formulas are shown to equal (:func:`ccbf_marl.backend.formulas_match`,
at construction and again whenever the barrier's parameters change); it verifies every answer inside
the loop with those formulas (verifying in numpy again would add the numpy filter's own fixed costs to
every call: ``scripts/bench_filter.py`` times the filter).

Verification slack. The condition is accepted when ``lhs ≥ rhs − tol`` with ``tol`` the rounding of the
quantities involved, ``ROUNDING·(|lhs| + |rhs| + n·Σ|∇Φ(c)|·(|w| + |φ(x⁺)| + |φ(x)|))``, never an absolute
floor: near ``B = 0`` the barrier values are themselves tiny, and a floor larger than them would accept
actions that leave the safe set. The next consensus value is formed as the consensus filter forms it,
``w + (φ(x⁺) − φ(x))``, so the fallback (which keeps φ exactly) is admissible exactly when
``Σ_m Φ_m(n·w) ≥ 0``.
"""

from __future__ import annotations

import warnings
from typing import NamedTuple

import numpy as np

from ccbf_marl import backend as backend_mod
from ccbf_marl import kernels
from ccbf_marl.backend import Backend
from ccbf_marl.backend import resolve as resolve_backend
from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.dynamics import Dynamics, SingleIntegrator, Unicycle
from ccbf_marl.errors import (
    BarrierError,
    CCBFWarning,
    ConfigError,
    GuaranteeWarning,
    check_choice,
    check_positive,
    fixed,
)
from ccbf_marl.solvers import (
    CLIPPED,
    INFEASIBLE,
    INVALID_NOMINAL,
    OK,
    SHRINK,
    SOLVER_FAILED,
    OSQPBoxHalfspace,
    line_disc_interval,
    project_box_halfspace,
    project_disc_halfspace,
    project_two_discs,
)
from ccbf_marl.types import BoolArray, Controls, FloatArray, IntArray, Locals, States
from ccbf_marl.validation import as_action_array, is_immutable

MODES = ("sampled", "continuous", "off")
SOLVERS = ("auto", "closed_form", "osqp")
BISECTION_STEPS = 60          # 2⁻⁶⁰ of the segment: below float resolution
_F64 = np.dtype(np.float64)   # (_check: arrays of it pass as they are, as as_action_array lets them)
ROUNDING = kernels.ROUNDING   # units of rounding the verification allows, relative to the quantities involved


class FilterResult(NamedTuple):
    """What the filter decided, row per robot (immutable; a named tuple, which costs less to build than a
    frozen dataclass, once per step).

    Attributes:
        u: ``(n, c)`` the filtered actions: finite and within the model's bounds, always.
        status: ``(n,)`` codes of :data:`ccbf_marl.solvers.STATUS_NAMES`.
        intervened: ``(n,)`` the filter changed the (sanitised, clipped) nominal.
        clipped: ``(n,)`` the nominal was out of bounds and was clipped first.
        delta: ``(n,)`` ``‖u − clip(nominal)‖`` (0 where the nominal was invalid).
        estimate: ``(n,)`` the robot's estimate ``Σ_m Φ_m(n·z_i)`` the decision used.
    """

    u: Controls
    status: IntArray
    intervened: BoolArray
    clipped: BoolArray
    delta: FloatArray
    estimate: FloatArray


def _not_finite(x: States, z: Locals) -> ValueError:
    """The error for a non-finite state or consensus value, naming the first such robot (the filter needs
    both finite: a NaN nominal gets the fallback, but a NaN state has no admissible action to speak of)."""
    bad = ~(np.isfinite(x).all(axis=1) & np.isfinite(z.reshape(len(z), -1)).all(axis=1))
    i = int(np.flatnonzero(bad)[0]) if bad.any() else 0
    return ValueError(f"SafetyFilter: robot {i}'s state x = {x[i].tolist()} and consensus value "
                      f"z = {z[i].ravel().tolist()} must be finite")


class SafetyFilter:
    """Eq. (16) for all robots of a swarm (module docstring).

    Args:
        barrier: the swarm barrier.
        dynamics: the robots' model (the env's own, so predictions are exact).
        n_robots: n, the swarm size every robot knows.
        gamma: γ of eq. (16), ``> 0``.
        dt: control period in seconds, ``> 0``.
        mode: ``"sampled"``, ``"continuous"`` or ``"off"``.
        solver: ``"auto"`` (closed forms), ``"closed_form"``, or ``"osqp"`` (continuous mode with a
            box-bounded model only: the sampled condition is not a QP).
        backend: ``"numpy"``, ``"numba"``, ``"auto"`` or ``None`` (``$CCBF_BACKEND``, else auto;
            :mod:`ccbf_marl.backend`): numba runs the compiled mirror :mod:`ccbf_marl.kernels` where it
            applies (unicycle, a barrier whose own class declares the closed form, not OSQP).
    """

    # fixed when the filter is built: its mode's set-up, ρ and the compiled kernel's checks are made then
    barrier, dynamics, gamma, dt, mode, backend = (fixed(f, "build another SafetyFilter for another value")
                                                   for f in ("barrier", "dynamics", "gamma", "dt", "mode",
                                                             "backend"))

    def __init__(self, barrier: ConsensusBarrier, dynamics: Dynamics, n_robots: int, gamma: float = 5.0,
                 dt: float = 0.05, mode: str = "sampled", solver: str = "auto",
                 backend: str | Backend | None = None) -> None:
        if not isinstance(barrier, ConsensusBarrier):
            raise ConfigError(f"barrier must be a ConsensusBarrier, got {type(barrier).__name__}")
        if not isinstance(dynamics, (Unicycle, SingleIntegrator)):
            raise ConfigError(f"dynamics must be Unicycle or SingleIntegrator, got {type(dynamics).__name__}")
        if int(n_robots) != n_robots or n_robots < 1:
            raise ConfigError(f"n_robots must be an integer >= 1, got {n_robots!r}")
        self._barrier, self._dynamics, self.n = barrier, dynamics, int(n_robots)
        self._gamma = check_positive("gamma", gamma)
        self._dt = check_positive("dt", dt)
        self._mode = check_choice("mode", mode, MODES)
        self.solver = check_choice("solver", solver, SOLVERS)
        if solver == "osqp" and mode != "continuous":
            raise ConfigError(f"solver='osqp' solves the QP of mode='continuous'; mode={mode!r} has no QP "
                              "(the sampled condition is solved exactly in closed form). Use solver='auto'.")
        if solver == "osqp" and not isinstance(dynamics, Unicycle):
            raise ConfigError("solver='osqp' needs box-bounded controls (Unicycle); the single integrator's "
                              "speed disc is handled by solver='auto'.")
        self.rho = float(np.exp(-self.n * self._gamma * self._dt))
        if mode == "continuous" and self.n * self._gamma * self._dt >= 1.0:
            warnings.warn(
                f"mode='continuous' with n·γ·dt = {self.n}·{self._gamma}·{self._dt} = "
                f"{self.n * self._gamma * self._dt:.3g} >= 1: the once-per-step enforcement of eq. (16) does "
                "not keep B(x) >= 0 (docs/design.md §3). Use mode='sampled' or a smaller dt or γ.",
                GuaranteeWarning, stacklevel=2)
        if mode != "off":
            barrier.check_margin(self.n)
        self._osqp: OSQPBoxHalfspace | None = None
        # the compiled fused path (ccbf_marl.kernels) where it applies: a barrier whose own class declares
        # the closed form (a subclass may have changed φ or Φ); backend="numpy" forces the general one
        self._backend = resolve_backend(backend)
        self._fused = bool(self._backend.compiled and solver != "osqp"
                           and isinstance(dynamics, Unicycle)
                           and barrier.has_closed_form and hasattr(barrier, "radial_params"))
        self._checked_params: bytes | None = None
        self._checked_array: np.ndarray | None = None   # (the array checked, while read-only: _kernel_stale)
        # with or without numba: a declared closed form must be this barrier's (the numpy path uses its
        # sampled_sq_radius too)
        if barrier.has_closed_form and hasattr(barrier, "radial_params") and not self._kernel_matches():
            raise BarrierError(
                f"{type(barrier).__name__} declares its closed form (CLOSED_FORM = True), but its phi or "
                "outer differ from the compiled kernel's formulas for its radial_params: a subclass that "
                "changes φ or Φ must not declare it (it then gets the general filter on its own formulas).")

    @property
    def fused(self) -> bool:
        """Whether calls run the compiled mirror :mod:`ccbf_marl.kernels` (see ``backend`` above)."""
        return self._fused

    def phi(self, x: States) -> Locals:
        """``φ(x)`` ``(n, M, l)`` as this filter computes it: the compiled kernel's
        (:func:`ccbf_marl.kernels.radial_phi`, the same formula compiled) where it runs, else the barrier's
        own ``phi``. The shield innovates with it, so that the consensus adds exactly the φ⁺ the compiled
        filter predicted for the move the env made."""
        if self._fused:
            return kernels.radial_phi(x, self._barrier.radial_params)
        return self._barrier.phi(x)

    def set_swarm_size(self, n: int) -> None:
        """Change n (e.g. to the live robots after a failure): the scaling ``n·y`` and ``ρ = e^{−nγdt}``."""
        if int(n) != n or n < 1:
            raise ConfigError(f"swarm size must be an integer >= 1, got {n!r}")
        self.n = int(n)
        self.rho = float(np.exp(-self.n * self._gamma * self._dt))

    # -- the public call ---------------------------------------------------------------------------
    def __call__(self, x: States, z: Locals, u_nominal: Controls, phi: Locals | None = None,
                 hold: BoolArray | None = None) -> FilterResult:
        """Filter all robots' nominal actions.

        Args:
            x: ``(n, d)`` states. z: ``(n, M, l)``: the mixed ``w`` in sampled mode, ``y`` in continuous.
            u_nominal: ``(n, c)`` nominal actions (may hold NaN/inf: those rows get the fallback).
            phi: ``φ(x)`` if the caller has it (saves one evaluation).
            hold: ``(n,)`` robots that must not lower their own contribution this step (the shield's hold
                after a fault, :class:`~ccbf_marl.shield_core.ShieldCore`): their condition takes ``ρ = 1``
                (sampled; ``Σ_m Φ_m(n·y⁺) ≥ Σ_m Φ_m(n·w)``) or ``γ = 0`` (continuous), which the fallback
                always meets.
        """
        x, z, u_nom = self._check(x, z, u_nominal)
        held = hold is not None and bool(np.any(hold))
        if self._fused and not held and not self._kernel_stale():   # (a hold is rare: after a fault)
            phi = self._barrier.phi(x) if phi is None else phi
            try:    # (the kernel checks every row's state and value as it goes: no extra pass here)
                u, status, est, delta, clipped, intervened = kernels.sampled_unicycle_radial(
                    x, z, phi, u_nom, self.n, self.rho, self._dt, self._dynamics.v_max,
                    self._dynamics.w_max, self._barrier.radial_params, mode=kernels.MODE_CODES[self._mode],
                    gamma=self._gamma)
            except ValueError:
                raise _not_finite(x, z) from None
            return FilterResult(u, status, intervened, clipped, delta, est)
        if not (np.isfinite(x).all() and np.isfinite(z).all()):
            raise _not_finite(x, z)
        rho = np.where(hold, 1.0, self.rho) if held else self.rho
        gamma = np.where(hold, 0.0, self._gamma) if held else self._gamma
        rows = x.shape[0]
        valid = np.all(np.isfinite(u_nom), axis=1)
        fallback = self._dynamics.fallback(u_nom)
        u_c, clipped = self._dynamics.clip(np.where(valid[:, None], u_nom, fallback))
        clipped &= valid
        failed = np.zeros(rows, dtype=bool)
        if self._mode == "off":
            u, ok = u_c, np.ones(rows, dtype=bool)
        elif self._mode == "continuous":
            u, ok, failed = self._continuous(x, z, u_c, gamma)
        else:
            phi = self._barrier.phi(x) if phi is None else phi
            u, ok = self._sampled(x, z, u_c, phi, rho)
        bad = ~ok | ~valid
        u = np.where(bad[:, None], fallback, u)
        if not (np.all(np.isfinite(u)) and not self._dynamics.clip(u)[1].any()):
            # cannot happen by construction; a bug must not reach the env silently
            raise RuntimeError(f"safety filter produced an invalid action: {u}")
        status = np.full(rows, OK, dtype=np.int8)
        status[clipped] = CLIPPED
        status[~ok] = INFEASIBLE
        status[~ok & failed] = SOLVER_FAILED
        status[~valid] = INVALID_NOMINAL
        delta = np.where(valid, np.hypot.reduce(u - u_c, axis=1), 0.0)   # (a norm that cannot underflow)
        intervened = valid & (delta > 0.0)
        estimate = self._barrier.estimates(z, self.n)
        return FilterResult(u, status, intervened, clipped, delta, estimate)

    def condition_holds(self, x: States, w: Locals, u: Controls, phi: Locals | None = None,
                        rho: float | FloatArray | None = None) -> BoolArray:
        """The sampled condition of docs/design.md §3, evaluated with the model's one-step map, to the
        rounding of the quantities involved (module docstring); ``rho`` (scalar or ``(n,)``) defaults to
        ``e^{−nγdt}``."""
        phi = self._barrier.phi(x) if phi is None else phi
        rho = self.rho if rho is None else rho
        phi_next = self._barrier.phi(self._dynamics.step(x, u, self._dt))
        c = self.n * (w + (phi_next - phi))                 # n·y⁺, as ConsensusFilter.update forms y⁺
        lhs = self._barrier.outer(c).sum(axis=-1)
        rhs = rho * self._barrier.outer(self.n * w).sum(axis=-1)
        spread = self.n * (np.abs(w) + np.abs(phi_next) + np.abs(phi))
        grad = self._barrier.outer_grad(c)
        scale = np.abs(lhs) + np.abs(rhs) + np.sum(np.abs(grad) * spread, axis=(-2, -1))
        return lhs >= rhs - ROUNDING * scale

    def _kernel_matches(self) -> bool:
        """Whether the compiled kernel's φ and Φ for the barrier's ``radial_params`` are the barrier object's
        own ``phi`` and ``outer`` (:func:`ccbf_marl.backend.formulas_match`); remembers the parameters."""
        params = self._barrier.radial_params
        self._checked_params = np.asarray(params).tobytes()
        self._checked_array = params if is_immutable(params) else None
        return backend_mod.formulas_match(params, self._barrier.phi, self._barrier.outer)

    def _kernel_stale(self) -> bool:
        """True (and the general path from now on, with a warning) if the barrier's parameters changed
        since they were checked and the kernel's formulas no longer match the barrier object's.

        The usual case is one identity test: the same immutable array as checked (the built-ins' parameters,
        :func:`~ccbf_marl.validation.immutable`, which ``_Frozen`` refuses to rebind); any other array
        is compared by its bytes (an immutable one with the checked bytes is then trusted by identity)."""
        params = self._barrier.radial_params
        if params is self._checked_array:
            return False
        if np.asarray(params).tobytes() == self._checked_params:
            self._checked_array = params if is_immutable(params) else None
            return False
        if self._kernel_matches():
            return False
        self._fused = False
        warnings.warn(f"{self._barrier!r}: its radial_params changed and the compiled kernel's formulas no "
                      "longer match its phi and outer; the general filter runs from now on.", CCBFWarning,
                      stacklevel=3)
        return True

    @staticmethod
    def _holds_rows(A, b, u) -> BoolArray:
        """``A·u ≥ b`` row by row, to the rounding of the quantities involved (continuous mode)."""
        size = np.abs(b) + np.einsum("ic,ic->i", np.abs(A), np.abs(u))
        return np.einsum("ic,ic->i", A, u) >= b - ROUNDING * size

    # -- modes -------------------------------------------------------------------------------------
    def _check(self, x, z, u):
        """Rows are robots: ``n`` of one swarm, or ``E·n`` of E swarms of the same size stacked."""
        if not (type(x) is type(z) is type(u) is np.ndarray and x.dtype is z.dtype is u.dtype is _F64):
            x, z, u = as_action_array(x, "x"), as_action_array(z, "z"), as_action_array(u, "u_nominal")
        rows = x.shape[0] if x.ndim == 2 else -1
        if rows < 1:
            raise ValueError(f"x must have shape (rows, {self._dynamics.state_dim}) with rows >= 1 robots "
                             f"(one swarm, or several stacked), got {x.shape}")
        d, c = self._dynamics.state_dim, self._dynamics.control_dim
        shapes = ((rows, d), (rows, self._barrier.n_terms, self._barrier.width), (rows, c))
        if (x.shape, z.shape, u.shape) != shapes:   # (one comparison in the usual case; then name it)
            for name, arr, shape in zip(("x", "z", "u_nominal"), (x, z, u), shapes, strict=True):
                if arr.shape != shape:
                    raise ValueError(f"{name} must have shape {shape}, got {arr.shape}")
        return x, z, u

    def _continuous(self, x, y, u_c, gamma):
        a, b = self._barrier.continuous_rows(x, y, gamma, self.n)
        A = np.einsum("id,idc->ic", a, self._dynamics.g(x))
        failed = np.zeros(len(x), dtype=bool)
        if isinstance(self._dynamics, SingleIntegrator):
            u, ok = project_disc_halfspace(u_c, np.zeros(2), self._dynamics.speed, A, b)
        else:
            # the projections aim a little inside the half-space (relative to the quantities involved), so
            # that their rounding, or OSQP's tolerance, leaves the answer verifiable; the check below is exact
            # to the rounding
            lo, hi = self._dynamics.control_low, self._dynamics.control_high
            size = np.abs(b) + np.abs(A) @ np.maximum(np.abs(lo), np.abs(hi))
            if self.solver == "osqp":
                if self._osqp is None or self._osqp.n != len(x):
                    self._osqp = OSQPBoxHalfspace(len(x), self._dynamics.control_dim, lo, hi)
                aim = b + 10.0 * self._osqp.eps * (1.0 + size)   # OSQP's accuracy is absolute
                feasible = np.einsum("ic,ic->i", A, np.where(A > 0, hi, lo)) >= aim
                u, verified, _ = self._osqp.solve(u_c, A, np.where(feasible, aim, -np.inf))
                ok = feasible & verified
                failed = feasible & ~verified
            else:
                u, ok = project_box_halfspace(u_c, lo, hi, A, b + SHRINK * size)
        ok &= self._holds_rows(A, b, u)
        return u, ok, failed

    def _sampled(self, x, w, u_c, phi, rho):
        radial = self._barrier.sampled_sq_radius(x, w, rho, self.n) if self._barrier.has_closed_form else None
        # The fallback (v = 0 / u = 0) keeps φ exactly, so the condition at it reads Φ(n·w) ≥ ρ·Φ(n·w): it
        # is admissible exactly when the robot's estimate is ≥ 0. The closed forms go through D², whose
        # rounding near B = 0 must not exclude it.
        zero_ok = self.condition_holds(x, w, self._dynamics.fallback(u_c), phi, rho)
        if radial is None:
            u, ok = self._bisect(x, w, u_c, phi, rho)
        elif isinstance(self._dynamics, Unicycle):
            center, d2 = radial
            d = self._dynamics.displacement(x, u_c[:, 1], self._dt)
            vlo, vhi, ok = line_disc_interval(x[:, :2] - center, d, d2)
            lo, hi = np.maximum(vlo, 0.0), np.minimum(vhi, self._dynamics.v_max)
            ok &= lo <= hi
            v = np.clip(u_c[:, 0], lo, np.where(ok, hi, lo))
            u = np.stack([np.where(ok, v, 0.0), u_c[:, 1]], axis=1)
        else:
            center, d2 = radial
            with np.errstate(invalid="ignore"):
                r1 = np.where(d2 >= 0.0, np.sqrt(np.maximum(d2, 0.0)), np.nan) / self._dt
            c1 = (center - x[:, :2]) / self._dt
            u, ok = project_two_discs(u_c, np.zeros(2), self._dynamics.speed, c1, r1)
            ok &= d2 >= 0.0
            u = np.where(ok[:, None], u, 0.0)
        ok &= np.all(np.isfinite(u), axis=1)
        ok &= self.condition_holds(x, w, np.where(ok[:, None], u, u_c), phi, rho)
        # a candidate that fails verification gets the fallback, admissible exactly when zero_ok
        u = np.where(ok[:, None], u, self._dynamics.fallback(u_c))
        # a nominal that meets the condition is returned as it is (the closed forms may round a
        # boundary case a few ulps away from it)
        nominal_ok = self.condition_holds(x, w, u_c, phi, rho)
        u = np.where(nominal_ok[:, None], u_c, u)
        return u, ok | zero_ok | nominal_ok

    def _bisect(self, x, w, u_c, phi, rho):
        """Admissible point nearest the nominal on the segment fallback → nominal (any barrier)."""
        u0 = self._dynamics.fallback(u_c)
        if self._dynamics.clip(u0)[1].any():
            raise RuntimeError("fallback out of bounds")  # pragma: no cover - by construction

        def at(s):
            return u0 + s[:, None] * (u_c - u0)

        ok_nom = self.condition_holds(x, w, u_c, phi, rho)
        ok0 = self.condition_holds(x, w, u0, phi, rho)
        lo, hi = np.zeros(len(x)), np.ones(len(x))
        for _ in range(BISECTION_STEPS):
            mid = 0.5 * (lo + hi)
            good = self.condition_holds(x, w, at(mid), phi, rho)
            lo = np.where(good, mid, lo)
            hi = np.where(good, hi, mid)
        s = np.where(ok_nom, 1.0, lo)
        return at(s), ok_nom | ok0
