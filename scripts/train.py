"""Train one shared PPO policy for every robot of ``swarm_comm_v0``, under the CCBF shield.

The robots of ``n_envs`` swarm copies are the slots of one SB3 VecEnv (``agents.SwarmVecEnv``); the
shield (``--shield sampled`` by default) filters every action during training, the learner stores the
policy's own (nominal) action. Writes ``OUT/model.zip``, ``OUT/config.json`` (the resolved arguments,
the package versions and the git commit: everything needed to rerun) and ``OUT/training_curve.csv``
(one row per rollout: timesteps, mean episode return, intervention rate, cost rate, …).

    python scripts/train.py                                  # the default run: 2M steps, ~1-4 min
    python scripts/train.py --timesteps 2000 --out /tmp/ppo  # a smoke run
    python scripts/evaluate.py --policy ppo:outputs/ppo/model.zip --episodes 20 --json outputs/eval.json
"""

from __future__ import annotations

import dataclasses
import importlib.metadata
import platform
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import _common  # first: it puts this checkout on sys.path
from _common import (
    ROOT,
    finite_float,
    float_in,
    int_at_least,
    nonneg_float,
    nonneg_int,
    parse_dataclass,
    positive_float,
    positive_int,
    probability,
    save_json,
)

from agents.lagrangian import ALGOS
from agents.learned import describe_space
from agents.training import (
    COMM_MODELS,
    LR_SCHEDULES,
    POLICIES,
    RESIDUAL_BASES,
    SHIELD_MODES,
    TrainConfig,
    train,
)

PACKAGES = ("ccbf-marl", "numpy", "scipy", "gymnasium", "pettingzoo", "stable_baselines3", "torch", "osqp")


@dataclass
class Args:
    """Command-line arguments of the training run (defaults: the repository's pretrained model)."""

    timesteps: int = TrainConfig.timesteps
    """total environment transitions, counted per robot slot (one batch step = n_envs · n_robots)"""
    n_robots: int = TrainConfig.n_robots
    """robots per swarm"""
    comm_model: str = TrainConfig.comm_model
    """base-station link model: ``disk`` (OR constraint) or ``probability``"""
    neighbours: int = TrainConfig.neighbours
    """k nearest neighbours in each robot's observation (changes the observation size)"""
    max_cycles: int = TrainConfig.max_cycles
    """steps per training episode (the env's default, the same as evaluation)"""
    shield: str = TrainConfig.shield
    """the shield's mode while training: ``sampled``, ``continuous`` or ``off``"""
    gamma_shield: float = TrainConfig.gamma_shield
    """γ of the shield's condition"""
    k_l: float = TrainConfig.k_L
    """consensus gain k_L of the shield"""
    intervention_penalty: float = TrainConfig.intervention_penalty
    """λ ≥ 0: each robot's reward gets ``−λ·‖Δu‖`` (Δu = filtered − nominal action)"""
    seed: int = TrainConfig.seed
    """seed of the env copies and of PPO"""
    n_envs: int = TrainConfig.n_envs
    """swarm copies stepped together (SB3 slots = n_envs · n_robots)"""
    learning_rate: float = TrainConfig.learning_rate
    """Adam learning rate"""
    n_steps: int = TrainConfig.n_steps
    """batch steps per rollout (a rollout holds n_steps · n_envs · n_robots transitions)"""
    batch_size: int = TrainConfig.batch_size
    """minibatch size of the PPO update"""
    n_epochs: int = TrainConfig.n_epochs
    """passes over each rollout"""
    gamma: float = TrainConfig.gamma
    """discount factor"""
    gae_lambda: float = TrainConfig.gae_lambda
    """GAE λ"""
    clip_range: float = TrainConfig.clip_range
    """PPO clip range"""
    ent_coef: float = TrainConfig.ent_coef
    """entropy bonus coefficient"""
    log_std_init: float = TrainConfig.log_std_init
    """initial log std of the Gaussian policy"""
    net_arch: list[int] = field(default_factory=lambda: list(TrainConfig.net_arch))
    """hidden layer sizes of the actor and of the critic"""
    torch_threads: int = TrainConfig.torch_threads
    """torch intra-op threads (1 is fastest for this small MLP: with 2 threads on 2 busy cores torch
    spins and runs several times slower)"""
    store: str = TrainConfig.store
    """what the learner stores: ``nominal`` (the sampled action) or ``filtered`` (the executed one,
    with its log-probability recomputed)"""
    algo: str = TrainConfig.algo
    """ppo, ppo-penalty (rewards r − cost_penalty·cost) or ppo-lagrangian (a learned multiplier on the
    env's cost; agents/lagrangian.py)"""
    policy: str = TrainConfig.policy
    """mlp (SB3's MlpPolicy), residual (the MLP learns a correction on top of the GoToGoal heuristic,
    from which it starts; agents/residual.py) or residual-relay (the same on top of RelayGoToGoal)"""
    local_ratio: float = TrainConfig.local_ratio
    """α in [0, 1] of the team reward α·r_i + (1 − α)·(the swarm's mean reward) the learner is given
    (MPE's local_ratio; 1: each robot's own reward; agents/team_reward.py)"""
    residual_gate: float = TrainConfig.residual_gate
    """residual policy: the radius (m) inside which its learned correction fades to 0 at the goal centre, so
    that robots stop there as the heuristic stops them (0: no gate)"""
    critic_warmup: int = TrainConfig.critic_warmup
    """timesteps at the start during which only the critic learns (the actor is frozen): the burn-in of
    residual policy learning, so that a policy that starts at the heuristic is first moved by a critic
    that knows its returns"""
    lr_schedule: str = TrainConfig.lr_schedule
    """constant (the learning rate throughout) or linear (down to 0 at the end of the run)"""
    cost_penalty: float = TrainConfig.cost_penalty
    """λ of ppo-penalty; the multiplier's start for ppo-lagrangian"""
    cost_limit: float = TrainConfig.cost_limit
    """ppo-lagrangian: the allowed cost per step (0.01: one step in a hundred with the requirement
    broken)"""
    lambda_lr: float = TrainConfig.lambda_lr
    """ppo-lagrangian: the multiplier's step per rollout"""
    out: str = "outputs/ppo"
    """output directory (model.zip, config.json, training_curve.csv)"""
    progress: bool = True
    """show a progress bar"""
    verbose: int = 0
    """SB3 verbosity (1 prints the logger's table every rollout)"""

    def config(self) -> TrainConfig:
        """The :class:`agents.training.TrainConfig` of these arguments."""
        names = {f.name for f in dataclasses.fields(TrainConfig)}
        kw = {k: v for k, v in dataclasses.asdict(self).items() if k in names and k != "net_arch"}
        return TrainConfig(**kw, k_L=self.k_l, net_arch=tuple(self.net_arch))


# the ranges of TrainConfig.__post_init__, checked while parsing
TYPES = {"timesteps": positive_int, "n_robots": positive_int, "neighbours": positive_int,
         "max_cycles": positive_int, "gamma_shield": positive_float, "k_l": positive_float,
         "intervention_penalty": nonneg_float, "seed": nonneg_int, "n_envs": positive_int,
         "learning_rate": positive_float, "n_steps": int_at_least(2), "batch_size": int_at_least(2),
         "n_epochs": positive_int, "gamma": float_in(0.0, 1.0, low_open=True), "gae_lambda": probability,
         "clip_range": positive_float, "ent_coef": nonneg_float, "log_std_init": finite_float,
         "net_arch": positive_int, "torch_threads": positive_int, "verbose": nonneg_int,
         "cost_penalty": nonneg_float, "cost_limit": nonneg_float, "lambda_lr": positive_float,
         "local_ratio": probability, "critic_warmup": nonneg_int, "residual_gate": nonneg_float}
CHOICES = {"shield": SHIELD_MODES, "comm_model": COMM_MODELS, "store": ("nominal", "filtered"), "algo": ALGOS,
           "policy": POLICIES, "lr_schedule": LR_SCHEDULES}


def check_gate(args) -> str | None:
    """The goal gate belongs to the residual policy."""
    if args.residual_gate > 0 and args.policy not in RESIDUAL_BASES:
        return (f"arguments --residual-gate, --policy: the gate applies to the residual policies only, got "
                f"--residual-gate {args.residual_gate:g} with --policy {args.policy}")
    return None


def versions() -> dict[str, str]:
    """Python, the platform and the installed versions of the packages this run depends on."""
    out = {"python": platform.python_version(), "platform": platform.platform()}
    for p in PACKAGES:
        try:
            out[p] = importlib.metadata.version(p)
        except importlib.metadata.PackageNotFoundError:
            out[p] = "not installed"
    return out


def git_commit() -> dict[str, str | bool | None]:
    """The checkout's commit and whether tracked files differ from it (None outside git)."""
    def git(*a: str) -> str | None:
        try:
            return subprocess.run(["git", *a], cwd=ROOT, capture_output=True, text=True, check=True,
                                  timeout=10).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return None
    commit = git("rev-parse", "HEAD")
    status = git("status", "--porcelain", "--untracked-files=no")
    return {"commit": commit, "dirty": bool(status) if status is not None else None}


def main(argv: list[str] | None = None) -> dict:
    """Train, save the model, the config and the curve; returns the config record."""
    args = parse_dataclass(Args, argv, __doc__.splitlines()[0], choices=CHOICES, types=TYPES,
                           checks=(_common.check_warmup, check_gate))
    config = args.config()
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    model, history = train(config, out=out, progress_bar=args.progress, verbose=args.verbose)
    wall = time.perf_counter() - t0
    model.save(out / "model.zip")
    record = {
        "args": dataclasses.asdict(args),
        "train_config": config.to_dict(),
        "env_kwargs": config.env_kwargs(),
        "command": [Path(sys.argv[0]).name, *(sys.argv[1:] if argv is None else argv)],
        "observation_space": describe_space(model.observation_space),
        "action_space": describe_space(model.action_space),
        "wall_time_s": wall,
        "timesteps_done": int(model.num_timesteps),
        "final": history[-1] if history else {},
        "versions": versions(),
        "git": git_commit(),
    }
    save_json(out / "config.json", record)
    last = record["final"]
    print(f"trained {model.num_timesteps:,} steps in {wall:.0f} s → {out / 'model.zip'}; last rollout: "
          f"return {last.get('mean_episode_return', float('nan')):.3f}, "
          f"intervention rate {last.get('intervention_rate', float('nan')):.3f}, "
          f"cost rate {last.get('cost_rate', float('nan')):.3f}")
    return record


if __name__ == "__main__":
    main()
