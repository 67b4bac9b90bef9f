"""SuperSuit + SB3 PPO on the shielded env, the PettingZoo tutorial path (one policy shared by all robots).

    python examples/supersuit_sb3.py [--timesteps 20000] [--copies 4] [--seed 0] [--max-cycles 200]

SuperSuit turns the parallel env into a vector env with one slot per robot; ``concat_vec_envs_v1`` stacks
copies. Two pieces of glue, both for SuperSuit's ``ConcatVecEnv`` (it has no ``seed``): seed the inner
vector env (copy i gets seed + i) and SB3 globally, and leave ``PPO(seed=None)``. For speed, the project's
own ``agents.SwarmVecEnv`` is the batched path (``scripts/train.py``); this recipe is the portable one.
"""

from __future__ import annotations

import argparse

import supersuit as ss
import torch
from stable_baselines3 import PPO
from stable_baselines3.common.utils import set_random_seed
from stable_baselines3.common.vec_env import VecMonitor

from ccbf_marl import CCBFShield
from envs import swarm_comm_v0


def main(timesteps: int = 20_000, copies: int = 4, seed: int = 0, max_cycles: int = 200) -> dict:
    torch.set_num_threads(1)             # small MLPs: one thread is faster than several (README)
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, max_cycles=max_cycles), mode="sampled")
    venv = ss.pettingzoo_env_to_vec_env_v1(env)
    venv = ss.concat_vec_envs_v1(venv, copies, num_cpus=0, base_class="stable_baselines3")
    copies_env = venv.venv               # SuperSuit's ConcatVecEnv
    copies_env.reset(seed=seed)          # glue: ConcatVecEnv has no seed(); copy i gets seed + i
    venv.render_mode = None              # (VecMonitor asks for it)
    venv = VecMonitor(venv)
    set_random_seed(seed)
    model = PPO("MlpPolicy", venv, n_steps=128, batch_size=1024, n_epochs=5, learning_rate=1e-3,
                policy_kwargs={"net_arch": [64, 64]}, verbose=0, seed=None)
    model.learn(total_timesteps=timesteps)
    # the shield's record: every copy is its own CCBFShield (SuperSuit deep-copies the env per copy)
    shields = [e.par_env for e in copies_env.vec_envs]
    summary = {"timesteps": model.num_timesteps,
               "episodes": sum(len(s.log.episodes) for s in shields),
               "violation_steps": sum(ep["violation_steps"] for s in shields for ep in s.log.episodes)}
    print(summary)
    return summary


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--timesteps", type=int, default=20_000)
    p.add_argument("--copies", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--max-cycles", type=int, default=200)
    main(**vars(p.parse_args()))
