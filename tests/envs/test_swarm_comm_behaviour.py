"""Behaviour of ``swarm_comm_v0``: determinism, spaces, safety spec, cost, rewards, the task conflict."""

from __future__ import annotations

import numpy as np
import pytest

from ccbf_marl.dynamics import wrap_angle
from envs import swarm_comm_v0
from envs.swarm_comm.observations import ObsLayout

CONFIGS = [dict(), dict(comm_model="probability"), dict(dynamics="single_integrator"),
           dict(n_robots=30, neighbours=4, neighbour_range=0.2, comm_model="probability",
                dynamics="single_integrator")]


def _rollout(seed: int, steps: int, **kw):
    env = swarm_comm_v0.parallel_env(max_cycles=steps, **kw)
    obs, infos = env.reset(seed=seed)
    for a in env.possible_agents:
        env.action_space(a).seed(seed)
    trace = [(obs, None, infos, env.poses.copy())]
    while env.agents:
        actions = {a: env.action_space(a).sample() for a in env.agents}
        obs, rew, _, _, infos = env.step(actions)
        trace.append((obs, rew, infos, env.poses.copy()))
    return trace


@pytest.mark.parametrize("kw", CONFIGS)
def test_determinism_300_steps(kw):
    t1, t2 = _rollout(7, 300, **kw), _rollout(7, 300, **kw)
    assert len(t1) == len(t2) == 301
    for (o1, r1, i1, p1), (o2, r2, i2, p2) in zip(t1, t2, strict=True):
        np.testing.assert_array_equal(p1, p2)
        assert o1.keys() == o2.keys()
        for a in o1:
            np.testing.assert_array_equal(o1[a], o2[a])
        assert r1 == r2
        assert i1 == i2


def test_different_seeds_differ():
    t1, t2 = _rollout(1, 20), _rollout(2, 20)
    assert not np.array_equal(t1[0][3], t2[0][3])
    assert not np.array_equal(t1[-1][3], t2[-1][3])


def test_reset_without_seed_continues_the_generator():
    env = swarm_comm_v0.parallel_env()
    env.reset(seed=3)
    p1 = env.poses.copy()
    env.reset()
    assert not np.array_equal(p1, env.poses)
    env.reset(seed=3)
    np.testing.assert_array_equal(p1, env.poses)


@pytest.mark.parametrize("kw", CONFIGS)
def test_observations_in_space_with_exact_dtype(kw, random_actions):
    env = swarm_comm_v0.parallel_env(max_cycles=150, **kw)
    rng = np.random.default_rng(0)
    obs, _ = env.reset(seed=0)
    space = env.observation_space("robot_0")
    assert space.dtype == np.float32 and np.all(np.isfinite(space.low)) and np.all(np.isfinite(space.high))
    while True:
        for a, o in obs.items():
            assert o.dtype == np.float32 and o.shape == space.shape
            assert env.observation_space(a).contains(o), (a, o)
        s = env.state()
        assert s.dtype == np.float32 and env.state_space.contains(s)
        if not env.agents:
            break
        obs, *_ = env.step(random_actions(env, rng))


def test_observation_layout_values():
    env = swarm_comm_v0.parallel_env(n_robots=5, neighbours=3)
    env.reset(seed=4)
    obs = env.step({a: np.zeros(2) for a in env.agents})[0]
    lay = ObsLayout(3)
    p = env.poses
    for i, a in enumerate(env.agents):
        o = obs[a].astype(np.float64)
        c, s = np.cos(p[i, 2]), np.sin(p[i, 2])
        rot = np.array([[c, s], [-s, c]])
        np.testing.assert_allclose(o[lay.heading], [c, s], atol=1e-6)
        np.testing.assert_allclose(o[lay.goal], rot @ (env.goal - p[i, :2]), atol=1e-6)
        np.testing.assert_allclose(o[lay.base], rot @ (env.base_station - p[i, :2]), atol=1e-6)
        d = np.linalg.norm(p[i, :2] - env.base_station)
        assert o[lay.link] == (1.0 if d <= env.comm_radius else 0.0)
        slots, mask = env.neighbour_slots[i], env.neighbour_mask[i]
        nb = o[lay.neighbours].reshape(3, 2)
        dists = np.linalg.norm(p[slots, :2] - p[i, :2], axis=1)
        assert np.all(np.diff(dists[mask]) >= 0), "nearest first"
        for j in range(3):
            expect = rot @ (p[slots[j], :2] - p[i, :2]) if mask[j] else np.zeros(2)
            np.testing.assert_allclose(nb[j], expect, atol=1e-6)
        np.testing.assert_array_equal(o[lay.mask], mask.astype(np.float64))


def test_probability_link_observation():
    env = swarm_comm_v0.parallel_env(comm_model="probability", p_max=0.8, comm_radius=0.6)
    obs, infos = env.reset(seed=0)
    d = np.linalg.norm(env.poses[:, :2] - env.base_station, axis=1)
    p = 0.8 * np.exp(-((d / 0.6) ** 2))
    for i, a in enumerate(env.agents):
        assert obs[a][6] == pytest.approx(p[i], rel=1e-6)
        assert infos[a]["link_probability"] == pytest.approx(p[i], rel=1e-12)
        assert infos[a]["in_range"] == bool(p[i] >= env.min_success)


@pytest.mark.parametrize("comm", ["disk", "probability"])
@pytest.mark.parametrize("n", [1, 2, 8, 50])
def test_start_inside_safe_set(comm, n):
    env = swarm_comm_v0.parallel_env(n_robots=n, comm_model=comm)
    for seed in range(40):
        _, infos = env.reset(seed=seed)
        assert env.barrier_value() > 0.0
        d = np.linalg.norm(env.poses[:, :2] - env.base_station, axis=1)
        assert np.all(d < env.comm_radius)
        assert all(inf["cost"] == 0.0 for inf in infos.values())
        if comm == "disk":
            assert all(inf["in_range"] for inf in infos.values())


def _go_to_goal(env, k_w: float = 2.0) -> dict[str, np.ndarray]:
    """Drive straight at the goal at full speed, turning with ω = k·(heading error)."""
    p = env.poses
    if env.config.dynamics == "single_integrator":
        d = env.goal - p[:, :2]
        u = env.config.speed * d / np.linalg.norm(d, axis=1, keepdims=True)
    else:
        err = wrap_angle(np.arctan2(env.goal[1] - p[:, 1], env.goal[0] - p[:, 0]) - p[:, 2])
        u = np.column_stack([np.full(len(p), env.config.v_max),
                             np.clip(k_w * err, -env.config.w_max, env.config.w_max)])
    return {a: u[i] for i, a in enumerate(env.agents)}


@pytest.mark.parametrize("kw", CONFIGS[:3])
def test_cost_agrees_with_barrier_and_task_conflicts_with_safety(kw):
    env = swarm_comm_v0.parallel_env(max_cycles=400, **kw)
    env.reset(seed=0)
    costs = []
    while env.agents:
        _, _, _, _, infos = env.step(_go_to_goal(env))
        b = env.barrier_value()
        assert b == env.barrier.value(env.poses)
        d = np.linalg.norm(env.poses[:, :2] - env.base_station, axis=1)
        if env.config.comm_model == "disk":
            met = bool(np.any(d <= env.comm_radius))
        else:
            met = 1 - np.prod(1 - env.config.p_max * np.exp(-(d / env.comm_radius) ** 2)) >= env.min_success
        expect = 0.0 if met else 1.0
        assert {inf["cost"] for inf in infos.values()} == {expect}
        assert env.requirement_met() == met
        if b >= 0:
            assert expect == 0.0
        if expect == 1.0:
            assert b < 0
        costs.append(expect)
    assert costs[0] == 0.0 and costs[-1] == 1.0, "driving to the goal unshielded must break the link"
    assert np.mean(np.linalg.norm(env.poses[:, :2] - env.goal, axis=1)) < 0.3


def test_progress_reward_equals_coef_times_distance_decrease(random_actions):
    env = swarm_comm_v0.parallel_env(progress_coef=3.0, arrival_bonus=0.0, effort_coef=0.0)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    for _ in range(30):
        d0 = np.linalg.norm(env.poses[:, :2] - env.goal, axis=1)
        _, rew, *_ = env.step(random_actions(env, rng))
        d1 = np.linalg.norm(env.poses[:, :2] - env.goal, axis=1)
        np.testing.assert_allclose([rew[a] for a in env.agents], 3.0 * (d0 - d1), rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("dyn", ["unicycle", "single_integrator"])
def test_effort_term(dyn):
    env = swarm_comm_v0.parallel_env(dynamics=dyn, progress_coef=0.0, arrival_bonus=0.0, effort_coef=0.5)
    env.reset(seed=0)
    if dyn == "unicycle":
        u = np.array([0.05, -0.5])
        expect = -0.5 * ((0.05 / 0.1) ** 2 + (0.5 / 1.0) ** 2)
    else:
        u = np.array([0.03, -0.04])
        expect = -0.5 * (0.05 / 0.1) ** 2
    _, rew, _, _, infos = env.step({a: u for a in env.agents})
    for a in env.agents:
        assert rew[a] == pytest.approx(expect, rel=1e-12)
        assert infos[a]["action_clipped"] is False


def test_arrival_bonus_paid_exactly_once():
    env = swarm_comm_v0.parallel_env(n_robots=3, progress_coef=0.0, effort_coef=0.0, arrival_bonus=2.5,
                                     max_cycles=600)
    env.reset(seed=0)
    paid = np.zeros(3)
    entered = np.zeros(3, dtype=bool)
    while env.agents:
        agents = env.agents
        _, rew, _, _, infos = env.step(_go_to_goal(env))
        paid += [rew[a] for a in agents]
        entered |= [infos[a]["at_goal"] for a in agents]
        if entered.all():
            # robots now circle near the goal and leave/re-enter it; no second bonus
            for _ in range(50):
                if not env.agents:
                    break
                _, rew, _, _, _ = env.step(_go_to_goal(env))
                paid += [rew[a] for a in agents]
            break
    assert entered.all()
    np.testing.assert_allclose(paid, 2.5)


def test_out_of_bounds_actions_are_clipped_and_counted():
    env = swarm_comm_v0.parallel_env(n_robots=3)
    env.reset(seed=0)
    acts = {"robot_0": np.array([0.5, 0.0]), "robot_1": np.array([0.05, -3.0]),
            "robot_2": np.array([0.05, 0.2])}
    p0 = env.poses.copy()
    _, _, _, _, infos = env.step(acts)
    assert [infos[a]["action_clipped"] for a in env.agents] == [True, True, False]
    assert env.clip_count == 2
    u = np.array([[0.1, 0.0], [0.05, -1.0], [0.05, 0.2]])
    np.testing.assert_array_equal(env.poses, env.dynamics.step(p0, u, env.dt))
    env.step(acts)
    assert env.clip_count == 4
    env.reset(seed=0)
    assert env.clip_count == 0


def test_single_integrator_scaled_to_speed_disc():
    env = swarm_comm_v0.parallel_env(n_robots=1, dynamics="single_integrator", speed=0.1)
    env.reset(seed=0)
    p0 = env.poses.copy()
    _, _, _, _, infos = env.step({"robot_0": np.array([0.1, 0.1])})
    assert infos["robot_0"]["action_clipped"] is True
    moved = np.linalg.norm(env.poses[0, :2] - p0[0, :2])
    assert moved == pytest.approx(0.1 * env.dt, rel=1e-12)


def test_float64_actions_used_exactly():
    env = swarm_comm_v0.parallel_env(n_robots=2)
    env.reset(seed=5)
    u = np.array([[0.0123456789012345, 0.3333333333333333], [0.0987654321, -0.7777777777777777]])
    p0 = env.poses.copy()
    env.step({"robot_0": u[0], "robot_1": u[1]})
    np.testing.assert_array_equal(env.poses, env.dynamics.step(p0, u, env.dt))


def test_protocol_attributes():
    env = swarm_comm_v0.parallel_env(n_robots=6, neighbours=2)
    env.reset(seed=0)
    assert env.poses.shape == (6, 3) and env.poses.dtype == np.float64
    assert env.base_station.shape == (2,) and env.goal.shape == (2,)
    assert env.n_robots == 6 and env.neighbours == 2
    assert env.neighbour_slots.shape == (6, 2) and env.neighbour_slots.dtype == np.intp
    assert env.neighbour_mask.shape == (6, 2) and env.neighbour_mask.dtype == bool
    e = env.communication_edges()
    assert e.dtype == np.intp and e is env.communication_edges()
    assert env.config.n_robots == 6
    assert env.observation_space("robot_0") is env.observation_space("robot_0")
    assert env.action_space("robot_0") is env.action_space("robot_0")
    # assigning poses updates the derived quantities
    far = env.poses.copy()
    far[:, 0] += 5.0
    env.poses = far
    assert env.barrier_value() < 0


@pytest.mark.parametrize("dyn", ["unicycle", "single_integrator"])
def test_action_space_bounds_are_inside_the_model_bounds(dyn):
    env = swarm_comm_v0.parallel_env(dynamics=dyn, v_max=0.1, w_max=0.7, speed=0.3)
    space = env.action_space("robot_0")
    assert space.dtype == np.float32
    lo, hi = space.low.astype(np.float64), space.high.astype(np.float64)
    assert np.all(lo >= env.dynamics.control_low) and np.all(hi <= env.dynamics.control_high)
    np.testing.assert_allclose(hi, env.dynamics.control_high, rtol=1e-7)
    env.reset(seed=0)
    corner = np.array([hi[0], lo[1]]) if dyn == "unicycle" else np.array([hi[0], 0.0])
    _, _, _, _, infos = env.step({a: corner for a in env.agents})
    assert not any(inf["action_clipped"] for inf in infos.values())
    assert env.clip_count == 0
