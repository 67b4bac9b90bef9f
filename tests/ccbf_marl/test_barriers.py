"""Barriers: eq. (9), the built-ins, the sampled-and-checked claims, Theorems 1 and 2 inequalities."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from ccbf_marl import BarrierError, ConfigError, GuaranteeWarning
from ccbf_marl.barriers import (
    ConsensusBarrier,
    GaussianLink,
    Term,
    or_constraint,
    probability_constraint,
    task_success,
)

from .util import swarm_near

OR = or_constraint((0.2, -0.1), 0.5)
LINK = GaussianLink((0.2, -0.1), 0.5, 0.9)
PROB = probability_constraint(LINK, 0.1)


def test_or_constraint_value_is_eq_17_with_margin():
    x = swarm_near(np.random.default_rng(0), 10, (0.2, -0.1), 0.8)
    d2 = np.sum((x[:, :2] - [0.2, -0.1]) ** 2, axis=1)
    assert OR.value(x) == pytest.approx(np.sum(np.maximum(0.25 - d2, 0)) - 1e-6, abs=1e-15)
    assert OR.theorems == ("theorem1", "theorem2")


def test_probability_value_is_eq_23():
    x = swarm_near(np.random.default_rng(1), 6, (0.2, -0.1), 2.0)
    p = LINK(x)
    assert PROB.value(x) == pytest.approx(1 - np.prod(1 - p) - 0.1 - 1e-6, abs=1e-12)
    assert PROB.theorems == ("theorem1", "theorem2")


@pytest.mark.parametrize("barrier", [OR, PROB, task_success(LINK, 0.2)])
def test_jacobian_matches_finite_differences(barrier):
    x = swarm_near(np.random.default_rng(2), 20, (0.2, -0.1), 0.9)
    jac = barrier.phi_jacobian(x)
    h = 1e-7
    for k in range(3):
        e = np.zeros(3)
        e[k] = h
        fd = (barrier.phi(x + e) - barrier.phi(x - e)) / (2 * h)
        np.testing.assert_allclose(jac[..., k], fd, atol=1e-6)


def test_or_generalised_derivative_is_zero_outside():
    x = np.array([[2.0, 2.0, 0.0], [0.2, -0.1, 0.0]])
    jac = OR.phi_jacobian(x)
    assert np.all(jac[0] == 0)
    assert np.all(jac[1] == 0)  # at the centre the gradient of h vanishes too


def test_task_success_composes_to_eq_10():
    rng = np.random.default_rng(3)
    ts = task_success(LINK, 0.3)
    assert ts.guarantee == "theorem1" and ts.n_terms == 2
    for _ in range(100):
        x = swarm_near(rng, 2, (0.2, -0.1), 1.0)
        p = LINK(x)
        assert ts.value(x) == pytest.approx(1 - (1 - p[0]) * (1 - p[1]) - 0.3, abs=1e-12)


def test_task_success_is_conservative_for_more_robots():
    rng = np.random.default_rng(4)
    ts = task_success(LINK, 0.3)
    for _ in range(200):
        x = swarm_near(rng, 5, (0.2, -0.1), 1.5)
        if ts.value(x) >= 0:
            assert 1 - np.prod(1 - LINK(x)) >= 0.3


def test_false_concavity_claim_is_refused():
    convex = Term(outer=lambda c: c[..., 0] ** 2, outer_grad=lambda c: 2 * c, inner=lambda x: x[:, :1],
                  inner_jac=lambda x: np.eye(3)[None, :1].repeat(len(x), 0), concave=True, name="sq")
    with pytest.raises(BarrierError, match="'sq' is declared concave"):
        ConsensusBarrier([convex])


def test_false_monotone_claim_is_refused():
    bump = Term(outer=lambda c: -c[..., 0] ** 2, outer_grad=lambda c: -2 * c, inner=lambda x: x[:, :1],
                inner_jac=lambda x: np.eye(3)[None, :1].repeat(len(x), 0), monotone="increasing", name="b")
    with pytest.raises(BarrierError, match="declared monotone increasing"):
        ConsensusBarrier([bump])


def test_wrong_gradient_is_refused():
    t = Term(outer=lambda c: -c[..., 0] ** 2, outer_grad=lambda c: -c, inner=lambda x: x[:, :1],
             inner_jac=lambda x: np.eye(3)[None, :1].repeat(len(x), 0), concave=True, name="g")
    with pytest.raises(BarrierError, match="outer_grad disagrees"):
        ConsensusBarrier([t])


def test_no_theorem_warns():
    t = Term(outer=lambda c: np.sin(c[..., 0]), outer_grad=np.cos, inner=lambda x: x[:, :1],
             inner_jac=lambda x: np.eye(3)[None, :1].repeat(len(x), 0), name="sin")
    with pytest.warns(GuaranteeWarning, match="guarantees no forward invariance"):
        b = ConsensusBarrier([t])
    assert b.guarantee is None


@pytest.mark.parametrize(("call", "match"), [
    (lambda: or_constraint((0, 0), 0.0), "radius must be finite and > 0, got 0.0"),
    (lambda: or_constraint((0, 0), -1), "radius"),
    (lambda: or_constraint((0, np.nan), 1), "center must be a finite"),
    (lambda: or_constraint((0, 0), 1, margin=-1), "margin must lie in"),
    (lambda: probability_constraint(LINK, 1.0), "q must lie in the open interval"),
    (lambda: probability_constraint(LINK, 0.0), "q must lie in the open interval"),
    (lambda: probability_constraint(lambda x: x, 0.1), "link_probability must be callable with a .gradient"),
    (lambda: GaussianLink((0, 0), 1.0, p_max=1.0), "p_max must lie in the open interval"),
    (lambda: task_success(LINK, 1.5), "q must lie"),
])
def test_bad_configuration_messages(call, match):
    with pytest.raises(ConfigError, match=match):
        call()


ys = arrays(np.float64, st.integers(1, 12).map(lambda n: (n, 1, 1)),
            elements=st.floats(-0.3, 0.3, allow_nan=False))


@settings(max_examples=200, deadline=None, derandomize=True)
@given(ys)
def test_theorem1_inequality(y):
    """Σ_i Φ(n y_i)/n ≤ Φ(Σ_i y_i) for the concave built-ins (Jensen, proof of Theorem 1)."""
    for barrier in (OR, PROB):
        yy = -np.abs(y) if barrier is PROB else y
        n = len(yy)
        lhs = barrier.lyapunov(yy) / n
        rhs = float(np.sum(barrier.outer(yy.sum(axis=0))))
        assert lhs <= rhs + 1e-12


@settings(max_examples=200, deadline=None, derandomize=True)
@given(ys)
def test_theorem2_inequality(y):
    """min_i Φ(n y_i) ≤ Φ(Σ_i y_i) for monotone scalar Φ (proof of Theorem 2)."""
    for barrier in (OR, PROB):
        yy = -np.abs(y) if barrier is PROB else y
        assert np.min(barrier.estimates(yy)) <= float(np.sum(barrier.outer(yy.sum(axis=0)))) + 1e-12
