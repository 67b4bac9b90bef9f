"""The paper's barriers: the "OR" constraint (§V-A), the probability constraint (§V-B), Example 1.

The two base-station barriers are *radial*: φ_i depends on ``s_i = ‖p_i − o‖²`` only and the single Φ
is monotone, so robot i's sampled-time condition ``Φ(n·(w_i + φ_i(x_i⁺) − φ_i(x_i))) ≥ ρ·Φ(n·w_i)``
(docs/design.md §3) is exactly ``s_i⁺ ≤ D_i²``: a disc about ``o``. :meth:`sampled_sq_radius` returns it, and
the filter projects onto it in closed form.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ccbf_marl.barriers.core import ConsensusBarrier, Term
from ccbf_marl.barriers.links import GaussianLink, ProbabilityModel
from ccbf_marl.errors import ConfigError, check_open_unit, check_positive
from ccbf_marl.types import FloatArray, Locals, States
from ccbf_marl.validation import immutable

# Rounding units the smallest margin allows for (MARGIN_ULPS·n·ε_mach·scale², see min_margin): the sum
# invariant Σy = Σφ drifts by about n·ε_mach·scale² over a long episode at the boundary (README, the soak
# run: 4.4e-16 in 10⁵ steps at n = 8, r = 0.5), and φ itself is computed to a few ε_mach·scale².
MARGIN_ULPS = 256


def _center(center) -> FloatArray:
    c = np.asarray(center, dtype=float)
    if c.shape != (2,) or not np.all(np.isfinite(c)):
        raise ConfigError(f"center must be a finite (x, y) pair, got {center!r}")
    return c


MAX_MARGIN = 1e-2   # the margins users set; a robust copy (with_margin) may go beyond


def _margin(margin: float, cap: float = MAX_MARGIN) -> float:
    try:
        m = float(margin)
    except (TypeError, ValueError):
        raise ConfigError(f"margin must be a number in [0, {cap:g}), got {margin!r}") from None
    if not (0.0 <= m < cap):
        raise ConfigError(f"margin must lie in [0, {cap:g}), got {margin!r}")
    return m


# The radial barriers' φ from a robot's offset (dx, dy) = p − o, as functions of numpy ufuncs that work on
# arrays and on scalars: the barriers call them on arrays, the compiled filter (ccbf_marl.kernels) calls
# their numba twins on scalars, so each φ is written once.
def disc_phi(dx, dy, r2):
    """``φ = max(r² − ‖p − o‖², 0)`` (eq. 19)."""
    return np.maximum(r2 - (dx * dx + dy * dy), 0.0)


def gaussian_log_failure(dx, dy, radius2, p_max):
    """``φ = log(1 − p(x))`` (eq. 25) for the Gaussian link ``p = p_max·e^{−‖p − o‖²/R²}``."""
    return np.log1p(-p_max * np.exp(-(dx * dx + dy * dy) / radius2))


# The formulas are module-level callables, not closures or lambdas, so barriers pickle (subprocess vector
# envs and distributed runners pickle the env, which holds its barrier).
@dataclass(frozen=True)
class _DiscPhi:
    """``φ_i = max(r² − ‖p_i − o‖², 0)`` as ``(n, 1)`` (eq. 19)."""

    center: tuple[float, float]
    r2: float

    def __call__(self, x: States) -> FloatArray:
        return disc_phi(x[:, 0] - self.center[0], x[:, 1] - self.center[1], self.r2)[:, None]


@dataclass(frozen=True)
class _DiscJacobian:
    """``d_φ = −2(p_i − o)`` inside the disc, 0 outside (eq. 20), as ``(n, 1, d)``."""

    center: tuple[float, float]
    r2: float

    def __call__(self, x: States) -> FloatArray:
        rel = x[:, :2] - np.asarray(self.center)
        inside = np.sum(rel**2, axis=1) <= self.r2
        j = np.zeros((x.shape[0], 1, x.shape[1]))
        j[:, 0, :2] = np.where(inside[:, None], -2.0 * rel, 0.0)
        return j


@dataclass(frozen=True)
class _Shift:
    """``Φ(c) = c − ε`` (eq. 18 with the margin)."""

    margin: float

    def __call__(self, c: FloatArray) -> FloatArray:
        return c[..., 0] - self.margin


@dataclass(frozen=True)
class _TopMinusExp:
    """``Φ(c) = top − e^c`` (eq. 24, ``top = 1 − q − ε``)."""

    top: float

    def __call__(self, c: FloatArray) -> FloatArray:
        return self.top - np.exp(c[..., 0])


def _minus_exp(c: FloatArray) -> FloatArray:
    """``∇Φ(c) = −e^c`` of :class:`_TopMinusExp`."""
    return -np.exp(c)


@dataclass(frozen=True)
class _LogFailure:
    """``φ_i = log(1 − p(x_i))`` (eq. 25) as ``(n, 1)``."""

    link: ProbabilityModel

    def __call__(self, x: States) -> FloatArray:
        return np.log1p(-self.link(x))[:, None]


@dataclass(frozen=True)
class _LogFailureJacobian:
    """``∂φ_i/∂x_i = −∇p / (1 − p)`` as ``(n, 1, d)``."""

    link: ProbabilityModel

    def __call__(self, x: States) -> FloatArray:
        return (-self.link.gradient(x) / (1.0 - self.link(x))[:, None])[:, None, :]


def _rounding_floor(n: int, scale: float) -> float:
    """``MARGIN_ULPS·n·ε_mach·scale``: the smallest margin for ``n`` robots whose φ are of size ``scale``."""
    return MARGIN_ULPS * max(int(n), 1) * float(np.finfo(float).eps) * scale


class _Frozen:
    """Refuses to rebind the parameters once built (φ, Φ, the closed forms and the compiled kernel's
    ``radial_params`` are all derived from them: build a new barrier, or use ``with_margin``). Its array
    parameters are :func:`~ccbf_marl.validation.immutable`, also after unpickling or copying (numpy
    unpickles arrays writable)."""

    _PARAMETERS = ("center", "radius", "margin", "link", "q", "radial_params")

    def __setattr__(self, name, value):
        if name in self._PARAMETERS and getattr(self, "_built", False):
            raise AttributeError(f"{type(self).__name__}.{name} cannot be changed after construction: "
                                 "build a new barrier (or with_margin for another margin)")
        object.__setattr__(self, name, value)

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update({k: immutable(v) if k in self._PARAMETERS and isinstance(v, np.ndarray) else v
                              for k, v in state.items()})


# A radial barrier's constants for the compiled filter (ccbf_marl.kernels): one immutable record, read by
# field name there. ``kind``: DISC (the OR barrier: φ = max(r2 − ‖p − o‖², 0), Φ(c) = c − eps) or GAUSSIAN
# (φ = log(1 − p_max·e^{−‖p − o‖²/r2}), Φ(c) = 1 − q − eps − e^c); ``o = (ox, oy)`` the centre.
DISC, GAUSSIAN = 0, 1
RADIAL_PARAMS = np.dtype([("kind", np.int64), ("ox", np.float64), ("oy", np.float64), ("r2", np.float64),
                          ("eps", np.float64), ("p_max", np.float64), ("q", np.float64)])


def radial_params(kind: int, center, r2: float, eps: float, p_max: float = 0.0, q: float = 0.0) -> np.ndarray:
    """``(1,)`` :func:`immutable` array of :data:`RADIAL_PARAMS`: a built-in barrier's ``radial_params``."""
    rec = np.zeros(1, dtype=RADIAL_PARAMS)
    rec[0] = (kind, center[0], center[1], r2, eps, p_max, q)
    return immutable(rec)


class OrBarrier(_Frozen, ConsensusBarrier):
    """At least one robot within ``radius`` of ``center`` (eqs. 17–21), with a margin.

    ``φ_i = max(r² − ‖p_i − o‖², 0)``, generalised derivative ``d_φ = −2(p_i − o)`` inside the disc and
    0 outside (eq. 20), ``Φ(c) = c − margin``. Φ is linear, so concave and increasing: Theorems 1 and 2
    both apply. The margin (docs/design.md §3) keeps the last robot in the disc from converging to its edge
    and being rounded out after tens of seconds; it must be at least :meth:`min_margin`, since φ clamps
    at 0 outside the disc and without a margin B = 0 cannot tell the edge from beyond it.
    """

    CLOSED_FORM = True   # sampled_sq_radius and radial_params are this class's φ and Φ (not inherited)

    def __init__(self, center, radius: float, margin: float = 1e-6, max_margin: float = MAX_MARGIN) -> None:
        self.center = immutable(_center(center))
        self.radius = check_positive("radius", radius)
        self.margin = _margin(margin, max_margin)
        o, r2, eps = self.center, self.radius * self.radius, self.margin
        scale = self.radius + float(np.max(np.abs(self.center)))
        if not np.isfinite(scale * scale):
            raise ConfigError(f"radius = {radius!r} with center {tuple(o.tolist())}: (radius + |center|)² "
                              "overflows float64")
        c = (float(o[0]), float(o[1]))
        term = Term(outer=_Shift(eps), outer_grad=np.ones_like, inner=_DiscPhi(c, r2),
                    inner_jac=_DiscJacobian(c, r2), concave=True, monotone="increasing",
                    sample_range=(-10.0 * r2, 10.0 * r2), name="or", phi_range=(0.0, r2))
        super().__init__([term], name="or_constraint")
        self.radial_params = radial_params(DISC, o, r2, eps)   # (the compiled filter's φ and Φ)
        self._built = True

    def min_margin(self, n: int) -> float:
        """``MARGIN_ULPS·n·ε_mach·r·(r + 2‖o‖_∞)``: near the disc's edge, φ = r² − ‖p − o‖² carries the
        rounding of coordinates of size ``‖o‖_∞ + r`` times the distance r, plus that of r², and the n robots'
        values are summed (Σy = Σφ)."""
        return _rounding_floor(n, self.radius * (self.radius + 2.0 * float(np.max(np.abs(self.center)))))

    def with_margin(self, margin: float) -> OrBarrier | None:
        """This barrier with another margin; ``None`` for a subclass without a ``with_margin`` of its own (a
        subclass may have changed φ or Φ, and the parent's copy would enforce the parent's constraint)."""
        if type(self) is not OrBarrier:
            return None
        return OrBarrier(self.center, self.radius, margin, max_margin=np.inf)

    # Direct formulas for the two hottest calls (same values as the Term-based ones, fewer numpy calls;
    # tests/ccbf_marl/test_barriers.py compares them).
    def phi(self, x: States) -> Locals:
        return disc_phi(x[:, 0] - self.center[0], x[:, 1] - self.center[1], self.radius**2)[:, None, None]

    def value(self, x: States) -> float:
        dx, dy = x[:, 0] - self.center[0], x[:, 1] - self.center[1]
        return self.value_from_sq(dx * dx + dy * dy)

    def value_from_sq(self, q2: FloatArray) -> float:
        """B from the robots' squared distances ``q2`` ``(n,)`` to the centre (for an env that has them).

        (The sum is Python's over a list: once per env step, where numpy's reduction machinery costs
        more than the rest of this at the dict API's sizes.)"""
        return sum(np.maximum(self.radius**2 - q2, 0.0).tolist()) - self.margin

    def sampled_sq_radius(self, x: States, w: Locals, rho, n: int):
        wi = w[:, 0, 0]
        phi = self.phi(x)[:, 0, 0]
        # Φ(n(w + φ⁺ − φ)) ≥ ρΦ(nw)  ⟺  φ⁺ ≥ τ,  Φ⁻¹(R) = R + ε
        tau = (rho * (n * wi - self.margin) + self.margin) / n - wi + phi
        d2 = np.where(tau <= 0.0, np.inf, self.radius**2 - tau)
        return self.center, d2


class ProbabilityBarrier(_Frozen, ConsensusBarrier):
    """``1 − Π_i(1 − p(x_i)) − q − margin ≥ 0`` (eqs. 22–25) for any success-probability model p.

    ``Φ(c) = 1 − q − margin − e^c`` and ``φ_i = log(1 − p(x_i))``: Φ is monotone decreasing (Theorem 2)
    and concave (Theorem 1). The filter searches the sampled condition numerically.
    """

    def __init__(self, link: ProbabilityModel, q: float, margin: float,
                 max_margin: float = MAX_MARGIN) -> None:
        q = check_open_unit("q", q)
        self.link, self.q, self.margin = link, q, _margin(margin, min(max_margin, 1.0 - q))
        # φ = log(1 − p) ∈ [log(1 − p_max), 0] for a model that declares its largest probability p_max < 1
        p_max = getattr(link, "p_max", None)
        phi_range = (float(np.log1p(-p_max)), 0.0) if p_max is not None and 0.0 <= p_max < 1.0 else None
        term = Term(outer=_TopMinusExp(1.0 - q - margin), outer_grad=_minus_exp, inner=_LogFailure(link),
                    inner_jac=_LogFailureJacobian(link), concave=True, monotone="decreasing",
                    sample_range=(-30.0, 1.0), name="probability", phi_range=phi_range)
        super().__init__([term], name="probability_constraint")
        self._built = type(self) is ProbabilityBarrier   # (the radial subclass adds its parameters first)

    def min_margin(self, n: int) -> float:
        """``MARGIN_ULPS·n·ε_mach·s`` with ``s = max(1, |log(1 − p_max)|, p_max/(1 − p_max))``, the size of φ
        and of its rounding from p's (``p_max`` of the link; 0.9 where the model has none)."""
        p_max = float(getattr(self.link, "p_max", 0.9))
        return _rounding_floor(n, max(1.0, abs(np.log1p(-p_max)), p_max / (1.0 - p_max)))

    def with_margin(self, margin: float) -> ProbabilityBarrier | None:
        """This barrier with another margin (below ``1 − q``); ``None`` for a subclass without a
        ``with_margin`` of its own (see :meth:`OrBarrier.with_margin`)."""
        if type(self) not in (ProbabilityBarrier, RadialProbabilityBarrier):
            return None
        return type(self)(self.link, self.q, margin, max_margin=1.0)


class RadialProbabilityBarrier(ProbabilityBarrier):
    """:class:`ProbabilityBarrier` for a :class:`GaussianLink` p: the sampled condition is a disc about
    the base station, solved in closed form."""

    CLOSED_FORM = True   # sampled_sq_radius and radial_params are this class's φ and Φ (not inherited)

    def __init__(self, link: GaussianLink, q: float, margin: float, max_margin: float = MAX_MARGIN) -> None:
        super().__init__(link, q, margin, max_margin)
        self.center = immutable(np.array(link.center, dtype=float))
        self.radial_params = radial_params(GAUSSIAN, self.center, link.radius**2, self.margin, link.p_max,
                                           self.q)
        self._built = True

    def phi(self, x: States) -> Locals:
        dx, dy = x[:, 0] - self.center[0], x[:, 1] - self.center[1]
        return gaussian_log_failure(dx, dy, self.link.radius**2, self.link.p_max)[:, None, None]

    def value(self, x: States) -> float:
        dx, dy = x[:, 0] - self.center[0], x[:, 1] - self.center[1]
        return self.value_from_sq(dx * dx + dy * dy)

    def value_from_sq(self, q2: FloatArray) -> float:
        """B from the robots' squared distances ``q2`` ``(n,)`` to the centre (for an env that has them)."""
        p = self.link.p_max * np.exp(-q2 / self.link.radius**2)
        return -math.expm1(sum(np.log1p(-p).tolist())) - self.q - self.margin   # (sum: OrBarrier's note)

    def sampled_sq_radius(self, x: States, w: Locals, rho, n: int):
        wi = w[:, 0, 0]
        phi = self.phi(x)[:, 0, 0]
        top = 1.0 - self.q - self.margin
        rhs = rho * (top - np.exp(n * wi))                 # ρΦ(nw)
        arg = top - rhs                                    # Φ(c) ≥ rhs ⟺ e^c ≤ arg
        with np.errstate(divide="ignore", invalid="ignore"):
            tau = np.log(arg) / n - wi + phi               # condition: φ⁺ ≤ τ
            # φ⁺ = log(1 − p_max e^{−s/R²}) ≤ τ ⟺ s ≤ −R² log((1 − e^τ)/p_max)
            d2 = -self.link.radius**2 * np.log(-np.expm1(tau) / self.link.p_max)
        d2 = np.where(tau >= 0.0, np.inf, d2)
        d2 = np.where(arg > 0.0, d2, -1.0)
        return self.center, d2


def or_constraint(center, radius: float, margin: float = 1e-6) -> OrBarrier:
    """At least one robot within ``radius`` of ``center`` (§V-A, eqs. 17–21)."""
    return OrBarrier(center, radius, margin)


def probability_constraint(link_probability: ProbabilityModel, q: float, margin: float = 1e-6
                           ) -> ConsensusBarrier:
    """Swarm success probability ``1 − Π_i(1 − p(x_i)) ≥ q`` (§V-B, eqs. 22–25).

    ``Φ(c) = 1 − q − margin − e^c`` and ``φ_i = log(1 − p(x_i))``. Φ is monotone decreasing (Theorem 2)
    and also concave (Theorem 1). A :class:`GaussianLink` gets the closed-form sampled filter; any other
    model with ``__call__`` and ``gradient`` gets the numerical one.
    """
    q = check_open_unit("q", q)
    margin = _margin(margin)
    if not (callable(link_probability) and hasattr(link_probability, "gradient")):
        raise ConfigError(f"link_probability must be callable with a .gradient(x) method, "
                          f"got {link_probability!r}")
    if type(link_probability) is GaussianLink:   # a subclass may change p: then the general search
        return RadialProbabilityBarrier(link_probability, q, margin)
    return ProbabilityBarrier(link_probability, q, margin)


def task_success(task_probability: ProbabilityModel, q: float) -> ConsensusBarrier:
    """Example 1 (eqs. 10–12, sign erratum corrected, docs/design.md §3): the task succeeds with
    probability ≥ q.

    With ``a_i = 1 − p_i``: ``B = 1 − q − ½(Σ_i a_i)² + ½Σ_i a_i²`` =
    ``1 − q − Σ_{i<j} a_i a_j``. For two robots this is eq. (10), ``1 − (1−p_1)(1−p_2) − q``; for more it
    is a conservative version (``Π a_i ≤ Σ_{i<j} a_i a_j`` for ``a ∈ [0, 1]``), so ``B ≥ 0`` still implies
    success ≥ q. ``Φ_1(c) = 1 − q − c²/2`` with ``φ_i1 = a_i`` and ``Φ_2(c) = c/2`` with ``φ_i2 = a_i²``:
    both concave (Theorem 1).
    """
    q = check_open_unit("q", q)
    p = task_probability
    t1 = Term(outer=_OneMinusHalfSquare(1.0 - q), outer_grad=np.negative, inner=_Failure(p, 1),
              inner_jac=_FailureJacobian(p, 1), concave=True, name="sum")
    t2 = Term(outer=_Half(), outer_grad=_half_ones, inner=_Failure(p, 2), inner_jac=_FailureJacobian(p, 2),
              concave=True, name="squares")
    return ConsensusBarrier([t1, t2], name="task_success")


@dataclass(frozen=True)
class _Failure:
    """``(1 − p(x_i))^power`` as ``(n, 1)`` (Example 1's φ_i1, φ_i2)."""

    p: ProbabilityModel
    power: int

    def __call__(self, x: States) -> FloatArray:
        return ((1.0 - self.p(x)) ** self.power)[:, None]


@dataclass(frozen=True)
class _FailureJacobian:
    """``∂(1 − p)^k/∂x = −k(1 − p)^{k−1}∇p`` as ``(n, 1, d)``."""

    p: ProbabilityModel
    power: int

    def __call__(self, x: States) -> FloatArray:
        a = (1.0 - self.p(x)) ** (self.power - 1)
        return (-self.power * a[:, None] * self.p.gradient(x))[:, None, :]


@dataclass(frozen=True)
class _OneMinusHalfSquare:
    """``Φ_1(c) = top − c²/2`` (``top = 1 − q``)."""

    top: float

    def __call__(self, c: FloatArray) -> FloatArray:
        return self.top - 0.5 * c[..., 0] ** 2


@dataclass(frozen=True)
class _Half:
    """``Φ_2(c) = c/2``."""

    def __call__(self, c: FloatArray) -> FloatArray:
        return 0.5 * c[..., 0]


def _half_ones(c: FloatArray) -> FloatArray:
    """``∇Φ_2 = 1/2``."""
    return 0.5 * np.ones_like(c)
