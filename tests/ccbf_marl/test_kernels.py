"""The compiled filter (the numba backend's mirror) agrees with the general safety filter."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import Unicycle, or_constraint, probability_constraint
from ccbf_marl.barriers import GaussianLink
from ccbf_marl.kernels import HAVE_NUMBA, sampled_unicycle_radial
from ccbf_marl.safety_filter import SafetyFilter

from .util import swarm_near

BARRIERS = {"or": or_constraint((0.1, -0.2), 0.5), "probability":
            probability_constraint(GaussianLink((0.1, -0.2), 0.5, 0.9), 0.1)}


def boundary_case(rng, barrier, n):
    x = swarm_near(rng, n, (0.1, -0.2), radius=0.8)
    est = rng.uniform(-0.001, 0.02, n)
    est[: n // 10] = rng.uniform(0.0, 2.0, n // 10)         # some robots far from the boundary
    if barrier.name == "or_constraint":
        c = est + barrier.margin
    else:
        c = np.log(np.maximum(1 - barrier.q - barrier.margin - est, 1e-9))
    w = (c / n)[:, None, None]
    u = rng.uniform([-0.05, -1.5], [0.15, 1.5], size=(n, 2))
    u[rng.uniform(size=n) < 0.05, 0] = np.nan
    u[rng.uniform(size=n) < 0.02, 1] = np.inf
    return x, w, u


@pytest.mark.parametrize("name", list(BARRIERS))
@pytest.mark.parametrize("dt", [0.02, 0.1, 0.3])
@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_kernel_matches_the_general_filter(name, dt):
    barrier = BARRIERS[name]
    rng = np.random.default_rng(0)
    n = 400
    x, w, u = boundary_case(rng, barrier, n)
    general = SafetyFilter(barrier, Unicycle(), n, gamma=5.0, dt=dt, backend="numpy")(x, w, u)
    uk, status, est, delta, clipped, intervened = sampled_unicycle_radial(
        x, w, barrier.phi(x), u, n, general_rho(n, dt), dt, 0.1, 1.0,
        barrier.radial_params)
    assert general.intervened.sum() > 20
    np.testing.assert_allclose(uk, general.u, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(status, general.status)
    np.testing.assert_allclose(est, general.estimate, atol=1e-12)
    np.testing.assert_allclose(delta, general.delta, atol=1e-12)
    np.testing.assert_array_equal(clipped, general.clipped)
    np.testing.assert_array_equal(intervened, general.intervened)


def general_rho(n, dt, gamma=5.0):
    return float(np.exp(-n * gamma * dt))


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("name", list(BARRIERS))
@pytest.mark.parametrize("gamma", [0.5, 5.0])
def test_continuous_mode_kernel_matches_the_general_path(name, gamma):
    barrier = BARRIERS[name]
    rng = np.random.default_rng(3)
    x, y, u = boundary_case(rng, barrier, 400)
    kw = dict(gamma=gamma, dt=1e-4, mode="continuous")
    a = SafetyFilter(barrier, Unicycle(), 400, backend="numba", **kw)(x, y, u)
    b = SafetyFilter(barrier, Unicycle(), 400, backend="numpy", **kw)(x, y, u)
    assert b.intervened.sum() > 10
    np.testing.assert_allclose(a.u, b.u, atol=1e-12, rtol=0)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_allclose(a.delta, b.delta, atol=1e-12)
    np.testing.assert_allclose(a.estimate, b.estimate, atol=1e-12)


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
@pytest.mark.parametrize("name", list(BARRIERS))
def test_off_mode_kernel_matches_the_general_path(name):
    barrier = BARRIERS[name]
    rng = np.random.default_rng(2)
    x, w, u = boundary_case(rng, barrier, 300)
    a = SafetyFilter(barrier, Unicycle(), 300, mode="off", backend="numba")(x, w, u)
    b = SafetyFilter(barrier, Unicycle(), 300, mode="off", backend="numpy")(x, w, u)
    np.testing.assert_array_equal(a.u, b.u)
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.clipped, b.clipped)
    np.testing.assert_allclose(a.estimate, b.estimate, atol=1e-12)
    assert not a.intervened.any() and not a.delta.any()


@pytest.mark.skipif(not HAVE_NUMBA, reason="numba not installed")
def test_filter_uses_the_kernel_and_agrees():
    barrier = BARRIERS["or"]
    rng = np.random.default_rng(1)
    x, w, u = boundary_case(rng, barrier, 100)
    fused = SafetyFilter(barrier, Unicycle(), 100, dt=0.05, backend="numba")
    plain = SafetyFilter(barrier, Unicycle(), 100, dt=0.05, backend="numpy")
    assert fused._fused and not plain._fused
    a, b = fused(x, w, u), plain(x, w, u)
    np.testing.assert_allclose(a.u, b.u, atol=1e-12)
    np.testing.assert_array_equal(a.intervened, b.intervened)
