"""``SwarmVecEnv`` against SB3's VecEnv contract, and against the dict env it batches."""

from __future__ import annotations

import numpy as np
import pytest
from stable_baselines3.common.vec_env import VecCheckNan, VecMonitor

from agents import GoToGoal, SwarmVecEnv
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0

E, N, T = 3, 4, 30   # copies, robots, steps per episode


def make(shield="sampled", seed=0, **kw):
    return SwarmVecEnv(n_envs=E, n_robots=N, max_cycles=T, shield=shield, seed=seed, **kw)


def random_actions(venv, rng):
    box = venv.action_space
    return rng.uniform(box.low, box.high, size=(venv.num_envs, 2)).astype(np.float32)


def test_spaces_are_the_shielded_dict_env_spaces():
    venv = make()
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=N, max_cycles=T))
    assert venv.num_envs == E * N
    assert venv.observation_space == env.observation_space("robot_0")
    assert venv.action_space == env.action_space("robot_0")


def test_reset_shape_and_infos():
    venv = make()
    obs = venv.reset()
    assert obs.shape == (E * N, *venv.observation_space.shape) and obs.dtype == np.float32
    assert all(venv.observation_space.contains(o) for o in obs)
    assert len(venv.reset_infos) == E * N


@pytest.mark.parametrize("shield", ["sampled", "off"])
def test_truncation_step_follows_the_contract(shield):
    venv = VecCheckNan(VecMonitor(make(shield)), raise_exception=True)
    rng = np.random.default_rng(0)
    obs = venv.reset()
    for t in range(1, T + 1):
        obs, rew, dones, infos = venv.step(random_actions(venv, rng))
        assert rew.shape == dones.shape == (E * N,)
        assert all("cost" in info for info in infos)
        if t < T:
            assert not dones.any()
            assert not any("terminal_observation" in i or "TimeLimit.truncated" in i for i in infos)
    # the robots of one copy finish together, on the truncation step
    assert dones.reshape(E, N).all()
    for info in infos:
        assert info["TimeLimit.truncated"] is True
        term = info["terminal_observation"]
        assert term.shape == venv.observation_space.shape and np.isfinite(term).all()
        assert info["episode"]["l"] == T       # VecMonitor's episode record
    # obs already holds the next episode's first observation, not the terminal one
    terminal = np.stack([i["terminal_observation"] for i in infos])
    assert not np.allclose(obs, terminal)


def test_obs_after_done_is_the_next_episodes_first_obs():
    venv = make("sampled", seed=3)
    rng = np.random.default_rng(1)
    venv.reset()
    for _ in range(T):
        obs, _, dones, _ = venv.step(random_actions(venv, rng))
    assert dones.all()
    # replay: same seed, first reset, then the world's second draw of starts (what the auto-reset does)
    ref = make("sampled", seed=3)
    ref.reset()
    ref.world.reset_envs(np.ones(E, dtype=bool))
    first = ref.set_poses(ref.world.poses)
    np.testing.assert_array_equal(obs, first)
    assert (venv.world.t == 0).all()
    # and the new episode starts in the start disc about the base station
    base_rel = obs[:, 4:6]
    assert np.linalg.norm(base_rel, axis=1).max() <= venv.world.config.start_radius + 1e-6


def run(venv, steps, seed):
    rng = np.random.default_rng(seed)
    out = [venv.reset()]
    for _ in range(steps):
        obs, rew, dones, _ = venv.step(random_actions(venv, rng))
        out += [obs, rew, dones]
    return out


def test_determinism_with_a_seed_across_episodes():
    a, b = run(make(seed=7), 2 * T + 5, 0), run(make(seed=7), 2 * T + 5, 0)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)
    c = run(make(seed=8), 2 * T + 5, 0)
    assert not np.array_equal(a[0], c[0])


def test_vecenv_seed_method_sets_the_next_reset():
    v1, v2 = make(seed=None), make(seed=None)
    v1.seed(11)
    v2.seed(11)
    np.testing.assert_array_equal(v1.reset(), v2.reset())


@pytest.mark.parametrize("shield", ["sampled", "off"])
def test_rewards_obs_and_shield_match_the_dict_env_from_the_same_start(shield):
    """Copy e of the batch and a ``CCBFShield(parallel_env)`` placed at the same poses step identically
    (the obs layouts, the rewards, the costs and the shield's decisions)."""
    venv = SwarmVecEnv(n_envs=2, n_robots=8, shield=shield, seed=0, max_cycles=400)
    envs = [CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, max_cycles=400), mode=shield) for _ in range(2)]
    poses = []
    for e, env in enumerate(envs):
        env.reset(seed=100 + e)
        poses.append(env.unwrapped.poses)
    obs_v = venv.set_poses(np.concatenate(poses))
    obs_d = []
    for env in envs:
        base = env.unwrapped
        env.core.reset(base.poses)             # what CCBFShield.reset does: y = φ(x)
        obs_d.append(env._observe(base._observations()))
    np.testing.assert_allclose(obs_v, _stack(obs_d), atol=1e-6)
    policy = GoToGoal(envs[0])
    interventions = 0
    for _ in range(150):
        u = policy.act_array(obs_v.astype(np.float64)).astype(np.float32)
        obs_v, rew_v, _, infos_v = venv.step(u)
        out = [env.step({a: u[e * 8 + i] for i, a in enumerate(env.possible_agents)})
               for e, env in enumerate(envs)]
        np.testing.assert_allclose(obs_v, _stack([o[0] for o in out]), atol=1e-6)
        rew_d = np.concatenate([[o[1][a] for a in envs[0].possible_agents] for o in out])
        np.testing.assert_allclose(rew_v, rew_d, rtol=1e-5, atol=1e-6)
        cost_d = np.concatenate([[o[4][a]["cost"] for a in envs[0].possible_agents] for o in out])
        np.testing.assert_array_equal([i["cost"] for i in infos_v], cost_d)
        interv_d = np.concatenate([[o[4][a]["shield_intervened"] for a in envs[0].possible_agents]
                                   for o in out])
        np.testing.assert_array_equal(venv.last.intervened, interv_d)
        interventions += int(interv_d.sum())
    assert (interventions > 0) == (shield == "sampled")   # the comparison covers the filter's decisions


def _stack(dicts):
    return np.concatenate([np.stack(list(d.values())) for d in dicts])


def test_intervention_penalty_lowers_the_reward_by_lambda_delta():
    a, b = make(seed=2), make(seed=2, intervention_penalty=0.5)
    a.reset(), b.reset()
    u = np.tile(np.array([0.1, 0.0], np.float32), (E * N, 1))   # full speed ahead: the shield acts
    for _ in range(T - 1):
        _, ra, _, _ = a.step(u)
        _, rb, _, _ = b.step(u)
        delta = a.last.delta
        np.testing.assert_allclose(rb, ra - 0.5 * delta, rtol=1e-6, atol=1e-7)


def test_shield_totals_add_up_what_the_filter_did():
    venv = SwarmVecEnv(n_envs=E, n_robots=N, start_radius=0.45, seed=3)   # start near the disc's edge
    venv.reset()
    u = np.tile(np.array([0.1, 0.0], np.float32), (E * N, 1))
    interventions, delta = 0, 0.0
    for _ in range(300):
        venv.step(u)
        interventions += int(venv.last.intervened.sum())
        delta += float(venv.last.delta.sum())
    t = venv.shield_totals
    assert t["slot_steps"] == 300 * E * N and t["intervened"] == interventions > 0
    assert t["delta_u"] == pytest.approx(delta) and t["fallback"] == 0


def test_bad_penalty_is_refused():
    with pytest.raises(ValueError, match="intervention_penalty"):
        make(intervention_penalty=-1.0)


def test_store_filtered_action_puts_the_executed_action_in_the_buffer():
    """With store='filtered' the rollout buffer holds the action the env received, where it changed."""
    import torch
    from stable_baselines3 import PPO

    from agents.training import StoreFilteredAction

    venv = SwarmVecEnv(n_envs=8, n_robots=1, start_radius=0.45, seed=0)  # a lone robot near the edge
    model = PPO("MlpPolicy", venv, n_steps=64, batch_size=64, n_epochs=1, seed=0, device="cpu")
    seen = []

    class Spy(StoreFilteredAction):
        def _on_step(self):
            ok = super()._on_step()
            with torch.no_grad():   # the stored log-prob is the stored action's under this policy
                _, lp, _ = self.model.policy.evaluate_actions(
                    self.locals["obs_tensor"], torch.as_tensor(self.locals["actions"]))
            seen.append((venv.last.intervened.copy(), venv.last.u.copy(), self.locals["actions"].copy(),
                         lp.numpy(), self.locals["log_probs"].numpy().copy()))
            return ok

    model.learn(total_timesteps=64 * 8 * 3, callback=Spy())
    changed = np.concatenate([c for c, *_ in seen])
    assert changed.any()
    for c, u, a, lp, stored in seen:
        np.testing.assert_allclose(a[c], u[c], rtol=1e-6)
        np.testing.assert_allclose(stored, lp, rtol=1e-5, atol=1e-5)
