"""IPPO with TorchRL's own PPO loss on the native batched env: ``python examples/torchrl_ippo.py``.

Actor and critic are ``MultiAgentMLP``s shared by all robots, on local observations (IPPO; a
``centralised=True`` critic gives MAPPO); GAE and ``ClipPPOLoss`` as in TorchRL's multi-agent PPO tutorial.
"""
import argparse

import torch
import torchrl.collectors as collectors
from tensordict.nn import NormalParamExtractor, TensorDictModule
from torch import nn
from torchrl.modules import MultiAgentMLP, ProbabilisticActor, TanhNormal
from torchrl.objectives import ClipPPOLoss, ValueEstimators

from agents import SwarmTorchRLEnv

Collector = getattr(collectors, "Collector", None) or collectors.SyncDataCollector  # (renamed in 0.12)
R, A = "robot", ("robot", "action")      # the env's group (every robot's key is under it), its actions


def main(n_envs=32, batches=10, seed=0, n_robots=8, max_cycles=100, epochs=8) -> list[dict]:
    torch.manual_seed(seed)
    torch.set_num_threads(1)             # small MLPs: one thread is faster than several (README)
    env = SwarmTorchRLEnv(n_envs, shield="sampled", n_robots=n_robots, max_cycles=max_cycles, seed=seed)
    obs, spec, loc_scale = (R, "observation"), env.full_action_spec_unbatched, [(R, "loc"), (R, "scale")]
    def mlp(out):
        return MultiAgentMLP(env.observation_spec[obs].shape[-1], out, n_robots, centralised=False,
                             share_params=True, depth=2, num_cells=64, activation_class=nn.Tanh)
    actor = ProbabilisticActor(
        TensorDictModule(nn.Sequential(mlp(4), NormalParamExtractor()), in_keys=[obs], out_keys=loc_scale),
        spec=spec, in_keys=loc_scale, out_keys=[A], distribution_class=TanhNormal, return_log_prob=True,
        distribution_kwargs={"low": spec[R, "action"].space.low, "high": spec[R, "action"].space.high})
    critic = TensorDictModule(mlp(1), in_keys=[obs], out_keys=[(R, "state_value")])
    loss = ClipPPOLoss(actor_network=actor, critic_network=critic, clip_epsilon=0.2, entropy_coeff=1e-3)
    loss.set_keys(reward=(R, "reward"), action=A, value=(R, "state_value"), done=(R, "done"),
                  terminated=(R, "terminated"), sample_log_prob=(R, "action_log_prob"))
    loss.make_value_estimator(ValueEstimators.GAE, gamma=0.99, lmbda=0.95)
    optim, history, frames = torch.optim.Adam(loss.parameters(), 3e-3), [], n_envs * max_cycles
    for data in Collector(env, actor, frames_per_batch=frames, total_frames=frames * batches):
        with torch.no_grad():
            loss.value_estimator(data, params=loss.critic_network_params,
                                 target_params=loss.target_critic_network_params)
        for _ in range(epochs):
            terms = loss(data.reshape(-1))
            optim.zero_grad()
            (terms["loss_objective"] + terms["loss_critic"] + terms["loss_entropy"]).backward()
            optim.step()
        info = data["next", R, "info"]
        history.append({"reward": data["next", R, "reward"].mean().item(), "cost": info["cost"].mean().item(),
                        "min_barrier": info["shield_barrier_true"].min().item(),
                        "intervened": info["shield_intervened"].float().mean().item()})
        print({k: round(v, 4) for k, v in history[-1].items()})
    return history


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for k, v in (("n-envs", 32), ("batches", 10), ("seed", 0)):
        p.add_argument(f"--{k}", type=int, default=v)
    main(**vars(p.parse_args()))
