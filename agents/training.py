"""Training a shared policy under the shield with SB3's PPO (parameter sharing over all robot slots).

One PPO policy acts for every robot: :class:`~agents.vec_env.SwarmVecEnv` turns ``E`` swarm copies of
``n`` robots into ``E·n`` SB3 slots, so a rollout of ``n_steps`` collects ``n_steps·E·n`` transitions
and the policy only ever sees a robot's local observation (plus the shield's appended fields)::

    config = TrainConfig(timesteps=200_000, shield="sampled")
    model, history = train(config)          # history: one row per rollout (the training curve)
    model.save("model.zip")

What is logged, per rollout, to SB3's logger (stdout/CSV, TensorBoard when it is installed) by
:class:`ShieldMetricsCallback`: ``shield/intervention_rate`` (fraction of robot-steps whose action the
shield changed), ``shield/cost_rate`` (fraction of swarm-steps with the env's cost 1, i.e. the
requirement broken), ``shield/fallbacks`` (robot-steps that got the fallback action) and
``shield/mean_delta_u`` (mean ‖Δu‖ = ‖filtered − nominal‖). :class:`TrainingCurveCallback` writes the
same plus the mean episode return (VecMonitor's, per robot) to a CSV.
"""

from __future__ import annotations

import csv
import dataclasses
import importlib.util
import math
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList

from agents.lagrangian import ALGOS, CostPenalty, LagrangeMultiplier
from agents.team_reward import TeamReward

SHIELD_MODES = ("sampled", "continuous", "off")
COMM_MODELS = ("disk", "probability")
POLICIES = ("mlp", "residual", "residual-relay")
RESIDUAL_BASES = {"residual": "goto", "residual-relay": "relay"}   # policy -> ResidualPolicy(base=...)
LR_SCHEDULES = ("constant", "linear")
CURVE_FIELDS = ("timesteps", "episodes", "mean_episode_return", "intervention_rate", "cost_rate",
                "fallbacks", "mean_delta_u", "wall_time_s")


@dataclass(frozen=True)
class TrainConfig:
    """Everything a training run depends on (saved as ``config.json`` next to the model).

    Env: ``n_robots``, ``comm_model``, ``neighbours``, ``max_cycles`` (training episodes may be shorter
    than the env's default 400 steps), ``shield`` (the shield's mode during training), ``gamma_shield``
    and ``k_L`` (its γ and consensus gain), ``intervention_penalty`` (λ of ``−λ·‖Δu‖``). Batch:
    ``n_envs`` swarm copies. PPO: the usual hyper-parameters; ``net_arch`` is the hidden layer sizes
    of both the actor and the critic; ``log_std_init`` the initial log std of the Gaussian policy,
    relative to half the action box's width per dimension.
    ``algo``: ``"ppo"``, ``"ppo-penalty"`` (rewards ``r − cost_penalty·cost``) or ``"ppo-lagrangian"``
    (the multiplier starts at ``cost_penalty`` and follows the rollouts' cost rate against ``cost_limit``
    with step ``lambda_lr``; :mod:`agents.lagrangian`).
    ``policy``: ``"mlp"`` (SB3's ``MlpPolicy``) or ``"residual"`` (:class:`agents.residual.ResidualPolicy`:
    the MLP learns a correction on top of :class:`~agents.heuristic.GoToGoal`, from which it starts) or
    ``"residual-relay"`` (the same on top of :class:`~agents.heuristic.RelayGoToGoal`).
    ``residual_gate``: with a residual policy, the radius in metres inside which its learned correction
    fades to 0 at the goal centre (``ResidualPolicy(gate_radius=...)``; 0, the default, is no gate).
    ``local_ratio``: α of the team reward ``α·r_i + (1 − α)·mean_j r_j`` the learner is given
    (:mod:`agents.team_reward`; 1, the default, is the env's own per-robot reward).
    ``lr_schedule``: ``"constant"`` (``learning_rate`` throughout) or ``"linear"`` (from
    ``learning_rate`` down to 0 at the last update, SB3's ``progress_remaining·learning_rate``), which keeps
    a policy near a good optimum from drifting off it late in the run.
    ``critic_warmup``: timesteps at the start during which only the critic learns (the actor's
    parameters, its log std included, are frozen: :class:`FreezeActor`); the burn-in of residual policy
    learning (Silver et al., 2018), so that the first actor updates of a policy that starts at a working
    controller follow a critic that has learned its returns instead of a random one.
    ``torch_threads``: torch's intra-op threads. ``store``: what the learner stores, ``"nominal"``
    (the action the policy sampled; the filter is part of the environment it learns) or ``"filtered"``
    (the action the env received, with its log-probability recomputed; :class:`StoreFilteredAction`).
    """

    timesteps: int = 2_000_000
    n_robots: int = 8
    comm_model: str = "disk"
    neighbours: int = 3
    max_cycles: int = 400
    shield: str = "sampled"
    gamma_shield: float = 5.0
    k_L: float = 5.0
    intervention_penalty: float = 0.0
    seed: int = 0
    n_envs: int = 8
    learning_rate: float = 1e-3
    n_steps: int = 128
    batch_size: int = 2048
    n_epochs: int = 5
    gamma: float = 0.99
    gae_lambda: float = 0.95
    clip_range: float = 0.2
    ent_coef: float = 0.0
    log_std_init: float = -0.5
    net_arch: tuple[int, ...] = (64, 64)
    torch_threads: int = 1
    store: str = "nominal"
    algo: str = "ppo"
    policy: str = "mlp"
    local_ratio: float = 1.0
    critic_warmup: int = 0
    residual_gate: float = 0.0
    lr_schedule: str = "constant"
    cost_penalty: float = 1.0
    cost_limit: float = 0.0
    lambda_lr: float = 0.5

    def __post_init__(self) -> None:
        object.__setattr__(self, "net_arch", tuple(int(h) for h in self.net_arch))
        checks = {
            "timesteps": self.timesteps >= 1, "n_robots": self.n_robots >= 1, "n_envs": self.n_envs >= 1,
            "max_cycles": self.max_cycles >= 1, "n_steps": self.n_steps >= 2,
            "batch_size": self.batch_size >= 2,
            "n_epochs": self.n_epochs >= 1, "learning_rate": self.learning_rate > 0,
            "gamma": 0 < self.gamma <= 1, "gae_lambda": 0 <= self.gae_lambda <= 1,
            "clip_range": self.clip_range > 0, "ent_coef": self.ent_coef >= 0,
            "intervention_penalty": self.intervention_penalty >= 0, "torch_threads": self.torch_threads >= 1,
            "net_arch": len(self.net_arch) >= 1 and min(self.net_arch) >= 1,
            "log_std_init": math.isfinite(self.log_std_init),
            "cost_penalty": math.isfinite(self.cost_penalty) and self.cost_penalty >= 0,
            "cost_limit": math.isfinite(self.cost_limit) and self.cost_limit >= 0,
            "lambda_lr": math.isfinite(self.lambda_lr) and self.lambda_lr > 0,
            "local_ratio": math.isfinite(self.local_ratio) and 0 <= self.local_ratio <= 1,
            "critic_warmup": 0 <= self.critic_warmup < self.timesteps,
            "residual_gate": math.isfinite(self.residual_gate) and self.residual_gate >= 0,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise ValueError(f"TrainConfig: invalid value(s) for {bad}: "
                             + ", ".join(f"{k}={getattr(self, k)!r}" for k in bad))
        if self.algo not in ALGOS:
            raise ValueError(f"TrainConfig: algo must be one of {ALGOS}, got {self.algo!r}")
        if self.policy not in POLICIES:
            raise ValueError(f"TrainConfig: policy must be one of {POLICIES}, got {self.policy!r}")
        if self.residual_gate > 0 and self.policy not in RESIDUAL_BASES:
            raise ValueError(f"TrainConfig: residual_gate={self.residual_gate!r} applies to the residual "
                             f"policies {tuple(RESIDUAL_BASES)} only, got policy={self.policy!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"TrainConfig: lr_schedule must be one of {LR_SCHEDULES}, "
                             f"got {self.lr_schedule!r}")
        if self.store not in ("nominal", "filtered"):
            raise ValueError(f"TrainConfig: store must be 'nominal' or 'filtered', got {self.store!r}")
        if self.shield not in SHIELD_MODES:
            raise ValueError(f"TrainConfig: shield must be one of {SHIELD_MODES}, got {self.shield!r}")
        if self.comm_model not in COMM_MODELS:
            raise ValueError(f"TrainConfig: comm_model must be one of {COMM_MODELS}, got {self.comm_model!r}")

    @property
    def rollout_size(self) -> int:
        """Transitions per rollout: ``n_steps · n_envs · n_robots``."""
        return self.n_steps * self.n_envs * self.n_robots

    def env_kwargs(self) -> dict[str, Any]:
        """The ``swarm_comm_v0`` keywords of this run."""
        return {"n_robots": self.n_robots, "comm_model": self.comm_model, "neighbours": self.neighbours,
                "max_cycles": self.max_cycles}

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["net_arch"] = list(self.net_arch)
        return d


class ShieldMetricsCallback(BaseCallback):
    """Log the shield's metrics of every rollout to SB3's logger (module docstring).

    Reads the running totals ``shield_totals`` of :class:`~agents.vec_env.SwarmVecEnv` (through
    ``VecMonitor``/``VecCheckNan``, via ``training_env.unwrapped``) at the start and end of each rollout:
    intervention rate, cost rate, fallbacks and mean ‖Δu‖ per robot-step. ``last`` holds the latest
    rollout's values (the curve callback reads it).
    """

    def __init__(self, verbose: int = 0) -> None:
        super().__init__(verbose)
        self._start: dict[str, float] = {}
        self.last: dict[str, float] = {}

    def _totals(self) -> dict[str, float]:
        return dict(self.training_env.unwrapped.shield_totals)

    def _on_rollout_start(self) -> None:
        self._start = self._totals()

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        now = self._totals()
        d = {k: now[k] - self._start.get(k, 0.0) for k in now}
        c = max(d["slot_steps"], 1.0)
        self.last = {"intervention_rate": d["intervened"] / c, "cost_rate": d["cost"] / c,
                     "fallbacks": d["fallback"], "mean_delta_u": d["delta_u"] / c}
        for k, v in self.last.items():
            self.logger.record(f"shield/{k}", v)


class StoreFilteredAction(BaseCallback):
    """Make PPO learn from the action the env received instead of the one it sampled.

    SB3's rollout collection stores ``actions`` and ``log_probs`` *after* calling the callbacks with its
    locals, so replacing, in place, the rows the shield changed by the filtered action (and recomputing
    every row's log-probability under the current policy, which leaves the unchanged rows' values as
    they were) makes the buffer hold ``(obs, filtered action, its log-prob)``: the PPO ratio is then
    that of the executed action. Rows the shield did not change keep the sampled (unclipped) action.
    """

    def _on_step(self) -> bool:
        import torch

        last = self.training_env.unwrapped.last
        changed = np.asarray(last.intervened, dtype=bool)
        if changed.any():
            actions = self.locals["actions"]
            actions[changed] = last.u[changed].astype(actions.dtype)
            with torch.no_grad():
                act = torch.as_tensor(actions, device=self.model.device)
                _, log_prob, _ = self.model.policy.evaluate_actions(self.locals["obs_tensor"], act)
            self.locals["log_probs"].copy_(log_prob)
        return True


class FreezeActor(BaseCallback):
    """Freeze the actor (its network, head and log std) for the first ``until`` timesteps: PPO's updates
    then train the critic alone. The check runs at the end of each rollout, before SB3's update, so the
    first update after ``until`` trains both. Frozen parameters get no gradient, and torch's optimizers
    skip a parameter without one (Adam's moments stay at zero), so nothing moves them."""

    def __init__(self, until: int) -> None:
        super().__init__()
        self.until = int(until)

    def _actor(self):
        policy = self.model.policy
        return [*policy.mlp_extractor.policy_net.parameters(), *policy.action_net.parameters(),
                policy.log_std]

    def _set(self, learn: bool) -> None:
        for param in self._actor():
            param.requires_grad_(learn)

    def _on_training_start(self) -> None:
        self._set(self.num_timesteps >= self.until)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        if self.num_timesteps >= self.until:
            self._set(True)


class TrainingCurveCallback(BaseCallback):
    """Append one row per rollout (``CURVE_FIELDS``) to ``history`` and, if ``path`` is given, a CSV.

    ``mean_episode_return`` is the mean of SB3's ``ep_info_buffer`` (the last ≤ 100 finished robot
    episodes recorded by ``VecMonitor``; NaN before the first one ends).
    """

    def __init__(self, metrics: ShieldMetricsCallback, path: str | Path | None = None,
                 verbose: int = 0) -> None:
        super().__init__(verbose)
        self.metrics, self.path = metrics, Path(path) if path is not None else None
        self.history: list[dict[str, float]] = []
        self._t0 = time.perf_counter()

    def _on_training_start(self) -> None:
        self._t0 = time.perf_counter()
        if self.path is not None:
            self.path.parent.mkdir(parents=True, exist_ok=True)
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(CURVE_FIELDS)

    def _on_step(self) -> bool:
        return True

    def _on_rollout_end(self) -> None:
        buf = self.model.ep_info_buffer
        ret = float(np.mean([e["r"] for e in buf])) if buf else float("nan")
        row = {"timesteps": int(self.num_timesteps), "episodes": len(buf), "mean_episode_return": ret,
               **{k: float(self.metrics.last.get(k, float("nan")))
                  for k in ("intervention_rate", "cost_rate", "fallbacks", "mean_delta_u")},
               "wall_time_s": time.perf_counter() - self._t0}
        self.history.append(row)
        if self.path is not None:
            with self.path.open("a", newline="") as f:
                csv.writer(f).writerow([row[k] for k in CURVE_FIELDS])


class _TqdmCallback(BaseCallback):
    """A tqdm progress bar over timesteps (SB3's own ``progress_bar=True`` also needs ``rich``)."""

    def __init__(self) -> None:
        super().__init__()
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm

        total = self.locals["total_timesteps"] - self.model.num_timesteps
        self.bar = tqdm(total=total, unit="step", unit_scale=True, dynamic_ncols=True, desc="train")

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        return True

    def _on_training_end(self) -> None:
        self.bar.close()


def make_vec_env(config: TrainConfig, seed: int | None = None):
    """``VecMonitor(SwarmVecEnv(...))`` for ``config`` (episode stats per robot slot)."""
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.vec_env import SwarmVecEnv

    venv = SwarmVecEnv(n_envs=config.n_envs, shield=config.shield, gamma=config.gamma_shield, k_L=config.k_L,
                       intervention_penalty=config.intervention_penalty,
                       seed=config.seed if seed is None else seed, **config.env_kwargs())
    return VecMonitor(venv)


def progress_callback(enabled: bool) -> tuple[bool, list[BaseCallback]]:
    """``(progress_bar argument for learn(), extra callbacks)``: SB3's bar if tqdm and rich are both
    installed, else a plain tqdm bar, else none."""
    if not enabled:
        return False, []
    have = {m: importlib.util.find_spec(m) is not None for m in ("tqdm", "rich")}
    if all(have.values()):
        return True, []
    if have["tqdm"]:
        return False, [_TqdmCallback()]
    return False, []


def _scale_log_std(model, log_std_init: float) -> None:
    """Start each action dimension's std at ``exp(log_std_init)`` times half its box width.

    The unicycle's box is ``v ∈ [0, 0.1]``, ``ω ∈ [-1, 1]``: one std for both would make v's exploration
    bang-bang (almost every sample clipped to 0 or v_max), and the policy could never learn to slow
    down at the goal. (Rescaling the action space to ``[-1, 1]²`` would do the same but give the model
    a space that differs from the env's, which :class:`agents.SB3Policy` checks.)
    """
    import torch

    space = model.action_space
    half = np.maximum((space.high.astype(np.float64) - space.low.astype(np.float64)) / 2.0, 1e-8)
    with torch.no_grad():
        model.policy.log_std.copy_(torch.as_tensor(log_std_init + np.log(half), dtype=torch.float32))


def train(config: TrainConfig, out: str | Path | None = None, progress_bar: bool = True, verbose: int = 0,
          callbacks: tuple[BaseCallback, ...] = ()):
    """Train PPO (``config.policy``: SB3's MLP or the residual policy) on :class:`SwarmVecEnv` slots, one
    policy shared by all robots.

    Args:
        config: the run's :class:`TrainConfig`.
        out: a directory for ``training_curve.csv`` (and TensorBoard logs when tensorboard is
            installed); the caller saves the model. ``None`` writes nothing.
        progress_bar: show a progress bar (see :func:`progress_callback`).
        verbose: SB3's verbosity.
        callbacks: more SB3 callbacks, run after the project's own (``scripts/sweep.py`` evaluates and
            reports to Ray Tune from one).
    Returns:
        ``(model, history)``: the trained PPO model and the training curve (one dict per rollout,
        keys ``CURVE_FIELDS``).
    """
    import torch
    from stable_baselines3 import PPO

    torch.set_num_threads(config.torch_threads)
    venv = make_vec_env(config)
    if config.local_ratio != 1.0:       # outside VecMonitor: the logged returns stay the task's
        venv = TeamReward(venv, config.local_ratio)
    dual = []
    if config.algo != "ppo":            # the safe-RL baselines: r − λ·cost (agents.lagrangian)
        venv = CostPenalty(venv, config.cost_penalty)
        if config.algo == "ppo-lagrangian":
            dual = [LagrangeMultiplier(venv, config.cost_limit, config.lambda_lr)]
    out_dir = Path(out) if out is not None else None
    tb = str(out_dir / "tb") if out_dir is not None and importlib.util.find_spec("tensorboard") else None
    batch = min(config.batch_size, config.rollout_size)
    policy_kwargs = {"net_arch": list(config.net_arch), "log_std_init": config.log_std_init}
    if config.policy in RESIDUAL_BASES:
        from agents.residual import ResidualPolicy as policy_class
        policy_kwargs.update(gate_radius=config.residual_gate, base=RESIDUAL_BASES[config.policy])
        if config.policy == "residual-relay":     # where the shield's estimate field sits in the slots' rows
            policy_kwargs["base_kwargs"] = {"estimate_column": venv.unwrapped.estimate_column,
                                            "neighbours": config.neighbours}
    else:
        policy_class = "MlpPolicy"
    lr = config.learning_rate
    if config.lr_schedule == "linear":       # SB3 calls it with the fraction of the run still to come
        def lr(progress_remaining: float, start: float = config.learning_rate) -> float:
            return progress_remaining * start
    model = PPO(policy_class, venv, learning_rate=lr, n_steps=config.n_steps,
                batch_size=batch, n_epochs=config.n_epochs, gamma=config.gamma, gae_lambda=config.gae_lambda,
                clip_range=config.clip_range, ent_coef=config.ent_coef, seed=config.seed, device="cpu",
                policy_kwargs=policy_kwargs,
                tensorboard_log=tb, verbose=verbose)
    _scale_log_std(model, config.log_std_init)
    metrics = ShieldMetricsCallback()
    curve = TrainingCurveCallback(metrics, out_dir / "training_curve.csv" if out_dir is not None else None)
    use_sb3_bar, extra = progress_callback(progress_bar)
    store = [StoreFilteredAction()] if config.store == "filtered" else []
    warmup = [FreezeActor(config.critic_warmup)] if config.critic_warmup else []
    every = CallbackList([metrics, curve, *store, *dual, *warmup, *extra, *callbacks])
    model.learn(total_timesteps=config.timesteps, callback=every, progress_bar=use_sb3_bar)
    venv.close()
    if dual:
        model.lagrange_history = dual[0].history      # (λ, cost rate) per rollout
    return model, curve.history
