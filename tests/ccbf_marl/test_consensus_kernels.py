"""The compiled consensus loops (``ccbf_marl/consensus_kernels.py``) equal the numpy code to the rounding."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import ConfigError, consensus_kernels, or_constraint
from ccbf_marl.consensus import ConsensusFilter, mix, mixing_weights
from ccbf_marl.dynamics import Unicycle
from ccbf_marl.shield_core import ShieldCore

from .util import random_graph

pytestmark = pytest.mark.skipif(not consensus_kernels.HAVE_NUMBA, reason="the compiled mirror needs numba")


def test_mix_kernel_equals_numpy_mix():
    rng = np.random.default_rng(0)
    for _ in range(30):
        n = int(rng.integers(2, 60))
        K = int(rng.integers(1, 4))
        edges = random_graph(rng, n, rng.uniform(0.05, 1.0)).astype(np.intp)
        k_L, dt = rng.uniform(1, 50), rng.uniform(0.01, 0.2)
        y = rng.normal(size=(n, K)) * 10.0 ** rng.integers(-3, 4)
        want = mix(y, edges, mixing_weights(edges, n, k_L, dt))
        got, bad = consensus_kernels.mix(y, edges, k_L * dt)
        assert bad == -1
        np.testing.assert_allclose(got, want, rtol=0, atol=1e-14)


@pytest.mark.parametrize("bad_edge", [[3, 3], [4, 2], [-1, 2], [0, 9]])
def test_filter_mix_rejects_bad_edges_on_the_compiled_path_too(bad_edge):
    f = ConsensusFilter(or_constraint((0.0, 0.0), 1.0), k_L=5.0, dt=0.05)
    f.reset(np.zeros((9, 3)))
    edges = np.array([[0, 1], bad_edge, [5, 6]], dtype=np.intp)
    with pytest.raises(ConfigError, match="0 <= i < j < n"):
        f.mix(edges)


def test_features_kernel_equals_numpy_fields():
    """The compiled fields equal the numpy reference's, clipping to the per-column bounds included."""
    rng = np.random.default_rng(1)
    n, k = 40, 5
    core = ShieldCore(or_constraint((0.0, 0.0), 1.0), Unicycle(), n, 0.05, backend="numpy")
    core.reset(np.column_stack([rng.uniform(-0.5, 0.5, (n, 2)), np.zeros(n)]))
    core.consensus.y = rng.normal(size=(n, 1, 1)) * np.where(rng.random((n, 1, 1)) < 0.3, 10.0, 1.0)
    slots = rng.integers(0, n, size=(n, k)).astype(np.intp)
    mask = rng.random((n, k)) < 0.7
    est = rng.normal(size=n) * 2e3                                     # some beyond ±OBS_CLIP
    want = core.features(slots, mask, est)
    low, high = core.field_bounds(k)
    for bound in (low, high):                                          # every column's clip is exercised
        assert (want == bound.astype(np.float32)).any(axis=0)[:2].all()
    assert (want >= low.astype(np.float32)).all() and (want <= high.astype(np.float32)).all()
    out = np.full((n, 3 + want.shape[1]), -5.0, dtype=np.float32)
    y = core.y.reshape(n, -1)
    (ylo, yhi), (elo, ehi) = core._y_box, core._est_box
    got = consensus_kernels.features(y, est, slots, mask, ylo, yhi, elo, ehi, out, 3)
    np.testing.assert_array_equal(got[:, 3:], want)
    np.testing.assert_array_equal(got[:, :3], -5.0)


def test_filter_mix_takes_the_same_values_on_both_paths(monkeypatch):
    """ConsensusFilter.mix with the kernel and without it: the same w (and so the same trajectory)."""
    rng = np.random.default_rng(2)
    n = 30
    x = np.column_stack([rng.uniform(-1, 1, (n, 2)), np.zeros(n)])
    edges = random_graph(rng, n, 0.3).astype(np.intp)
    f = ConsensusFilter(or_constraint((0.0, 0.0), 1.0), k_L=5.0, dt=0.05)
    f.reset(x)
    fast = f.mix(edges).copy()
    monkeypatch.setattr(consensus_kernels, "HAVE_NUMBA", False)
    np.testing.assert_allclose(f.mix(edges), fast, rtol=0, atol=1e-14)
