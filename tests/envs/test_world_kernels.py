"""The compiled world step (``envs/swarm_comm/world_kernels.py``) equals the numpy one to the rounding
(1e-12; the backend contract is 1e-10 end to end, ``tests/test_backends.py``)."""

from __future__ import annotations

import numpy as np
import pytest

from envs import swarm_comm_v0
from envs.swarm_comm import observations as obs_mod
from envs.swarm_comm import rewards as rew_mod
from envs.swarm_comm import world_kernels as wk
from envs.swarm_comm.config import make_config
from envs.swarm_comm.graph import k_nearest
from envs.swarm_comm.world import make_dynamics, pose_terms

pytestmark = pytest.mark.skipif(not wk.HAVE_NUMBA, reason="the compiled mirror needs numba")


def _numpy_step(p, u, frozen, cfg, goal, base, d_prev, reached):
    dyn = make_dynamics(cfg)
    u, clipped = dyn.clip(u)
    u = np.where(frozen[:, None], 0.0, u)
    p = dyn.step(p, u, cfg.dt)
    cos_sin, d, in_range, link, sq_base = pose_terms(p, goal, base, cfg)
    bonus, reached = rew_mod.arrival(d, cfg.goal_radius, reached, cfg.arrival_bonus)
    r = (rew_mod.progress(d_prev, d, cfg.progress_coef) + bonus
         + rew_mod.effort(u, dyn.control_high, cfg.effort_coef))
    return p, cos_sin, d, in_range, link, r, clipped, reached, sq_base


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_advance_equals_the_numpy_step(comm_model):
    cfg = make_config(n_robots=8, comm_model=comm_model)
    rng = np.random.default_rng(7)
    N = 3000
    p = np.column_stack([rng.uniform(-4, 4, (N, 2)), rng.uniform(-np.pi, np.pi, N)])
    u = rng.uniform([-0.05, -1.5], [0.15, 1.5], (N, 2))
    u[:200, 1] = 0.0                                        # straight lines: the sinc's 0/0 case
    u[200:300] = [0.1, 1.0]                                 # on the bounds exactly
    frozen = rng.random(N) < 0.1
    goal, base = np.array(cfg.goal), np.array(cfg.base_station)
    d_prev = np.hypot(p[:, 0] - goal[0], p[:, 1] - goal[1])
    reached = rng.random(N) < 0.3
    p[300:400, :2] = goal + rng.uniform(-0.1, 0.1, (100, 2))  # some arrive now
    want = _numpy_step(p, u, frozen, cfg, goal, base, d_prev, reached)
    got_reached = reached.copy()
    params = wk.advance_params(cfg, goal, base)
    poses, (cos_sin, d_goal, in_range, link, sq_base), reward, clipped = wk.advance(p, u, frozen, cfg, params,
                                                                                   d_prev, got_reached)
    got = (poses, cos_sin, d_goal, in_range, link, reward, clipped, got_reached, sq_base)
    names = ("poses", "cos_sin", "d_goal", "in_range", "link", "reward", "clipped", "reached", "sq_base")
    for name, a, b in zip(names, got, want, strict=True):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b), rtol=0, atol=1e-12, err_msg=name)
    assert clipped.any() and not clipped.all() and (got_reached & ~reached).any()


def test_observe_equals_the_numpy_layout():
    cfg = make_config(n_robots=60, neighbours=5, neighbour_range=1.0, obs_clip=3.0)
    rng = np.random.default_rng(3)
    p = np.column_stack([rng.uniform(-5, 5, (60, 2)), rng.uniform(-np.pi, np.pi, 60)])  # some beyond the clip
    cos_sin = (np.cos(p[:, 2]), np.sin(p[:, 2]))
    link = rng.random(60)
    nb = k_nearest(p[:, :2], cfg.neighbours, cfg.neighbour_range)
    assert not nb.mask.all() and nb.mask.any()
    goal, base = np.array(cfg.goal), np.array(cfg.base_station)
    want = obs_mod.observe_all(p, cos_sin, goal, base, link, nb, cfg.obs_clip)
    wide = np.full((60, want.shape[1] + 4), 7.0, dtype=np.float32)
    got = wk.observe(p, cos_sin, goal, base, link, nb, cfg.obs_clip, wide)
    np.testing.assert_allclose(got[:, :want.shape[1]], want, rtol=0, atol=1e-6)   # float32
    np.testing.assert_array_equal(got[:, want.shape[1]:], 7.0)   # columns past the layout untouched
    assert (np.abs(want[:, 2:6]) == 3.0).any()                    # the clip was exercised


@pytest.mark.skipif(not wk.HAVE_NUMBA, reason="no numba")
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_compiled_env_runs_the_numpy_env_trajectory(comm_model):
    """The same seed and actions give the same episode, with and without the compiled step (1e-12)."""
    def rollout(compiled):
        env = swarm_comm_v0.parallel_env(n_robots=6, comm_model=comm_model, max_cycles=80,
                                         failures={"robot_2": 30}, backend="numba" if compiled else "numpy")
        obs, _ = env.reset(seed=11)
        rng = np.random.default_rng(0)
        out = [np.stack(list(obs.values()))]
        while env.agents:
            acts = {a: rng.uniform([-0.01, -1.2], [0.11, 1.2]) for a in env.agents}
            obs, rew, _, _, inf = env.step(acts)
            out += [np.stack(list(obs.values())), np.array(list(rew.values())), env.poses.copy(),
                    np.array([i["cost"] for i in inf.values()])]
        return out, env.clip_count

    fast, fast_clips = rollout(True)
    slow, slow_clips = rollout(False)
    assert fast_clips == slow_clips > 0
    for a, b in zip(fast, slow, strict=True):
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-12)


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_env_barrier_value_is_the_barriers_own(comm_model):
    """The env takes B from the squared distances it already has: exactly ``barrier.value(poses)``."""
    env = swarm_comm_v0.parallel_env(n_robots=12, comm_model=comm_model, max_cycles=60)
    env.reset(seed=4)
    rng = np.random.default_rng(4)
    while env.agents:
        env.step({a: rng.uniform([0.0, -1.0], [0.1, 1.0]) for a in env.agents})
        assert env.barrier_value() == env.barrier.value(env.poses)
