"""The fused kernel (numba and its uncompiled twin) agrees with the general safety filter."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import Unicycle, or_constraint, probability_constraint
from ccbf_marl import kernels as kernels_mod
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
@pytest.mark.parametrize("backend", ["python"] + (["numba"] if HAVE_NUMBA else []))
def test_kernel_matches_the_general_filter(name, dt, backend):
    barrier = BARRIERS[name]
    rng = np.random.default_rng(0)
    n = 400
    x, w, u = boundary_case(rng, barrier, n)
    general = SafetyFilter(barrier, Unicycle(), n, gamma=5.0, dt=dt, backend="numpy")(x, w, u)
    uk, status, est, delta, clipped, intervened = sampled_unicycle_radial(
        x, w[:, 0, 0], barrier.phi(x)[:, 0, 0], u, n, general_rho(n, dt), dt, 0.1, 1.0,
        barrier.radial_params, backend=backend)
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
def test_parallel_kernel_is_bit_identical(monkeypatch):
    from ccbf_marl import kernels
    barrier = BARRIERS["probability"]
    rng = np.random.default_rng(4)
    n = 30_000
    x, w, u = boundary_case(rng, barrier, n)
    args = (x, w[:, 0, 0], barrier.phi(x)[:, 0, 0], u, n, 0.9, 0.05, 0.1, 1.0, barrier.radial_params)
    assert n >= kernels.FILTER_PARALLEL_MIN_ROWS
    seq = sampled_unicycle_radial(*args, backend="numba")   # the serial loop
    calls = []
    threaded = kernels._run_par
    monkeypatch.setattr(kernels, "_run_par", lambda *a: calls.append(1) or threaded(*a))
    monkeypatch.setattr(kernels, "_FILTER_CHOOSERS", {})
    for _ in range(4):            # the chooser times each build twice first: serial, serial, threaded, ...
        par = sampled_unicycle_radial(*args)
        for p_, s_ in zip(par, seq, strict=True):
            np.testing.assert_array_equal(p_, s_)
    assert len(calls) == (2 if kernels.numba.get_num_threads() > 1 else 0)


def test_build_chooser_runs_the_faster_build_and_follows_a_change():
    """Serial (0) vs threaded (1): the first call of each is left untimed, then the faster one runs, the
    other every probe_every-th call; when the threaded one slows down (another load on the cores) the
    chooser goes serial, and back when it recovers."""
    chooser = kernels_mod.BuildChooser(probe_every=10)
    cost = [1.0, 0.5]
    runs = []

    def call(n):
        for _ in range(n):
            b = chooser.pick()
            runs.append(b)
            chooser.record(b, cost[b] * (100.0 if chooser.seen[b] == 0 else 1.0))   # compile: slow
        return runs[-n:]

    assert call(4) == [0, 0, 1, 1]
    recent = call(50)
    assert recent.count(0) == 5 and recent.count(1) == 45     # a serial probe every 10th call
    cost[1] = 3.0                                              # the second core is busy elsewhere
    assert call(20)[-10:].count(1) <= 1
    cost[1] = 0.5
    assert call(20)[-10:].count(1) == 9                        # threaded again, one serial probe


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
