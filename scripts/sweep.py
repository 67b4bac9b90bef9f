"""Training sweeps on Ray Tune: algorithm × shield mode × comm model × seeds, each trial an SB3 training
with periodic evaluation under the shield, checkpoints, and a final table in the benchmark's format.

Every trial trains ``agents.training.train`` (one shared PPO policy, ``SwarmVecEnv``) in chunks of
``--eval-every`` timesteps; after each chunk it evaluates the policy for ``--eval-episodes`` episodes
through the dict API with the **sampled shield** (the deployment the project ships), reports the metrics
to Tune with a checkpoint (the model), and goes on. ``sweep.md`` and ``sweep.json`` hold the last
evaluation of each trial, averaged over seeds (mean ± sample std). ``--address``: empty for a local Ray
on this machine, ``auto`` or ``ray://host:10001`` for a cluster (as ``benchmark.py --ray``). Tune's own
results (per trial, with checkpoints) are under ``OUT/tune/``.

    python scripts/sweep.py --quick          # ~1.5 minutes: 2 algos × 2 shields × 2 seeds, tiny
    python scripts/sweep.py --algos ppo ppo-lagrangian --shields off sampled --seeds 5
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import _common  # first: it puts this checkout on sys.path
import numpy as np
from _common import make_env, mean_std, nonneg_float, positive_int, run_episode, save_json

from agents.lagrangian import ALGOS
from agents.training import COMM_MODELS, SHIELD_MODES

METRICS = ("violation_steps", "success_rate", "mean_return", "intervention_rate", "train_cost_rate")


@dataclass
class Args:
    """Command-line arguments of the sweep."""

    algos: list[str] = field(default_factory=lambda: ["ppo", "ppo-lagrangian"])
    """training algorithms (ppo, ppo-penalty, ppo-lagrangian)"""
    shields: list[str] = field(default_factory=lambda: ["off", "sampled"])
    """the shield's mode during training (evaluation is always under the sampled shield)"""
    comm_models: list[str] = field(default_factory=lambda: ["disk"])
    """communication models"""
    seeds: int = 3
    """training seeds per configuration (0 … seeds − 1)"""
    timesteps: int = 200_000
    """training timesteps per trial"""
    eval_every: int = 50_000
    """timesteps between evaluations (and checkpoints)"""
    eval_episodes: int = 3
    """evaluation episodes per report"""
    n_robots: int = 8
    """robots per swarm"""
    max_cycles: int = 400
    """steps per episode, training and evaluation"""
    n_envs: int = 8
    """swarm copies per training batch"""
    cost_limit: float = 0.0
    """ppo-lagrangian's cost limit per step"""
    address: str = ""
    """Ray address: empty for a local Ray, 'auto' or 'ray://host:10001' for a cluster"""
    out: str = "outputs/sweep"
    """output directory"""
    quick: bool = False
    """a tiny run (4 robots, 2 copies, 2 seeds, 4,096 timesteps, 2 short evaluation episodes)"""

    def resolved(self) -> Args:
        if not self.quick:
            return self
        return replace(self, seeds=min(self.seeds, 2), timesteps=4096, eval_every=2048, eval_episodes=2,
                       n_robots=4, max_cycles=60, n_envs=2)


TYPES = {"seeds": positive_int, "timesteps": positive_int, "eval_every": positive_int,
         "eval_episodes": positive_int, "n_robots": positive_int, "max_cycles": positive_int,
         "n_envs": positive_int, "cost_limit": nonneg_float}
CHOICES = {"algos": ALGOS, "shields": SHIELD_MODES, "comm_models": COMM_MODELS}


def trial(config: dict) -> None:
    """One Tune trial: train, and every ``eval_every`` timesteps (and at the end) evaluate the policy under
    the sampled shield and report the metrics with a checkpoint of the model."""
    import tempfile

    from ray import tune
    from stable_baselines3.common.callbacks import BaseCallback

    from agents import SB3Policy
    from agents.training import TrainConfig, train

    a = config["args"]
    cfg = TrainConfig(timesteps=a["timesteps"], n_robots=a["n_robots"], comm_model=config["comm_model"],
                      max_cycles=a["max_cycles"], shield=config["shield"], seed=config["seed"],
                      n_envs=a["n_envs"], algo=config["algo"], cost_limit=a["cost_limit"])
    env = make_env("sampled", n_robots=a["n_robots"], comm_model=config["comm_model"],
                   max_cycles=a["max_cycles"])

    class Report(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next, self.last = a["eval_every"], -1

        def _on_step(self) -> bool:
            if self.num_timesteps >= self.next:
                self.next += a["eval_every"]
                self.report()
            return True

        def _on_training_end(self) -> None:
            if self.last != self.num_timesteps:
                self.report()

        def report(self) -> None:
            self.last = self.num_timesteps
            policy = SB3Policy(self.model, env=env)
            eps = [run_episode(env, policy, 1000 + e) for e in range(a["eval_episodes"])]
            metrics = {m: float(np.mean([getattr(ep, m) for ep in eps])) for m in METRICS[:-1]}
            totals = self.training_env.unwrapped.shield_totals
            metrics["train_cost_rate"] = totals["cost"] / max(totals["slot_steps"], 1.0)
            metrics["timesteps"] = int(self.num_timesteps)
            with tempfile.TemporaryDirectory() as tmp:
                self.model.save(Path(tmp) / "model.zip")
                tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))

    train(cfg, progress_bar=False, callbacks=(Report(),))


def table(rows: list[dict]) -> str:
    head = ["algo", "shield (train)", "comm", "seeds", "violation steps (eval, sampled)", "success", "return",
            "intervention", "training cost rate"]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        cells = [r["algo"], r["shield"], r["comm_model"], str(r["seeds"])]
        cells += [f"{r[m]['mean']:.{d}f} ± {r[m]['std']:.{d}f}"
                  for m, d in zip(METRICS, (1, 2, 2, 3, 3), strict=True)]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    args = _common.parse_dataclass(Args, argv, __doc__.splitlines()[0], choices=CHOICES,
                                   types=TYPES).resolved()
    try:
        import ray
        from ray import tune
    except ModuleNotFoundError:
        raise SystemExit("sweep.py needs Ray Tune: pip install -e '.[ray]'") from None
    import _cluster

    out = Path(args.out).resolve()
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    _cluster.start(args.address or "local")
    try:
        space = {"algo": tune.grid_search(args.algos), "shield": tune.grid_search(args.shields),
                 "comm_model": tune.grid_search(args.comm_models),
                 "seed": tune.grid_search(list(range(args.seeds))), "args": asdict(args)}
        tuner = tune.Tuner(tune.with_resources(trial, {"cpu": 1}), param_space=space,
                           run_config=tune.RunConfig(storage_path=str(out), name="tune", verbose=0))
        results = tuner.fit()
    finally:
        ray.shutdown()
    errors = [str(r.error) for r in results if r.error is not None]
    if errors:
        raise SystemExit(f"{len(errors)} trial(s) failed: " + " | ".join(e.splitlines()[0] for e in errors))
    by_cell: dict[tuple, list[dict]] = {}
    for r in results:
        c = r.config
        by_cell.setdefault((c["algo"], c["shield"], c["comm_model"]), []).append(r.metrics)
    rows = [{"algo": k[0], "shield": k[1], "comm_model": k[2], "seeds": len(v),
             **{m: mean_std([x[m] for x in v]) for m in METRICS}} for k, v in by_cell.items()]
    text = table(rows)
    config = {"args": asdict(args), "seconds": time.perf_counter() - t0, "tune_dir": str(out / "tune")}
    save_json(out / "sweep.json", {"rows": rows, "config": config})
    (out / "sweep.md").write_text(f"# Training sweep\n\n{args.timesteps:,} timesteps per trial, evaluation "
                                  f"under the sampled shield ({args.eval_episodes} episodes); mean ± std "
                                  f"over seeds.\n\n{text}\n")
    print(text)
    print(f"\n{sum(len(v) for v in by_cell.values())} trials in {config['seconds']:.0f} s; outputs in {out}/")
    return rows


if __name__ == "__main__":
    main()
