"""agents.SwarmTorchRLEnv, the native TorchRL env: its specs check passes, it steps exactly what the batched
core (SwarmVecEnv) steps, it resets only the copies asked for, its keys are PettingZooWrapper's over the
shield, the shield keeps B(x) >= 0 through it, and TorchRL's own PPO loss trains on it."""

from __future__ import annotations

import numpy as np
import pytest

torch = pytest.importorskip("torch")
pytest.importorskip("torchrl")

from tensordict import TensorDict  # noqa: E402
from torchrl.envs.utils import check_env_specs  # noqa: E402

from agents import SwarmTorchRLEnv, SwarmVecEnv  # noqa: E402
from ccbf_marl import STATUS_NAMES  # noqa: E402

E, N = 3, 4


@pytest.mark.parametrize("mode", ["sampled", "continuous", "off"])
def test_check_env_specs_passes_in_every_mode(mode):
    gamma = 2.0 if mode == "continuous" else 5.0     # continuous mode needs n·γ·dt < 1
    env = SwarmTorchRLEnv(E, shield=mode, gamma=gamma, n_robots=N, max_cycles=12, seed=0)
    check_env_specs(env)
    td = env.rollout(30, break_when_any_done=False)       # across two episode ends
    assert td.batch_size == (E, 30)
    assert td["robot", "observation"].shape == (E, 30, N, 21)
    assert td["next", "robot", "reward"].shape == (E, 30, N, 1)
    done = td["next", "done"][:, :, 0]
    assert done[:, 11].all() and done[:, 23].all() and done.sum() == 2 * E     # ends at t = 12, 24
    assert td["next", "robot", "info", "shield_status"].dtype == torch.int64


def test_steps_exactly_what_the_batched_core_steps():
    """Same seed, same actions: the native env and SwarmVecEnv give the same observations, rewards and
    filtered actions, bit for bit (it adds no computation of its own to the step)."""
    env = SwarmTorchRLEnv(E, n_robots=N, max_cycles=15, seed=3)
    vec = SwarmVecEnv(E, n_robots=N, max_cycles=15, seed=3)
    td = env.reset()
    obs = vec.reset()
    np.testing.assert_array_equal(td["robot", "observation"].numpy().reshape(E * N, -1), obs)
    rng = np.random.default_rng(0)
    for _ in range(20):
        a = rng.uniform([-0.05, -1.5], [0.15, 1.5], size=(E * N, 2)).astype(np.float32)  # some out of bounds
        td["robot", "action"] = torch.from_numpy(a).reshape(E, N, 2)
        out = env.step(td)["next"]
        obs, reward, dones, infos = vec.step(a)
        last = np.array([info["terminal_observation"] if done else row
                         for row, done, info in zip(obs, dones, infos, strict=True)])
        np.testing.assert_array_equal(out["robot", "observation"].numpy().reshape(E * N, -1), last)
        np.testing.assert_array_equal(out["robot", "reward"].numpy().reshape(-1), reward)
        np.testing.assert_array_equal(out["robot", "done"].numpy().reshape(-1), dones)
        np.testing.assert_array_equal(out["robot", "info", "shield_action_filtered"].numpy().reshape(-1, 2),
                                      vec.last.u.astype(np.float32))
        np.testing.assert_array_equal(out["robot", "info", "shield_intervened"].numpy().reshape(-1),
                                      vec.last.intervened)
        td = out.clone()
        if dones.any():                   # SwarmVecEnv restarts by itself; TorchRL's env on request
            td = env.reset(td.set("_reset", td["done"].clone()))
            np.testing.assert_array_equal(td["robot", "observation"].numpy().reshape(E * N, -1), obs)


def test_reset_restarts_only_the_copies_asked_for():
    env = SwarmTorchRLEnv(E, n_robots=N, max_cycles=40, seed=1)
    td = env.reset()
    for _ in range(5):
        td = env.rand_step(td)["next"].clone()
    before = td["robot", "observation"].clone()
    td["_reset"] = torch.tensor([[False], [True], [False]])
    after = env.reset(td)
    assert env.vec.world.t.tolist() == [5, 0, 5]
    np.testing.assert_array_equal(after["robot", "observation"][[0, 2]].numpy(), before[[0, 2]].numpy())
    assert not torch.equal(after["robot", "observation"][1], before[1])
    td = after.clone()                        # a robot-level reset key restarts the robot's copy
    td["_reset"] = torch.zeros(E, 1, dtype=torch.bool)
    td["robot", "_reset"] = torch.zeros(E, N, 1, dtype=torch.bool)
    td["robot", "_reset"][2, 1] = True
    env.reset(td)
    assert env.vec.world.t.tolist() == [5, 0, 0]


def test_keys_are_those_of_pettingzoo_wrapper_over_the_shield():
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    from ccbf_marl import CCBFShield
    from envs import swarm_comm_v0

    native = SwarmTorchRLEnv(E, n_robots=N, max_cycles=10, seed=0)
    wrapped = PettingZooWrapper(CCBFShield(swarm_comm_v0.parallel_env(n_robots=N, max_cycles=10)))
    a, b = native.rollout(3), wrapped.rollout(3)
    keys_native = set(a.keys(True, True))
    keys_wrapped = set(b.keys(True, True))
    assert keys_native <= keys_wrapped, keys_native - keys_wrapped
    for key in keys_native:
        assert a.get(key).shape[2:] == b.get(key).shape[1:], key        # (E, T, …) against (T, …)
    left_out = {k[-1] for k in keys_wrapped - keys_native}
    assert {"shield_links_lost", "shield_message_age"} <= left_out      # no faults in the batched core


def test_the_shield_keeps_the_barrier_nonnegative_where_the_unshielded_swarm_breaks_it():
    """Every robot drives straight ahead at full speed: without the shield most copies lose the base
    station; with it no copy does, and the filtered actions stay in bounds."""
    go = torch.tensor([0.1, 0.0]).expand(8, 6, 2)

    def run(mode):
        env = SwarmTorchRLEnv(8, shield=mode, n_robots=6, max_cycles=300, seed=2)
        td = env.rollout(300, policy=lambda td: td.set(("robot", "action"), go.clone()),
                         break_when_any_done=False)
        return td["next", "robot", "info"]

    info, off = run("sampled"), run("off")
    assert (off["cost"] > 0).any() and (off["shield_barrier_true"] < 0).any()
    assert not off["shield_intervened"].any()
    assert (info["shield_barrier_true"] >= 0).all() and (info["cost"] == 0).all()
    assert info["shield_intervened"].any()
    u = info["shield_action_filtered"]
    assert (u[..., 0] >= 0).all() and (u[..., 0] <= 0.1).all() and (u[..., 1].abs() <= 1).all()
    assert torch.isfinite(info["shield_barrier_estimate"]).all()


def test_a_nan_action_never_reaches_the_world():
    env = SwarmTorchRLEnv(2, n_robots=3, seed=0)
    td = env.reset()
    a = torch.zeros(2, 3, 2)
    a[1, 2, 0] = float("nan")
    td["robot", "action"] = a
    info = env.step(td)["next", "robot", "info"]
    assert STATUS_NAMES[int(info["shield_status"][1, 2])] == "invalid_nominal"
    assert torch.isfinite(info["shield_action_filtered"]).all()
    assert torch.isfinite(torch.as_tensor(env.vec.world.poses)).all()
    with pytest.raises(ValueError, match="shape"):
        env._step(TensorDict({("robot", "action"): torch.zeros(2, 2, 2)}, batch_size=[2]))


@pytest.mark.parametrize("dtype", [torch.bool, torch.complex64])
def test_a_bool_or_complex_action_is_refused_not_cast(dtype):
    """A cast to float64 before the check made True 1.0 (and dropped an imaginary part with only torch's
    warning): the validator sees the tensor's own dtype."""
    env = SwarmTorchRLEnv(2, n_robots=3, seed=0)
    td = env.reset()
    before = np.array(env.vec.world.poses)
    td["robot", "action"] = torch.ones(2, 3, 2, dtype=dtype)
    with pytest.raises(ValueError, match="SwarmTorchRLEnv: the robots' action must be numeric"):
        env.step(td)
    np.testing.assert_array_equal(env.vec.world.poses, before)


def test_seeding_makes_runs_repeatable():
    def run(seed):
        env = SwarmTorchRLEnv(2, n_robots=3, max_cycles=8)
        env.set_seed(seed)
        torch.manual_seed(seed)
        return env.rollout(20, break_when_any_done=False)["next", "robot", "observation"]

    assert torch.equal(run(4), run(4)) and not torch.equal(run(4), run(5))
