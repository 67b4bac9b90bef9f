"""The consensus barrier of eq. (9): ``B(x) = Σ_m Φ_m(Σ_i φ_im(x_i))``.

A barrier is a list of :class:`Term` s. Term m has an *outer* function ``Φ_m: R^{l_m} → R`` that only
the swarm-level sum reaches, and an *inner* function ``φ_im: X_i → R^{l_m}`` that robot i evaluates on
its own state. Robot i never sees the sum: it holds a consensus estimate ``y_im`` of the average
``(1/n)·Σ_j φ_jm`` (eq. 15) and uses ``Σ_m Φ_m(n·y_im)`` as its estimate of B (eq. 16).

Which guarantee applies is decided by declared, sampled-and-checked properties of the Φ_m:

* all Φ_m concave → Theorem 1: ``B(x) ≥ V(y)/n`` with ``V(y) = Σ_i Σ_m Φ_m(n·y_im)``;
* one term, scalar φ, Φ monotone → Theorem 2: ``B(x) ≥ min_i Φ(n·y_i)``.

Anything else carries no guarantee; building it warns with :class:`~ccbf_marl.errors.GuaranteeWarning`.

Closed forms are opt-in per class. A barrier may offer a closed form of the sampled condition
(:meth:`ConsensusBarrier.sampled_sq_radius`) and the compiled filter of :mod:`ccbf_marl.kernels`; the filter
takes them only where :attr:`ConsensusBarrier.has_closed_form` is true, which a class states in its own
body (``CLOSED_FORM = True``) and a subclass does not inherit: a subclass may change φ or Φ, and a parent's
closed form would then enforce the parent's constraint. Every other barrier gets the general search, on
its own ``phi`` and ``outer``.

Arrays: ``x`` is ``(n, d)``; ``φ(x)`` and ``y`` are ``(n, M, l)`` with ``l = max_m l_m`` (a term of
smaller width is zero-padded and its padding ignored).
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from ccbf_marl.errors import BarrierError, ConfigError, GuaranteeWarning
from ccbf_marl.types import FloatArray, Locals, States

MONOTONE = ("increasing", "decreasing")


@dataclass(frozen=True)
class Term:
    """One term ``Φ_m(Σ_i φ_im(x_i))`` of eq. (9), vectorised.

    Args:
        outer: ``Φ_m``, maps ``(..., l)`` to ``(...)``.
        outer_grad: ``∇Φ_m``, maps ``(..., l)`` to ``(..., l)``.
        inner: ``φ_im`` for all robots, maps states ``(n, d)`` to ``(n, l)``.
        inner_jac: ``∂φ_im/∂x_i`` (or a generalised derivative such as ``d_φ`` of eq. 20 where φ is
            not differentiable), maps ``(n, d)`` to ``(n, l, d)``.
        dim: ``l_m``.
        concave: claim that Φ_m is concave (checked by sampling).
        monotone: ``"increasing"``/``"decreasing"`` claims that Φ_m is monotone (scalar terms only).
        sample_range: the interval, per coordinate, on which the claims are checked; choose it to
            cover the values ``n·y_im`` can take.
        name: for messages.
        phi_range: ``(lo, hi)``, the values ``φ_im`` takes over all states (per coordinate), if known. It
            gives the shield's observation fields finite bounds (:meth:`ConsensusBarrier.consensus_box`);
            ``None`` leaves them at ``±OBS_CLIP``.
    """

    outer: Callable[[FloatArray], FloatArray]
    outer_grad: Callable[[FloatArray], FloatArray]
    inner: Callable[[States], FloatArray]
    inner_jac: Callable[[States], FloatArray]
    dim: int = 1
    concave: bool = False
    monotone: str | None = None
    sample_range: tuple[float, float] = (-10.0, 10.0)
    name: str = "term"
    phi_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        if int(self.dim) != self.dim or self.dim < 1:
            raise BarrierError(f"Term {self.name!r}: dim must be a positive integer, got {self.dim!r}")
        if self.monotone is not None and self.monotone not in MONOTONE:
            raise BarrierError(f"Term {self.name!r}: monotone must be one of {MONOTONE} or None, "
                               f"got {self.monotone!r}")
        if self.monotone is not None and self.dim != 1:
            raise BarrierError(f"Term {self.name!r}: monotonicity is defined for scalar terms only "
                               f"(dim=1), got dim={self.dim}")
        lo, hi = self.sample_range
        if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
            raise BarrierError(f"Term {self.name!r}: sample_range must be a finite (lo, hi) with lo < hi, "
                               f"got {self.sample_range!r}")
        if self.phi_range is not None:
            lo, hi = self.phi_range
            if not (np.isfinite(lo) and np.isfinite(hi) and lo <= hi):
                raise BarrierError(f"Term {self.name!r}: phi_range must be None or a finite (lo, hi) with "
                                   f"lo <= hi, got {self.phi_range!r}")


def _check_claims(term: Term, n_samples: int = 512) -> None:
    """Refuse a term whose declared properties fail on random samples, or whose gradient is wrong."""
    rng = np.random.default_rng(0)  # fixed: the check must be reproducible
    lo, hi = term.sample_range
    a = rng.uniform(lo, hi, size=(n_samples, term.dim))
    b = rng.uniform(lo, hi, size=(n_samples, term.dim))
    fa, fb, fm = term.outer(a), term.outer(b), term.outer(0.5 * (a + b))
    scale = 1.0 + np.abs(fa) + np.abs(fb)
    if term.concave:
        worst = np.min(fm - 0.5 * (fa + fb) + 1e-9 * scale)
        if worst < 0.0:
            raise BarrierError(
                f"Term {term.name!r} is declared concave, but Φ((a+b)/2) < (Φ(a)+Φ(b))/2 by {-worst:.3g} "
                f"on samples in {term.sample_range}. Fix Φ or drop the claim (no theorem then applies).")
    if term.monotone is not None:
        s = np.sort(a[:, 0])
        diffs = np.diff(term.outer(s[:, None]))
        sign = 1.0 if term.monotone == "increasing" else -1.0
        tol = 1e-9 * (1.0 + np.abs(term.outer(s[:, None]))[1:])
        if np.any(sign * diffs < -tol):
            raise BarrierError(f"Term {term.name!r} is declared monotone {term.monotone}, but Φ is not on "
                               f"samples in {term.sample_range}.")
    # gradient against central differences (relative, on a few points)
    h = 1e-6 * (hi - lo)
    pts = a[:16]
    g = term.outer_grad(pts)
    for k in range(term.dim):
        e = np.zeros(term.dim)
        e[k] = h
        fd = (term.outer(pts + e) - term.outer(pts - e)) / (2.0 * h)
        if not np.allclose(g[:, k], fd, rtol=1e-4, atol=1e-6 * (1.0 + np.max(np.abs(fd)))):
            raise BarrierError(f"Term {term.name!r}: outer_grad disagrees with the finite differences of "
                               f"outer in coordinate {k} (max error {np.max(np.abs(g[:, k] - fd)):.3g}).")


class ConsensusBarrier:
    """``B(x) = Σ_m Φ_m(Σ_i φ_im(x_i))`` (eq. 9) with the local quantities CCBF needs.

    Args:
        terms: the terms m = 1..M.
        name: for messages and logs.

    Attributes:
        theorems: the theorems whose hypotheses hold, e.g. ``("theorem1", "theorem2")``.
        guarantee: ``"theorem1"``, ``"theorem2"`` or ``None`` (then a :class:`GuaranteeWarning` was issued).
    """

    CLOSED_FORM = False
    """Set ``True`` in a class body whose :meth:`sampled_sq_radius` (and ``radial_params``, for the compiled
    filter) compute exactly that class's own φ and Φ; read through :attr:`has_closed_form`."""

    def __init__(self, terms: Sequence[Term], name: str = "barrier") -> None:
        terms = tuple(terms)
        if not terms or not all(isinstance(t, Term) for t in terms):
            raise BarrierError(f"ConsensusBarrier needs a non-empty sequence of Term, got {terms!r}")
        for t in terms:
            _check_claims(t)
        self.terms = terms
        self.name = name
        self.n_terms = len(terms)
        self.width = max(t.dim for t in terms)
        theorems = []
        if all(t.concave for t in terms):
            theorems.append("theorem1")
        if len(terms) == 1 and terms[0].dim == 1 and terms[0].monotone is not None:
            theorems.append("theorem2")
        self.theorems = tuple(theorems)
        self.guarantee = theorems[0] if theorems else None
        if self.guarantee is None:
            warnings.warn(
                f"barrier {name!r}: no Φ_m is declared concave for all m (Theorem 1) and it is not a single "
                "monotone scalar term (Theorem 2), so CCBF guarantees no forward invariance for it.",
                GuaranteeWarning, stacklevel=2)

    @property
    def has_closed_form(self) -> bool:
        """Whether the filter may use this barrier's closed forms: ``CLOSED_FORM = True`` in the body of
        ``type(self)`` itself, not inherited (module docstring)."""
        return type(self).__dict__.get("CLOSED_FORM", False) is True

    def min_margin(self, n: int) -> float:
        """The smallest margin the float arithmetic of an ``n``-robot swarm can honour (0 for a barrier
        without one; the built-in barriers override it). :class:`~ccbf_marl.safety_filter.SafetyFilter`
        refuses a barrier whose ``margin`` is below it."""
        return 0.0

    def with_margin(self, margin: float) -> ConsensusBarrier | None:
        """The same barrier with another ``margin`` (a stricter copy for a robust filter), or ``None`` for a
        barrier without one (the built-in barriers override it)."""
        return None

    def check_margin(self, n: int) -> None:
        """Raise :class:`~ccbf_marl.errors.ConfigError` if this barrier's ``margin`` is below
        :meth:`min_margin` for ``n`` robots (a barrier without a ``margin`` always passes)."""
        margin = getattr(self, "margin", None)
        if margin is None:
            return
        low = self.min_margin(n)
        if not margin >= low:
            raise ConfigError(
                f"{self.name}: margin = {margin!r} is below the smallest margin the float arithmetic can "
                f"honour for n = {n} robots, {low:.3g}: the barrier keeps B = Σφ − margin ≥ 0, and a margin "
                f"within the rounding of Σφ lets the last robot in range be rounded out of it (the sum "
                f"invariant Σy = Σφ holds only to rounding). Use margin >= {low:.3g} (default 1e-6).")

    # -- local terms -------------------------------------------------------------------------------
    def phi(self, x: States) -> Locals:
        """``(n, M, l)`` the local terms ``φ_im(x_i)``."""
        out = np.zeros((x.shape[0], self.n_terms, self.width))
        for m, t in enumerate(self.terms):
            out[:, m, : t.dim] = t.inner(x)
        return out

    def phi_jacobian(self, x: States) -> FloatArray:
        """``(n, M, l, d)`` the Jacobians ``∂φ_im/∂x_i`` (generalised where φ is not smooth)."""
        out = np.zeros((x.shape[0], self.n_terms, self.width, x.shape[1]))
        for m, t in enumerate(self.terms):
            out[:, m, : t.dim, :] = t.inner_jac(x)
        return out

    # -- outer functions ---------------------------------------------------------------------------
    def outer(self, c: Locals) -> FloatArray:
        """``(..., M)`` the values ``Φ_m(c_m)`` for ``c`` of shape ``(..., M, l)``."""
        terms = self._outer_terms(c)
        return terms[0][..., None] if len(terms) == 1 else np.stack(terms, axis=-1)   # (one: no np.stack)

    def _outer_terms(self, c: Locals) -> list[FloatArray]:
        """The terms' ``Φ_m(c_m)``, each ``(...)``, for ``c`` ``(..., M, l)`` (:meth:`outer`,
        :meth:`estimates`)."""
        return [t.outer(c[..., m, : t.dim]) for m, t in enumerate(self.terms)]

    def outer_grad(self, c: Locals) -> FloatArray:
        """``(..., M, l)`` the gradients ``∇Φ_m(c_m)`` (zero in the padding)."""
        out = np.zeros(c.shape)
        for m, t in enumerate(self.terms):
            out[..., m, : t.dim] = t.outer_grad(c[..., m, : t.dim])
        return out

    # -- swarm level and estimates -----------------------------------------------------------------
    def value(self, x: States) -> float:
        """The true ``B(x)``: needs every robot's state, so only the env and the logs call it."""
        return float(np.sum(self.outer(self.phi(x).sum(axis=0))))

    def swarm_values(self, x: States, n_swarms: int) -> FloatArray:
        """``(E,)`` the true B of each of ``E`` equal-size swarms stacked in the rows of ``x``."""
        phi = self.phi(x)
        sums = phi.reshape(n_swarms, -1, self.n_terms, self.width).sum(axis=1)
        return self.outer(sums).sum(axis=-1)

    def estimates(self, y: Locals, n: int | None = None) -> FloatArray:
        """``(n,)`` each robot's estimate ``Σ_m Φ_m(n·y_im)`` of B (eq. 16); ``n`` defaults to ``len(y)``."""
        n = float(y.shape[0] if n is None else n)   # (a float: numpy promotes an int scalar slowly)
        terms = self._outer_terms(n * y)
        return terms[0] if len(terms) == 1 else np.stack(terms, axis=-1).sum(axis=-1)   # (one: no reduction)

    def consensus_box(self) -> tuple[FloatArray, FloatArray] | None:
        """``(lo, hi)``, each ``(M, l)``: the bounds the shield gives each robot's ``y_i`` (and the messages)
        in its observation, from the terms' ``phi_range``; ``None`` if a term declares none.

        ``y_i`` tracks the swarm average of φ, which lies in φ's range ``[a, b]``; the consensus error
        (``y_i`` minus that average) starts within the range's width and is driven by how fast the robots
        move against how fast the graph mixes, so it has no hard bound. The box is ``[a − w, b + w]``,
        ``w = b − a``: the range widened by its width on each side (and to hold 0, an empty neighbour
        slot or the padding of a term narrower than ``l``); the shield clips to it.
        """
        if any(t.phi_range is None for t in self.terms):
            return None
        lo, hi = np.zeros((self.n_terms, self.width)), np.zeros((self.n_terms, self.width))
        for m, t in enumerate(self.terms):
            a, b = (float(v) for v in t.phi_range)
            lo[m, :t.dim], hi[m, :t.dim] = min(2 * a - b, 0.0), max(2 * b - a, 0.0)
        return lo, hi

    def lyapunov(self, y: Locals, n: int | None = None) -> float:
        """``V(y) = Σ_i Σ_m Φ_m(n·y_im)`` of the proof of Theorem 1."""
        return float(np.sum(self.estimates(y, n)))

    def continuous_rows(self, x: States, y: Locals, gamma: float, n: int | None = None
                        ) -> tuple[FloatArray, FloatArray]:
        """The constraint of eq. (16) as ``a_i · ẋ_i ≥ b_i``.

        ``a_i = Σ_m ∇Φ_m(n·y_im)ᵀ ∂φ_im/∂x_i`` (``(n, d)``) and ``b_i = −γ·Σ_m Φ_m(n·y_im)`` (``(n,)``).
        """
        n = y.shape[0] if n is None else n
        grad = self.outer_grad(n * y)                       # (n, M, l)
        a = np.einsum("iml,imld->id", grad, self.phi_jacobian(x))
        b = -gamma * self.estimates(y, n)
        return a, b

    def sampled_sq_radius(self, x: States, w: Locals, rho: float, n: int
                          ) -> tuple[FloatArray, FloatArray] | None:
        """Closed form of the sampled condition, where the barrier has one.

        Returns ``(center (2,), D² (n,))`` such that robot i's sampled condition (docs/design.md §3) holds
        iff ``‖p_i⁺ − center‖² ≤ D²_i`` (``inf``: always; negative: never), or ``None`` when this
        barrier has no such form (the filter then searches numerically). The filter calls it only where
        :attr:`has_closed_form`.
        """
        return None

    def __repr__(self) -> str:
        return f"{type(self).__name__}(name={self.name!r}, M={self.n_terms}, guarantee={self.guarantee!r})"
