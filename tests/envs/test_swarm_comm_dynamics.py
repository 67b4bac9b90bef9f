"""The env integrates with ``dynamics.step``: the unicycle's exact arc against a tight ODE solution."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from ccbf_marl.dynamics import wrap_angle
from envs import swarm_comm_v0


def _unicycle_ode(x0: np.ndarray, v: float, w: float, dt: float) -> np.ndarray:
    sol = solve_ivp(lambda _t, x: [v * np.cos(x[2]), v * np.sin(x[2]), w], (0.0, dt), x0,
                    method="DOP853", rtol=1e-12, atol=1e-14)
    return sol.y[:, -1]


@pytest.mark.parametrize("v", [0.0, 0.04, 0.1])
@pytest.mark.parametrize("w", [0.0, 1e-9, 0.3, -1.0, 1.0])
@pytest.mark.parametrize("dt", [0.05, 0.5])
def test_env_step_matches_closed_form_arc(v, w, dt):
    env = swarm_comm_v0.parallel_env(n_robots=4, dt=dt)
    env.reset(seed=int(1000 * dt))
    p0 = env.poses.copy()
    env.step({a: np.array([v, w]) for a in env.agents})
    for i in range(4):
        ref = _unicycle_ode(p0[i], v, w, dt)
        np.testing.assert_allclose(env.poses[i, :2], ref[:2], rtol=0, atol=1e-11)
        assert abs(wrap_angle(env.poses[i, 2] - ref[2])) < 1e-11


def test_env_uses_dynamics_step_over_many_steps():
    env = swarm_comm_v0.parallel_env(n_robots=5, max_cycles=100)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    while env.agents:
        u = np.column_stack([rng.uniform(0, 0.1, 5), rng.uniform(-1, 1, 5)])
        p0 = env.poses.copy()
        env.step({a: u[i] for i, a in enumerate(env.agents)})
        np.testing.assert_array_equal(env.poses, env.dynamics.step(p0, u, env.dt))


def test_single_integrator_step():
    env = swarm_comm_v0.parallel_env(n_robots=3, dynamics="single_integrator", speed=0.2)
    env.reset(seed=0)
    p0 = env.poses.copy()
    u = np.array([[0.1, -0.1], [0.0, 0.0], [-0.05, 0.02]])
    env.step({a: u[i] for i, a in enumerate(env.agents)})
    np.testing.assert_allclose(env.poses[:, :2], p0[:, :2] + env.dt * u, rtol=0, atol=1e-15)
    assert env.poses[1, 2] == p0[1, 2]
