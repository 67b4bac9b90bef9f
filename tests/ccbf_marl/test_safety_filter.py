"""The safety filter (16): hand-computed continuous cases, the sampled condition's theorems,
closed form vs OSQP vs bisection, sanitising, idempotence, configuration errors."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import (
    ConfigError,
    GuaranteeWarning,
    SingleIntegrator,
    Unicycle,
    or_constraint,
    probability_constraint,
)
from ccbf_marl.barriers import GaussianLink
from ccbf_marl.consensus import mix, mixing_weights
from ccbf_marl.safety_filter import SafetyFilter
from ccbf_marl.solvers import INFEASIBLE, OK, STATUS_NAMES
from ccbf_marl.transfer import transfer_control

from .util import random_graph, swarm_near

OR = or_constraint((0.0, 0.0), 0.5)
LINK = GaussianLink((0.0, 0.0), 0.5, 0.9)
PROB = probability_constraint(LINK, 0.1)


class OpaqueLink:
    """The same link as LINK but not a GaussianLink: forces the numerical (bisection) path."""

    def __call__(self, x):
        return LINK(x)

    def gradient(self, x):
        return LINK.gradient(x)


PROB_GENERIC = probability_constraint(OpaqueLink(), 0.1)


def test_continuous_mode_matches_hand_computed_eq16():
    # one robot at (0.3, 0) heading away from the base; OR barrier, n = 1, y = φ = r² − 0.09 = 0.16
    x = np.array([[0.3, 0.0, 0.0]])
    y = OR.phi(x)
    f = SafetyFilter(OR, Unicycle(), 1, gamma=0.1, dt=0.01, mode="continuous")
    # ∇Φ = 1, ∂φ/∂p = −2p = (−0.6, 0), ẋ = v(1, 0): −0.6 v ≥ −γ(0.16 − 1e-6)  ⇒  v ≤ γ(0.16−1e-6)/0.6
    res = f(x, y, np.array([[0.1, 0.5]]))
    assert res.u[0, 0] == pytest.approx(0.1 * (0.16 - 1e-6) / 0.6, abs=1e-12)
    assert res.u[0, 1] == 0.5 and res.intervened[0] and res.status[0] == OK
    # heading toward the base: unconstrained
    res = f(np.array([[0.3, 0.0, np.pi]]), y, np.array([[0.1, 0.5]]))
    assert res.u[0, 0] == 0.1 and not res.intervened[0]


def _boundary_w(rng, barrier, n):
    """Consensus values whose estimates Φ(n·w_i) lie in [0, 0.02]: the filter is active there."""
    est = rng.uniform(0.0, 0.02, n)
    if barrier is OR:
        c = est + barrier.margin
    else:
        c = np.log(1 - barrier.q - barrier.margin - est)
    return (c / n)[:, None, None]


def _random_case(rng, barrier, n):
    """A swarm with consensus states that keep the invariant Σ y = Σ φ, and a random graph."""
    x = swarm_near(rng, n, radius=rng.uniform(0.2, 0.9))
    noise = rng.normal(size=(n, 1, 1)) * 0.02
    y = barrier.phi(x) + noise - noise.mean(axis=0)
    edges = random_graph(rng, n, 0.3)
    return x, y, edges


@pytest.mark.parametrize("barrier", [OR, PROB], ids=["or", "probability"])
@pytest.mark.parametrize("dyn", [Unicycle(), SingleIntegrator(0.1)], ids=["unicycle", "single"])
def test_sampled_condition_gives_theorem_1_and_2_steps(barrier, dyn):
    """V(y⁺) ≥ ρ V(y) (Theorem 1) and min_i Φ(n y_i⁺) ≥ 0 (Theorem 2) after one exact step."""
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(600):
        n = int(rng.integers(1, 15))
        x, y, edges = _random_case(rng, barrier, n)
        if barrier.estimates(y).min() < 0:  # outside B_+: the theorems' hypothesis does not hold
            continue
        checked += 1
        dt = float(rng.choice([0.02, 0.1, 0.3]))
        f = SafetyFilter(barrier, dyn, n, gamma=5.0, dt=dt)
        w = mix(y, edges, mixing_weights(edges, n, 5.0, dt))
        lo, hi = dyn.control_low, dyn.control_high
        u_nom = rng.uniform(lo - 0.05, hi + 0.05, size=(n, 2))
        res = f(x, w, u_nom)
        assert np.all(res.status != INFEASIBLE), "v = 0 / u = 0 must always be admissible in B_+"
        x_next = dyn.step(x, res.u, dt)
        y_next = w + barrier.phi(x_next) - barrier.phi(x)
        assert barrier.lyapunov(y_next) >= f.rho * barrier.lyapunov(y) - 1e-12
        assert barrier.estimates(y_next).min() >= -1e-12
        assert barrier.value(x_next) >= -1e-12
    assert checked > 100


@pytest.mark.parametrize("dyn", [Unicycle(), SingleIntegrator(0.1)], ids=["unicycle", "single"])
def test_closed_form_sampled_agrees_with_bisection(dyn):
    rng = np.random.default_rng(1)
    n = 200
    x = swarm_near(rng, n, radius=0.6)
    w = _boundary_w(rng, PROB, n)
    u_nom = rng.uniform(dyn.control_low, dyn.control_high, size=(n, 2))
    exact = SafetyFilter(PROB, dyn, n, dt=0.1)(x, w, u_nom)
    numeric = SafetyFilter(PROB_GENERIC, dyn, n, dt=0.1)(x, w, u_nom)
    assert exact.intervened.sum() > 10
    if isinstance(dyn, Unicycle):  # both pick the admissible v nearest the nominal
        np.testing.assert_allclose(exact.u, numeric.u, atol=1e-9)
    else:  # the bisection only scales the nominal: feasible, never closer than the projection
        assert np.all(np.linalg.norm(exact.u - u_nom, axis=1) <= np.linalg.norm(numeric.u - u_nom, axis=1)
                      + 1e-9)
    np.testing.assert_array_equal(exact.status, numeric.status)


def test_osqp_and_closed_form_agree_in_continuous_mode():
    rng = np.random.default_rng(2)
    n = 50
    x = swarm_near(rng, n, radius=0.45)
    y = _boundary_w(rng, OR, n)
    u_nom = rng.uniform(Unicycle().control_low, Unicycle().control_high, size=(n, 2))
    a = SafetyFilter(OR, Unicycle(), n, gamma=1.0, dt=0.01, mode="continuous")(x, y, u_nom)
    b = SafetyFilter(OR, Unicycle(), n, gamma=1.0, dt=0.01, mode="continuous", solver="osqp")(x, y, u_nom)
    assert a.intervened.sum() > 3
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_allclose(a.u, b.u, atol=1e-8)


@pytest.mark.parametrize("mode", ["sampled", "continuous", "off"])
def test_invalid_nominal_gets_fallback_and_never_leaks(mode):
    x = np.array([[0.1, 0.0, 0.0], [0.2, 0.1, 1.0], [0.0, 0.3, 2.0], [0.1, 0.1, 0.0]])
    y = OR.phi(x)
    f = SafetyFilter(OR, Unicycle(), 4, gamma=1.0, dt=0.01, mode=mode)
    u = np.array([[np.nan, 0.3], [np.inf, -np.inf], [0.05, 30.0], [1e30, -1e30]])
    res = f(x, y, u)
    assert [STATUS_NAMES[s] for s in res.status] == ["invalid_nominal", "invalid_nominal", "clipped",
                                                     "clipped"]
    assert np.all(np.isfinite(res.u))
    np.testing.assert_array_equal(res.u[0], [0.0, 0.3])     # stop, keep turning
    np.testing.assert_array_equal(res.u[1], [0.0, 0.0])
    assert res.u[2, 1] == 1.0 and res.u[3, 1] == -1.0
    assert np.all(res.u >= Unicycle().control_low) and np.all(res.u <= Unicycle().control_high)


@pytest.mark.parametrize("barrier", [OR, PROB], ids=["or", "probability"])
@pytest.mark.parametrize("dyn", [Unicycle(), SingleIntegrator(0.1)], ids=["unicycle", "single"])
def test_idempotent_and_leaves_safe_nominal_unchanged(barrier, dyn):
    rng = np.random.default_rng(3)
    n = 100
    x = swarm_near(rng, n, radius=0.45)
    w = _boundary_w(rng, barrier, n)
    f = SafetyFilter(barrier, dyn, n, dt=0.05)
    u_nom = dyn.clip(rng.uniform(dyn.control_low, dyn.control_high, size=(n, 2)))[0]
    first = f(x, w, u_nom)
    second = f(x, w, first.u)
    np.testing.assert_array_equal(second.u, first.u)
    assert not second.intervened.any()
    safe = ~first.intervened
    assert 10 < safe.sum() < n - 10
    np.testing.assert_array_equal(first.u[safe], u_nom[safe])


def test_wrong_shapes_are_refused():
    f = SafetyFilter(OR, Unicycle(), 3)
    with pytest.raises(ValueError, match=r"u_nominal must have shape \(3, 2\), got \(3,\)"):
        f(np.zeros((3, 3)), np.zeros((3, 1, 1)), np.zeros(3))
    with pytest.raises(ValueError, match=r"z must have shape \(2, 1, 1\), got \(3, 1, 1\)"):
        f(np.zeros((2, 3)), np.zeros((3, 1, 1)), np.zeros((3, 2)))


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"gamma": 0.0}, "gamma must be finite and > 0, got 0.0"),
    ({"gamma": -1}, "gamma"),
    ({"dt": 0}, "dt must be finite and > 0"),
    ({"mode": "fast"}, "mode must be one of"),
    ({"solver": "cvx"}, "solver must be one of"),
    ({"solver": "osqp"}, "solver='osqp' solves the QP of mode='continuous'"),
])
def test_configuration_errors(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        SafetyFilter(OR, Unicycle(), 3, **kwargs)


def test_continuous_mode_warns_when_discretisation_voids_the_guarantee():
    with pytest.warns(GuaranteeWarning, match=r"n·γ·dt = 8·5.0·0.05 = 2 >= 1"):
        SafetyFilter(OR, Unicycle(), 8, gamma=5.0, dt=0.05, mode="continuous")


def test_transfer_control_eq_26_32():
    rng = np.random.default_rng(4)
    n = 500
    x = swarm_near(rng, n, radius=0.5)
    k = rng.normal(size=(n, 2)) * 0.2
    u, ok = transfer_control(x, k, np.zeros((n, 2)), np.zeros(n), 2.0, 0.1, 1.0)
    h = np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], axis=1)
    assert ok.all()
    np.testing.assert_allclose(u[:, 0], np.clip((h * k).sum(1), 0, 0.1))
    # with the constraint of eq. (16): the chosen speed satisfies eq. (27)
    a, b = OR.continuous_rows(x, OR.phi(x), gamma=0.5)
    u, ok = transfer_control(x, k, a[:, :2], b, 2.0, 0.1, 1.0)
    assert ok.all()
    assert np.all((a[:, :2] * h).sum(1) * u[:, 0] >= b - 1e-12)
    assert np.all((u[:, 0] >= 0) & (u[:, 0] <= 0.1) & (np.abs(u[:, 1]) <= 1.0))
