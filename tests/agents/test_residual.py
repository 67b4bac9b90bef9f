"""The residual policy: PPO starts exactly at the GoToGoal heuristic, learns a correction, saves and loads
as any PPO model, and stays inside the shield's guarantee. Also the training options made for it: the
critic's warm-up and the linear learning-rate schedule."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from stable_baselines3 import PPO

from agents import GoToGoal, SB3Policy, SwarmVecEnv
from agents.residual import ResidualPolicy
from agents.training import TrainConfig, train
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def shielded(comm_model: str = "disk"):
    return CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, comm_model=comm_model), mode="sampled")


def observations(env, seeds=range(3), steps: int = 60) -> np.ndarray:
    """Observation rows along GoToGoal episodes (far from, turning towards and at the goal)."""
    goto, rows = GoToGoal(env), []
    for s in seeds:
        obs, _ = env.reset(seed=s)
        for _ in range(steps):
            rows.append(np.stack(list(obs.values())))
            obs, *_ = env.step(goto.act(obs))
    return np.concatenate(rows).astype(np.float32)


@pytest.mark.parametrize("gate_radius", [0.0, 0.15])
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_the_untrained_policy_is_the_heuristic(comm_model, gate_radius):
    env = shielded(comm_model)
    venv = SwarmVecEnv(n_envs=1, shield="sampled", seed=0, n_robots=8, comm_model=comm_model)
    model = PPO(ResidualPolicy, venv, seed=0, device="cpu", policy_kwargs={"gate_radius": gate_radius})
    obs = observations(env)
    policy = SB3Policy(model, env=env)
    expected = GoToGoal(env).act_array(obs.astype(np.float64))
    # rows where the turn rate saturates (|ω| = 1) and the speed is at v_max (float32's 0.1) are compared
    assert np.abs(expected[:, 1]).max() == 1.0 and np.isclose(expected[:, 0], 0.1).mean() > 0.5
    np.testing.assert_allclose(policy.act_array(obs), expected, atol=1e-6)


def test_gains_are_kept_and_a_saved_model_loads_to_the_same_actions(tmp_path):
    env = shielded()
    venv = SwarmVecEnv(n_envs=1, shield="sampled", seed=0, n_robots=8)
    model = PPO(ResidualPolicy, venv, seed=0, device="cpu", policy_kwargs={"k_u": 0.5, "k_w": 1.0})
    obs = observations(env, seeds=[4], steps=30)
    np.testing.assert_allclose(SB3Policy(model).act_array(obs),
                               GoToGoal(env, k_u=0.5, k_w=1.0).act_array(obs.astype(np.float64)), atol=1e-6)
    with np.errstate(all="ignore"):
        model.policy.action_net.weight.data.normal_()        # a policy that is no longer the heuristic
    before = SB3Policy(model).act_array(obs)
    model.save(tmp_path / "residual.zip")
    loaded = SB3Policy.load(tmp_path / "residual.zip", env=env)
    assert isinstance(loaded.model.policy, ResidualPolicy)
    assert (loaded.model.policy.k_u, loaded.model.policy.k_w) == (0.5, 1.0)
    np.testing.assert_array_equal(loaded.act_array(obs), before)


def test_training_moves_it_off_the_heuristic_and_the_shielded_episodes_stay_safe(tmp_path):
    config = TrainConfig(timesteps=8 * 2 * 8 * 32, n_envs=2, n_steps=32, policy="residual", log_std_init=-1.5,
                         seed=3)
    model, history = train(config, progress_bar=False)
    assert history and all(row["cost_rate"] == 0.0 for row in history)
    env = shielded()
    obs = observations(env, seeds=[7], steps=40)
    moved = np.abs(SB3Policy(model).act_array(obs) - GoToGoal(env).act_array(obs.astype(np.float64)))
    assert moved.max() > 1e-4                              # the learner did change the heuristic
    policy = SB3Policy(model, env=env)
    obs, _ = env.reset(seed=11)
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
        assert env.unwrapped.requirement_met()


@pytest.mark.parametrize("policy", ["residual", "mlp"])
def test_during_the_critic_warmup_only_the_critic_learns(policy):
    from stable_baselines3.common.callbacks import BaseCallback

    rollout = 2 * 8 * 16                                      # n_envs · n_robots · n_steps
    snapshots = []

    class Snapshot(BaseCallback):                              # the parameters before each rollout
        def _on_rollout_start(self) -> None:
            p = self.model.policy
            snapshots.append({"actor": [t.detach().clone() for t in (*p.mlp_extractor.policy_net.parameters(),
                                                                      *p.action_net.parameters(), p.log_std)],
                              "critic": [t.detach().clone() for t in (*p.mlp_extractor.value_net.parameters(),
                                                                       *p.value_net.parameters())]})

        def _on_step(self) -> bool:
            return True

    config = TrainConfig(timesteps=3 * rollout, n_envs=2, n_steps=16, policy=policy, seed=1,
                         critic_warmup=rollout + 1)            # the first update is a warm-up, the second not
    model, _ = train(config, progress_bar=False, callbacks=(Snapshot(),))
    p = model.policy
    final = {"actor": [*p.mlp_extractor.policy_net.parameters(), *p.action_net.parameters(), p.log_std]}

    def same(a, b):
        return all(bool((x == y).all()) for x, y in zip(a, b, strict=True))

    first, second, third = snapshots
    assert same(first["actor"], second["actor"])               # warm-up: the actor did not move
    assert not same(first["critic"], second["critic"])         # the critic did
    assert not same(second["actor"], third["actor"])           # after it, both learn
    assert not same(third["actor"], final["actor"]) and all(t.requires_grad for t in final["actor"])


def test_the_linear_schedule_takes_the_learning_rate_down_to_zero_over_the_run():
    from stable_baselines3.common.callbacks import BaseCallback

    rollout = 2 * 8 * 16
    rates = []

    class Rate(BaseCallback):                                  # the rate the update before this rollout used
        def _on_rollout_start(self) -> None:
            rates.append(self.model.policy.optimizer.param_groups[0]["lr"])

        def _on_step(self) -> bool:
            return True

    config = TrainConfig(timesteps=4 * rollout, n_envs=2, n_steps=16, policy="residual", seed=1,
                         learning_rate=1e-3, lr_schedule="linear")
    train(config, progress_bar=False, callbacks=(Rate(),))
    # SB3 sets the rate before each update from the fraction of the run still to come (1 − t/T)
    assert rates[1:] == pytest.approx([7.5e-4, 5e-4, 2.5e-4])
    rates.clear()
    train(dataclasses.replace(config, lr_schedule="constant"), progress_bar=False, callbacks=(Rate(),))
    assert rates[1:] == pytest.approx([1e-3] * 3)
    with pytest.raises(ValueError, match=r"lr_schedule must be one of .*'constant', 'linear'.*got 'cosine'"):
        TrainConfig(lr_schedule="cosine")


def test_a_critic_warmup_as_long_as_the_run_is_refused_by_name():
    with pytest.raises(ValueError, match=r"critic_warmup.*critic_warmup=100"):
        TrainConfig(timesteps=100, critic_warmup=100)


def test_with_the_goal_gate_a_trained_correction_fades_to_nothing_at_the_goal_centre(tmp_path):
    env = shielded()
    obs = observations(env, seeds=[5], steps=40)
    at_goal = obs.copy()
    at_goal[:, 2:4] = 0.0                                     # the goal at the robot's own position
    near = obs.copy()
    near[:, 2:4] *= 0.05 / np.linalg.norm(obs[:, 2:4], axis=1, keepdims=True)   # 5 cm from it
    moved = {}
    for gate in (0.0, 0.15):
        config = TrainConfig(timesteps=4 * 2 * 8 * 32, n_envs=2, n_steps=32, policy="residual",
                             log_std_init=-1.5, seed=3, residual_gate=gate)
        model, _ = train(config, progress_bar=False)
        policy = SB3Policy(model)

        def correction(o, policy=policy):
            return np.abs(policy.act_array(o) - GoToGoal(env).act_array(o.astype(np.float64))).max()

        assert correction(obs) > 1e-4                         # both learned a correction
        moved[gate] = (np.abs(policy.act_array(at_goal)).max(), correction(near))
        if gate:
            model.save(tmp_path / "gated.zip")
            loaded = SB3Policy.load(tmp_path / "gated.zip", env=env)
            assert loaded.model.policy.gate_radius == 0.15
            np.testing.assert_array_equal(loaded.act_array(obs), policy.act_array(obs))
    assert moved[0.15][0] == 0.0                              # at the centre the robot stops, exactly
    assert moved[0.0][0] > 1e-4                               # without the gate the correction stays there
    assert moved[0.15][1] < moved[0.0][1]                     # near it, a smaller one
    agent = env.possible_agents[0]
    with pytest.raises(ValueError, match=r"gate_radius must be a finite number >= 0, got -0.1"):
        ResidualPolicy(env.observation_space(agent), env.action_space(agent), lambda _: 1e-3,
                       gate_radius=-0.1)
    with pytest.raises(ValueError, match=r"residual_gate=0.1 applies to the residual policies "
                                         r"\('residual', 'residual-relay'\) only, got policy='mlp'"):
        TrainConfig(residual_gate=0.1)


def test_an_unknown_policy_kind_is_refused_by_name():
    with pytest.raises(ValueError, match=r"policy must be one of .*'mlp', 'residual'.*got 'resnet'"):
        TrainConfig(policy="resnet")


@pytest.mark.slow
def test_the_residual_recipe_with_the_team_reward_shares_the_base_better_than_the_heuristic(tmp_path):
    """The README's recipe (2M steps, ~1.5 min): on the 20 evaluation episodes it leaves at most one robot
    held back with the base more often than GoToGoal does (success ≥ GoToGoal's), with no violation."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "scripts"))
    from _common import make_env, run_episode

    config = TrainConfig(policy="residual", local_ratio=0.0, learning_rate=3e-4, gamma=0.995,
                         log_std_init=-2.0)
    model, _ = train(config, progress_bar=False)
    env = make_env("sampled")
    learned = [run_episode(env, SB3Policy(model, env=env), s) for s in range(1000, 1020)]
    heuristic = [run_episode(env, GoToGoal(env), s) for s in range(1000, 1020)]
    assert sum(ep.violation_steps for ep in learned) == 0
    assert np.mean([ep.success_rate for ep in learned]) >= np.mean([ep.success_rate for ep in heuristic])
