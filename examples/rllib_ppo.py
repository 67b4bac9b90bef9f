"""RLlib multi-agent PPO on the shielded env, every robot mapped to one shared policy.

    pip install "ray[rllib]"    # (pins gymnasium 1.2.2; the project runs on it)
    python examples/rllib_ppo.py [--iterations 5] [--seed 0]

All in the driver (``num_env_runners=0, num_learners=0``; RLlib has no local mode). The one piece of glue
that matters: ``torch.set_num_threads(1)`` in the driver, 10× faster sampling than torch's default
(README, "Use it with …"). ``ParallelPettingZooEnv`` passes the shield's flat per-robot infos through.
"""
import argparse

import torch
from ray.rllib.algorithms.ppo import PPOConfig
from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
from ray.rllib.core.rl_module.rl_module import RLModuleSpec
from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
from ray.tune.registry import register_env

from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def make_env(config: dict) -> ParallelPettingZooEnv:
    return ParallelPettingZooEnv(CCBFShield(swarm_comm_v0.parallel_env(**config), mode="sampled"))


def main(iterations=5, seed=0, n_robots=8, max_cycles=200, batch=2000) -> list[float]:
    torch.set_num_threads(1)
    register_env("ccbf_swarm_comm", make_env)
    config = (PPOConfig().environment("ccbf_swarm_comm", env_config={"n_robots": n_robots,
                                                                     "max_cycles": max_cycles})
              .env_runners(num_env_runners=0).learners(num_learners=0).debugging(seed=seed)
              .multi_agent(policies={"shared"}, policy_mapping_fn=lambda agent_id, episode, **kw: "shared")
              .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={"shared": RLModuleSpec()}))
              .training(train_batch_size_per_learner=batch, minibatch_size=500, num_epochs=5, lr=1e-3))
    algo = config.build_algo()
    returns = []
    for i in range(iterations):
        result = algo.train()
        returns.append(result["env_runners"]["episode_return_mean"])
        print(f"iteration {i}: episode return (summed over robots) {returns[-1]:.2f}")
    algo.stop()
    return returns


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--iterations", type=int, default=5)
    p.add_argument("--seed", type=int, default=0)
    main(**vars(p.parse_args()))
