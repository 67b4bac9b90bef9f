"""The batched world equals E separate dict envs row for row; its graph helpers equal the unbatched ones."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl import CCBFShield
from ccbf_marl.shield_core import ShieldCore
from envs import swarm_comm_v0
from envs.swarm_comm.batched import BatchedSwarmComm
from envs.swarm_comm.graph import edges_from_slots, edges_from_slots_batched, k_nearest, k_nearest_batched


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
@pytest.mark.parametrize("dynamics", ["unicycle", "single_integrator"])
def test_batched_world_equals_separate_envs(comm_model, dynamics):
    E, n, T = 3, 8, 60
    b = BatchedSwarmComm(E, n_robots=n, comm_model=comm_model, dynamics=dynamics, max_cycles=T)
    b.reset(seed=0)
    envs = [swarm_comm_v0.parallel_env(n_robots=n, comm_model=comm_model, dynamics=dynamics, max_cycles=T)
            for _ in range(E)]
    for e, env in enumerate(envs):
        env.reset(seed=e)
        env.poses = b.poses[e * n:(e + 1) * n]
    b.set_poses(b.poses)
    rng = np.random.default_rng(0)
    lo, hi = b.action_space.low, b.action_space.high
    for t in range(T):
        u = rng.uniform(lo - 0.02, hi + 0.02, size=(E * n, 2))
        obs, rew, cost, trunc, _ = b.step(u)
        for e, env in enumerate(envs):
            o, r, _, tr, inf = env.step({a: u[e * n + i] for i, a in enumerate(env.possible_agents)})
            np.testing.assert_array_equal(np.stack(list(o.values())), obs[e * n:(e + 1) * n], err_msg=str(t))
            np.testing.assert_array_equal(np.array(list(r.values())), rew[e * n:(e + 1) * n])
            assert inf["robot_0"]["cost"] == cost[e] and tr["robot_0"] == trunc[e]
        np.testing.assert_allclose(b.barrier_values(), [env.barrier_value() for env in envs], rtol=1e-13)
    assert trunc.all()


def test_batched_shield_core_equals_the_dict_shield():
    """One ShieldCore over E stacked swarms filters exactly as E CCBFShields do."""
    E, n = 4, 8
    b = BatchedSwarmComm(E, n_robots=n)
    b.reset(seed=3)
    core = ShieldCore(b.barrier, b.dynamics, n, b.dt)
    core.reset(b.poses)
    shields = [CCBFShield(swarm_comm_v0.parallel_env(n_robots=n)) for _ in range(E)]
    for e, sh in enumerate(shields):
        sh.reset(seed=e, options={"poses": b.poses[e * n:(e + 1) * n]})
    intervened = 0
    for _ in range(200):
        away = np.arctan2(b.poses[:, 1], b.poses[:, 0]) - b.poses[:, 2]       # leave the base station
        u = np.stack([np.full(E * n, 0.1), np.clip(3 * np.angle(np.exp(1j * away)), -1, 1)], axis=1)
        res = core.decide(b.poses, b.communication_edges(), u)
        intervened += res.intervened.sum()
        b.step(res.u)
        core.observe(b.poses)
        for e, sh in enumerate(shields):
            _, _, _, _, infos = sh.step({a: u[e * n + i] for i, a in enumerate(sh.possible_agents)})
            got = np.stack([infos[a]["shield_action_filtered"] for a in sh.possible_agents])
            np.testing.assert_array_equal(got, res.u[e * n:(e + 1) * n])
    assert intervened > 50


@pytest.mark.parametrize("n", [1, 2, 5, 8, 40, 70])
@pytest.mark.parametrize("neighbour_range", [None, 0.2])
def test_batched_graph_helpers_equal_the_unbatched(n, neighbour_range):
    rng = np.random.default_rng(n)
    E, k = 6, 3
    p = rng.uniform(-0.5, 0.5, size=(E, n, 2))
    nb = k_nearest_batched(p, k, neighbour_range)
    for e in range(E):
        ref = k_nearest(p[e], k, neighbour_range)
        np.testing.assert_array_equal(nb.slots[e * n:(e + 1) * n] - e * n, ref.slots)
        np.testing.assert_array_equal(nb.mask[e * n:(e + 1) * n], ref.mask)
        np.testing.assert_array_equal(nb.rel[e * n:(e + 1) * n], ref.rel)
    np.testing.assert_array_equal(edges_from_slots_batched(nb.slots, nb.mask, n),
                                  edges_from_slots(nb.slots, nb.mask))


def test_bad_input():
    with pytest.raises(ValueError, match="n_envs must be an integer >= 1, got 0"):
        BatchedSwarmComm(0)
    b = BatchedSwarmComm(2, n_robots=3)
    b.reset(seed=0)
    with pytest.raises(ValueError, match=r"actions must have shape \(6, 2\), got \(3, 2\)"):
        b.step(np.zeros((3, 2)))
    u = np.zeros((6, 2))
    u[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"action of row 4 \(env 1, robot 1\) is not finite"):
        b.step(u)
