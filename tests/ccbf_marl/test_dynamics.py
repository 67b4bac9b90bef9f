"""Unit tests of the shared robot models (the env's integrator tests live in tests/envs)."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import ConfigError, SingleIntegrator, Unicycle


def test_step_is_exactly_linear_in_v_through_displacement():
    """The sampled filter solves for v on p + v·d; the env's step must be that, bit for bit."""
    uni = Unicycle()
    rng = np.random.default_rng(0)
    x = rng.normal(size=(5000, 3))
    u = rng.uniform(uni.control_low, uni.control_high, size=(5000, 2))
    u[:100, 1] = 0.0
    d = uni.displacement(x, u[:, 1], 0.05)
    nxt = uni.step(x, u, 0.05)
    np.testing.assert_array_equal(nxt[:, 0], x[:, 0] + u[:, 0] * d[:, 0])
    np.testing.assert_array_equal(nxt[:, 1], x[:, 1] + u[:, 0] * d[:, 1])
    assert np.all((nxt[:, 2] >= -np.pi) & (nxt[:, 2] < np.pi))


def test_clip_and_fallback():
    uni = Unicycle(0.1, 1.0)
    c, mask = uni.clip(np.array([[0.2, -3.0], [0.05, 0.5]]))
    np.testing.assert_array_equal(c, [[0.1, -1.0], [0.05, 0.5]])
    np.testing.assert_array_equal(mask, [True, False])
    np.testing.assert_array_equal(uni.fallback(np.array([[0.1, np.nan], [0.1, 5.0]])), [[0, 0], [0, 1.0]])
    si = SingleIntegrator(0.1)
    c, mask = si.clip(np.array([[0.3, 0.4], [0.03, 0.04]]))
    np.testing.assert_allclose(c, [[0.06, 0.08], [0.03, 0.04]])
    np.testing.assert_array_equal(mask, [True, False])
    again, mask2 = si.clip(c)
    np.testing.assert_array_equal(again, c)                  # idempotent
    assert not mask2.any()


def test_g_matches_the_step_derivative():
    uni = Unicycle()
    x = np.array([[0.1, 0.2, 0.7]])
    u = np.array([[0.08, 0.3]])
    h = 1e-7
    fd = (uni.step(x, u, h) - x) / h
    np.testing.assert_allclose(fd[0], (uni.g(x)[0] @ u[0]), atol=1e-6)


@pytest.mark.parametrize(("make", "match"), [
    (lambda: Unicycle(v_max=0), "v_max must be finite and > 0"),
    (lambda: Unicycle(w_max=np.inf), "w_max must be finite and > 0"),
    (lambda: SingleIntegrator(speed=-1), "speed must be finite and > 0"),
])
def test_bad_bounds(make, match):
    with pytest.raises(ConfigError, match=match):
        make()
