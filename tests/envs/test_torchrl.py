"""TorchRL's own PettingZooWrapper takes the shielded env unmodified: its specs check passes (flat numeric
infos with the same keys from reset on), and a rollout carries the shield's entries per robot."""

from __future__ import annotations

import numpy as np
import pytest

torchrl = pytest.importorskip("torchrl")

from torchrl.envs.libs.pettingzoo import PettingZooWrapper  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from ccbf_marl import CCBFShield  # noqa: E402
from envs import swarm_comm_v0  # noqa: E402


@pytest.mark.parametrize("mode", ["sampled", "off"])
def test_pettingzoo_wrapper_over_the_shield_passes_check_env_specs(mode):
    env = PettingZooWrapper(CCBFShield(swarm_comm_v0.parallel_env(n_robots=4, max_cycles=20), mode=mode))
    check_env_specs(env)
    td = env.rollout(25, break_when_any_done=False)            # across an episode end (auto-reset)
    info = td["next", "robot", "info"]
    assert info["shield_status"].shape == (25, 4) and info["shield_action_filtered"].shape == (25, 4, 2)
    u = info["shield_action_filtered"].numpy()
    assert np.isfinite(u).all() and (u[..., 0] >= 0).all() and (u[..., 0] <= 0.1).all()
    assert td["robot", "observation"].shape == (25, 4, 21)
