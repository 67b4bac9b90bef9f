"""Env, shield and SwarmVecEnv pickle, and a copy steps exactly as the original (subprocess vector envs
and distributed runners pickle them; the barriers once held lambdas, which do not pickle)."""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from agents import GoToGoal, SwarmVecEnv
from ccbf_marl import CCBFShield, or_constraint, probability_constraint, task_success
from ccbf_marl.barriers import GaussianLink
from envs import swarm_comm_v0

CONFIGS = [dict(), dict(comm_model="probability"), dict(dynamics="single_integrator"),
           dict(link_drop=0.2, link_drop_mode="one_sided", message_delay=1, message_noise=1e-4,
                failures={"robot_2": 6})]


def _same(a, b):
    """Two PettingZoo step tuples (or reset pairs) hold the same values."""
    for x, y in zip(a, b, strict=True):
        assert x.keys() == y.keys()
        for k in x:
            np.testing.assert_equal(x[k], y[k])


@pytest.mark.parametrize("kw", CONFIGS)
@pytest.mark.parametrize("shielded", [False, True])
def test_a_pickled_env_steps_exactly_as_the_original(kw, shielded):
    env = swarm_comm_v0.parallel_env(n_robots=6, max_cycles=40, **kw)
    env = CCBFShield(env) if shielded else env
    obs, _ = env.reset(seed=3)
    policy = GoToGoal(env)
    for _ in range(5):                                  # mid-episode: consensus, faults, delays in flight
        obs, *_ = env.step(policy.act(obs))
    twin = pickle.loads(pickle.dumps(env))
    deep = copy.deepcopy(env)
    for _ in range(20):
        act = policy.act(obs)
        out = env.step(act)
        _same(out, twin.step(act))
        _same(out, deep.step(act))
        obs = out[0]
    twin.reset(seed=9)
    env.reset(seed=9)
    np.testing.assert_array_equal(env.unwrapped.poses, twin.unwrapped.poses)


def test_a_rendering_env_pickles_without_its_window():
    env = swarm_comm_v0.parallel_env(render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    twin = pickle.loads(pickle.dumps(env))
    np.testing.assert_array_equal(twin.render(), frame)


def test_a_pickled_vec_env_steps_exactly_as_the_original():
    vec = SwarmVecEnv(3, n_robots=5, seed=1)
    vec.reset()
    rng = np.random.default_rng(0)
    acts = [rng.uniform([0.0, -1.0], [0.1, 1.0], (vec.num_envs, 2)) for _ in range(12)]
    for a in acts[:4]:
        vec.step(a)
    twin = pickle.loads(pickle.dumps(vec))
    for a in acts[4:]:
        o1, r1, d1, _ = vec.step(a)
        o2, r2, d2, _ = twin.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)


@pytest.mark.parametrize("barrier", [or_constraint((0.1, 0.2), 0.5),
                                     probability_constraint(GaussianLink((0, 0), 0.5, 0.9), 0.2),
                                     task_success(GaussianLink((0, 0), 0.5, 0.9), 0.3)])
def test_the_built_in_barriers_pickle(barrier):
    twin = pickle.loads(pickle.dumps(barrier))
    x = np.random.default_rng(0).uniform(-0.6, 0.6, (7, 3))
    np.testing.assert_array_equal(twin.phi(x), barrier.phi(x))
    assert twin.value(x) == barrier.value(x)


@pytest.mark.parametrize("copy_by", ["none", "pickle", "deepcopy"])
def test_the_parameters_the_compiled_step_copies_stay_immutable(copy_by):
    """The compiled step reads its own copy of the goal and the base station (``advance_params``) and the
    compiled filter its barrier's ``radial_params``, while the numpy formulas read the arrays: an edit in
    place would split the backends silently. Those arrays refuse writes and a flipped flag, on a copy too
    (numpy unpickles arrays writable)."""
    from envs.swarm_comm.batched import BatchedSwarmComm

    shield = CCBFShield(swarm_comm_v0.parallel_env(n_robots=4, comm_model="probability"))
    shield.reset(seed=0)
    batch = BatchedSwarmComm(n_envs=2)
    made = {"none": lambda o: o, "pickle": lambda o: pickle.loads(pickle.dumps(o)), "deepcopy": copy.deepcopy}
    for obj in (shield, batch):
        twin = made[copy_by](obj)
        env = twin.unwrapped if hasattr(twin, "unwrapped") else twin
        arrays = [env.goal, env.base_station, env.barrier.center, env.barrier.radial_params]
        if obj is shield:
            arrays += [twin.core.barrier.center, twin.core.barrier.radial_params]
        for arr in arrays:
            with pytest.raises(ValueError, match="WRITEABLE"):
                arr.flags.writeable = True
            with pytest.raises(ValueError, match="read-only"):
                arr[0] = arr[0]
