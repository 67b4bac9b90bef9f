"""Safety of the shielded swarm, judged centrally from the poses; the estimates seen from outside."""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from agents import AdversarialPolicy, GoToGoal, RandomPolicy
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0

HORIZON_S = 15.0  # long enough for the adversary to leave the disc many times over


def requirement_met(env) -> bool:
    """The swarm requirement computed from the poses alone (not from the env's cost or barrier)."""
    base = env.unwrapped
    d = np.linalg.norm(base.poses[:, :2] - base.base_station, axis=1)
    if base.config.comm_model == "disk":
        return bool(np.any(d <= base.comm_radius))
    p = base.config.p_max * np.exp(-(d / base.comm_radius) ** 2)
    return bool(1.0 - np.prod(1.0 - p) >= base.min_success)


def run(policy_cls, mode, n, dt, comm_model, seed):
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=n, dt=dt, comm_model=comm_model,
                                                max_cycles=math.ceil(HORIZON_S / dt)), mode=mode)
    policy = policy_cls(env)
    policy.reset(seed)
    obs, _ = env.reset(seed=seed)
    broken = 0
    while env.agents:
        obs, _, _, _, _infos = env.step(policy.act(obs))
        broken += not requirement_met(env)
    return broken, env.last_episode, env


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
@pytest.mark.parametrize("dt", [0.02, 0.1, 0.3])
@pytest.mark.parametrize("n", [3, 8, 30])
@pytest.mark.parametrize("policy_cls", [AdversarialPolicy, RandomPolicy], ids=["adversarial", "random"])
def test_sampled_mode_never_breaks_the_requirement(policy_cls, n, dt, comm_model):
    for seed in range(5):
        broken, summary, _ = run(policy_cls, "sampled", n, dt, comm_model, seed)
        assert broken == 0, f"seed {seed}"
        assert summary["violation_steps"] == 0 and summary["fallbacks"] == 0


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
@pytest.mark.parametrize("dt", [0.02, 0.1, 0.3])
@pytest.mark.parametrize("n", [3, 8, 30])
def test_mode_off_breaks_it_on_the_same_cases(n, dt, comm_model):
    """The test has teeth: the adversary without the shield breaks the requirement."""
    broken, summary, _ = run(AdversarialPolicy, "off", n, dt, comm_model, seed=0)
    assert broken > 0 and summary["violation_steps"] == broken


def test_continuous_mode_at_the_paper_settings_reproduces_fig4():
    """n = 8, γ = k_L = 5, dt = 0.02: one robot stays in range, the others reach the destination."""
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, dt=0.02, max_cycles=1500), mode="continuous",
                     gamma=5.0, k_L=5.0)
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=0)
    broken = 0
    while env.agents:
        obs, *_ = env.step(pol.act(obs))
        broken += not requirement_met(env)
    base = env.unwrapped
    at_goal = np.linalg.norm(base.poses[:, :2] - base.goal, axis=1) <= base.config.goal_radius
    in_range = np.linalg.norm(base.poses[:, :2] - base.base_station, axis=1) <= base.comm_radius
    assert broken == 0
    assert in_range.sum() == 1 and at_goal.sum() == 7


def test_continuous_mode_breaks_at_coarse_dt_where_sampled_does_not():
    """n·γ·dt = 2: once-per-step eq. (16) lets the swarm out (docs/design.md §3); the sampled mode does
    not."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")   # the guarantee warnings are the point here
        broken_c, _, _ = run(AdversarialPolicy, "continuous", 8, 0.05, "probability", 0)
    broken_s, _, _ = run(AdversarialPolicy, "sampled", 8, 0.05, "probability", 0)
    assert broken_c > 0 and broken_s == 0


def test_or_estimates_average_to_the_true_barrier():
    """Sum conservation seen from outside: mean_i Φ(n y_i) = B(x) for the OR constraint (Φ linear)."""
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, comm_model="disk"))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=1)
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        est = np.array([i["shield_barrier_estimate"] for i in infos.values()])
        b = infos["robot_0"]["shield_barrier_true"]
        assert est.mean() == pytest.approx(b, abs=1e-12)


def test_probability_min_estimate_is_below_the_true_barrier():
    """Theorem 2 seen from outside: min_i Φ(n y_i) ≤ B(x) at every step."""
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, comm_model="probability"), k_L=20.0)
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=2)
    while env.agents:
        obs, _, _, _, infos = env.step(pol.act(obs))
        est = np.array([i["shield_barrier_estimate"] for i in infos.values()])
        assert est.min() <= infos["robot_0"]["shield_barrier_true"] + 1e-12
