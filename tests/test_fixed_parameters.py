"""Parameters that other parts copy when an object is built are read-only afterwards.

``env.dt = 0.2`` used to be accepted: the numpy step then moved the robots 0.2 s while the shield's filter
predicted 0.05 s (the sampled guarantee broke silently), and the compiled step ignored it (the backends
split silently). Every such assignment now raises ``AttributeError`` naming the value and what to do."""

from __future__ import annotations

import numpy as np
import pytest

from agents import SwarmVecEnv
from ccbf_marl import CCBFShield
from ccbf_marl.kernels import HAVE_NUMBA
from envs import swarm_comm_v0
from envs.swarm_comm.batched import BatchedSwarmComm


def _objects():
    env = swarm_comm_v0.parallel_env(n_robots=4)
    shield = CCBFShield(swarm_comm_v0.parallel_env(n_robots=4))
    venv = SwarmVecEnv(n_envs=2, n_robots=4)
    return {"env": (env, ("n_robots", "neighbours", "dt", "comm_radius", "min_success", "dynamics",
                          "barrier", "config", "backend")),
            "batch": (BatchedSwarmComm(2, n_robots=4),
                      ("n_envs", "n_robots", "neighbours", "dt", "dynamics", "barrier", "config", "backend")),
            "shield": (shield, ("mode", "gamma", "k_L", "barrier", "noise_margin", "backend")),
            "core": (shield.core, ("mode", "barrier", "noise_margin", "backend")),
            "filter": (shield.core.filter, ("barrier", "dynamics", "gamma", "dt", "mode", "backend")),
            "consensus": (shield.core.consensus, ("barrier", "k_L", "dt", "backend")),
            "vec_env": (venv, ("n_robots", "n_copies", "shield_mode", "backend"))}


@pytest.mark.parametrize("which", ["env", "batch", "shield", "core", "filter", "consensus", "vec_env"])
def test_assigning_a_fixed_parameter_is_refused_and_changes_nothing(which):
    obj, names = _objects()[which]
    for name in names:
        before = getattr(obj, name)
        with pytest.raises(AttributeError, match=rf"{type(obj).__name__}\.{name} is fixed when it is built "
                                                 r"\(it is .*; got 'new'\): build another"):
            setattr(obj, name, "new")
        assert getattr(obj, name) is before


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_the_step_keeps_the_built_dt(backend):
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("needs numba")
    env = swarm_comm_v0.parallel_env(n_robots=6, backend=backend)
    shield = CCBFShield(env, mode="off")          # (off: nobody's speed is filtered)
    shield.reset(seed=0)
    with pytest.raises(AttributeError, match=r"SwarmCommEnv\.dt is fixed"):
        env.dt = 0.2
    before = np.array(env.poses)
    shield.step({a: np.array([0.1, 0.0]) for a in shield.agents})
    moved = np.hypot(*(np.array(env.poses) - before)[:, :2].T)
    np.testing.assert_allclose(moved, 0.1 * 0.05, rtol=1e-9)   # v·dt of the built dt, every robot


@pytest.mark.parametrize("when", ["reset", "step", "set_poses", "reset_envs", "unpickled"])
def test_the_batched_poses_are_a_read_only_view(when):
    """Writing into ``world.poses`` was accepted and recomputed nothing: the graph, the requirement and a
    ShieldCore's consensus went stale (the next decisions were taken on estimates of the old poses). Now the
    view refuses writes and a flipped flag; ``set_poses`` places the robots."""
    import pickle

    world = BatchedSwarmComm(2, n_robots=4)
    world.reset(seed=0)
    if when == "step":
        world.step(np.tile([0.05, 0.1], (world.rows, 1)))
    elif when == "set_poses":
        world.set_poses(np.asarray(world.poses) + 0.01)
    elif when == "reset_envs":
        world.reset_envs(np.array([True, False]))
    elif when == "unpickled":
        world = pickle.loads(pickle.dumps(world))
    before = np.array(world.poses)
    with pytest.raises(ValueError, match="WRITEABLE"):
        world.poses.flags.writeable = True
    with pytest.raises(ValueError, match="read-only"):
        world.poses[0, 0] = 5.0
    with pytest.raises(AttributeError, match=r"read-only: set_poses\(poses\) places the robots"):
        world.poses = before + 1.0
    np.testing.assert_array_equal(world.poses, before)
