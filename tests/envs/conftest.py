"""Shared helpers of the ``swarm_comm_v0`` tests."""

from __future__ import annotations

import numpy as np
import pytest


def _random_actions(env, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {a: rng.uniform(env.action_space(a).low, env.action_space(a).high).astype(np.float32)
            for a in env.agents}


@pytest.fixture
def random_actions():
    """``f(env, rng)``: one seeded uniform action per live agent, drawn from its action space's box."""
    return _random_actions
