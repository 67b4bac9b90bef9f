"""Training sweeps on Ray Tune: algorithm × shield mode × comm model × seeds, each trial an SB3 training
with periodic evaluation under the shield, checkpoints, and a final table in the benchmark's format.

Every trial trains ``agents.training.train`` (one shared PPO policy, ``SwarmVecEnv``) in chunks of
``--eval-every`` timesteps; after each chunk it evaluates the policy for ``--eval-episodes`` episodes
through the dict API under every ``--eval-shields`` mode (``sampled`` by default, the deployment the
project ships; ``off`` for unshielded deployment), reports the metrics with what the training itself cost
(robot-steps with the requirement broken, in total and per 1,000 agent-steps, and the wall time) to Tune
with a checkpoint (the model), and goes on. ``sweep.md`` and ``sweep.json`` hold the last evaluation of
each trial, one row per configuration and evaluation mode, over seeds, and below it (``curve_rows``) the
same summary at every evaluation; ``curves.png`` the learning curves (evaluation return and training
violations against timesteps, mean over seeds). ``--address``: empty for
a local Ray on this machine, ``auto`` or ``ray://host:10001`` for a cluster (as ``benchmark.py --ray``).
Tune's own results (per trial, with checkpoints) are under ``OUT/tune/``.

    python scripts/sweep.py --quick          # ~1.5 minutes: 2 algos × 2 shields × 2 seeds, tiny
    python scripts/sweep.py --algos ppo ppo-lagrangian --shields off sampled --seeds 5
    python scripts/sweep.py --algos ppo ppo-penalty ppo-lagrangian --shields off sampled \
        --eval-shields sampled off --seeds 5 --cost-limit 0.01          # the safe-RL baseline table
    python scripts/sweep.py --algos ppo --shields sampled --policies mlp residual --local-ratios 1 0 \
        --comm-models disk probability --seeds 5 --timesteps 2000000 --eval-every 2000000 --eval-episodes 20

``--policies`` (``mlp``, ``residual``) and ``--local-ratios`` (the team reward's α) are grid dimensions too;
``--learning-rate``, ``--gamma`` and ``--log-std-init`` are fixed for the whole sweep. Evaluation episodes
are seeded ``eval_seed, eval_seed + 1, …`` (those of ``scripts/evaluate.py --seed``), and ``--reference
goto`` adds the heuristic's row, evaluated on the same episodes, for each comm model. The table gives mean
± the 95 % confidence half-width over seeds (Student's t); ``sweep.json`` also the sample std.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import _common  # first: it puts this checkout on sys.path
import numpy as np
from _common import (
    BUILTIN_POLICIES,
    finite_float,
    float_in,
    make_env,
    make_policy,
    mean_std,
    nonneg_float,
    nonneg_int,
    positive_float,
    positive_int,
    probability,
    run_episode,
    save_json,
)

from agents.lagrangian import ALGOS
from agents.training import COMM_MODELS, LR_SCHEDULES, POLICIES, RESIDUAL_BASES, SHIELD_MODES, TrainConfig

EVAL_METRICS = ("violation_steps", "success_rate", "mean_return", "intervention_rate")
# what the training itself cost: robot-steps with the requirement broken (total and per 1,000 agent-steps)
# and the trial's wall time up to the report
TRAIN_METRICS = ("train_violation_steps", "train_violations_per_1k", "wall_time_s")
METRICS = (*EVAL_METRICS, *TRAIN_METRICS)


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
    policies: list[str] = field(default_factory=lambda: ["mlp"])
    """policy networks: mlp (SB3's) or residual (a correction on top of GoToGoal)"""
    local_ratios: list[float] = field(default_factory=lambda: [1.0])
    """α of the team reward α·r_i + (1 − α)·mean (1: each robot's own reward)"""
    learning_rate: float = TrainConfig.learning_rate
    """Adam learning rate of every trial"""
    gamma: float = TrainConfig.gamma
    """discount factor of every trial"""
    log_std_init: float = TrainConfig.log_std_init
    """initial log std of every trial's policy"""
    residual_gate: float = TrainConfig.residual_gate
    """residual policy: radius of its goal gate in every trial (0: none)"""
    critic_warmup: int = TrainConfig.critic_warmup
    """timesteps at the start of every trial during which only the critic learns"""
    lr_schedule: str = TrainConfig.lr_schedule
    """every trial's learning-rate schedule: constant, or linear (down to 0 at the end)"""
    eval_seed: int = 1000
    """first seed of the evaluation episodes"""
    eval_shields: list[str] = field(default_factory=lambda: ["sampled"])
    """the shield's modes of the evaluation (one row per mode: a policy trained without the shield can be
    deployed with it, or the other way round)"""
    reference: list[str] = field(default_factory=list)
    """heuristic policies evaluated on the same episodes, one row per comm model (e.g. goto)"""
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
         "n_envs": positive_int, "cost_limit": nonneg_float, "local_ratios": probability,
         "learning_rate": positive_float, "gamma": float_in(0.0, 1.0, low_open=True),
         "log_std_init": finite_float, "eval_seed": nonneg_int, "critic_warmup": nonneg_int,
         "residual_gate": nonneg_float}
CHOICES = {"algos": ALGOS, "shields": SHIELD_MODES, "comm_models": COMM_MODELS, "policies": POLICIES,
           "eval_shields": SHIELD_MODES, "lr_schedule": LR_SCHEDULES,
           "reference": tuple(BUILTIN_POLICIES)}


def trial(config: dict) -> None:
    """One Tune trial: train, and every ``eval_every`` timesteps (and at the end) evaluate the policy under
    every ``eval_shields`` mode and report the metrics (``metric@mode``, and the training's own) with a
    checkpoint of the model."""
    import tempfile

    from ray import tune
    from stable_baselines3.common.callbacks import BaseCallback

    from agents import SB3Policy
    from agents.training import TrainConfig, train

    a = config["args"]
    cfg = TrainConfig(timesteps=a["timesteps"], n_robots=a["n_robots"], comm_model=config["comm_model"],
                      max_cycles=a["max_cycles"], shield=config["shield"], seed=config["seed"],
                      n_envs=a["n_envs"], algo=config["algo"], cost_limit=a["cost_limit"],
                      policy=config["policy"], local_ratio=config["local_ratio"],
                      learning_rate=a["learning_rate"], gamma=a["gamma"], log_std_init=a["log_std_init"],
                      critic_warmup=a["critic_warmup"], lr_schedule=a["lr_schedule"],
                      residual_gate=a["residual_gate"] if config["policy"] in RESIDUAL_BASES else 0.0)
    envs = {mode: make_env(mode, n_robots=a["n_robots"], comm_model=config["comm_model"],
                           max_cycles=a["max_cycles"]) for mode in a["eval_shields"]}
    start = time.perf_counter()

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
            metrics = {}
            for mode, env in envs.items():
                got = evaluate(env, SB3Policy(self.model, env=env), a)
                metrics.update({f"{m}@{mode}": v for m, v in got.items()})
            totals = self.training_env.unwrapped.shield_totals
            metrics["train_violation_steps"] = float(totals["cost"])
            metrics["train_violations_per_1k"] = 1000.0 * totals["cost"] / max(totals["slot_steps"], 1.0)
            metrics["wall_time_s"] = time.perf_counter() - start
            metrics["timesteps"] = int(self.num_timesteps)
            with tempfile.TemporaryDirectory() as tmp:
                self.model.save(Path(tmp) / "model.zip")
                tune.report(metrics, checkpoint=tune.Checkpoint.from_directory(tmp))

    train(cfg, progress_bar=False, callbacks=(Report(),))


def evaluate(env, policy, a: dict) -> dict[str, float]:
    """The mean of every evaluation metric over ``eval_episodes`` episodes from ``eval_seed`` on."""
    eps = [run_episode(env, policy, a["eval_seed"] + e) for e in range(a["eval_episodes"])]
    return {m: float(np.mean([getattr(ep, m) for ep in eps])) for m in EVAL_METRICS}


def summary(values: list[float]) -> dict[str, float]:
    """Mean, sample std and the 95 % confidence half-width of the mean (Student's t; 0 for one value)."""
    from scipy import stats

    out = mean_std(values)
    k = len(values)
    out["ci95"] = float(stats.t.ppf(0.975, k - 1) * out["std"] / np.sqrt(k)) if k > 1 else 0.0
    return out


def reference_rows(args: Args) -> list[dict]:
    """The heuristics of ``--reference`` on the evaluation episodes (deterministic: one "seed")."""
    rows = []
    for name in args.reference:
        for comm in args.comm_models:
            for mode in args.eval_shields:
                env = make_env(mode, n_robots=args.n_robots, comm_model=comm, max_cycles=args.max_cycles)
                metrics = {**evaluate(env, make_policy(name, env), asdict(args)),
                           **dict.fromkeys(TRAIN_METRICS, float("nan"))}
                rows.append({"algo": name, "shield": "-", "eval_shield": mode, "comm_model": comm,
                             "policy": "heuristic", "local_ratio": float("nan"), "seeds": 1,
                             **{m: summary([metrics[m]]) for m in METRICS}})
    return rows


def trial_rows(by_cell: dict[tuple, list[dict]], eval_shields: list[str]) -> list[dict]:
    """One row per training configuration and evaluation mode, summarised over the seeds."""
    rows = []
    for (algo, shield, comm, policy, alpha), results in by_cell.items():
        for mode in eval_shields:
            values = {m: [x[f"{m}@{mode}"] for x in results] for m in EVAL_METRICS}
            values.update({m: [x[m] for x in results] for m in TRAIN_METRICS})
            rows.append({"algo": algo, "shield": shield, "eval_shield": mode, "comm_model": comm,
                         "policy": policy, "local_ratio": alpha, "seeds": len(results),
                         **{m: summary(v) for m, v in values.items()}})
    return rows


def table(rows: list[dict]) -> str:
    head = ["algo", "policy", "α", "shield (train)", "shield (eval)", "comm", "seeds",
            "violation steps (eval)", "success", "return", "intervention", "violation steps (training)",
            "per 1,000 agent-steps", "wall time [s]"]
    lines = ["| " + " | ".join(head) + " |", "|---|---|---:|---|---|---|" + "---:|" * 8]
    for r in rows:
        alpha = "-" if np.isnan(r["local_ratio"]) else f"{r['local_ratio']:g}"
        cells = [r["algo"], r["policy"], alpha, r["shield"], r["eval_shield"], r["comm_model"],
                 str(r["seeds"])]
        for m, d in zip(METRICS, (1, 3, 3, 3, 0, 2, 0), strict=True):
            v = r[m]
            cells.append("-" if np.isnan(v["mean"]) else
                         f"{v['mean']:.{d}f}" + (f" ± {v['ci95']:.{d}f}" if r["seeds"] > 1 else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def cell(config: dict) -> tuple:
    """A trial's training configuration (its grid point without the seed): the rows' unit."""
    return config["algo"], config["shield"], config["comm_model"], config["policy"], config["local_ratio"]


def curve_rows(results, args: Args) -> list[dict]:
    """Every evaluation of every training configuration, summarised over its seeds like the final rows:
    success and return (mean, std, 95 % half-width) at each report's timesteps, per evaluation mode, and
    the training violations so far, so that a run can be judged where it was best and not only at its
    end. Seeds report at the same timesteps (every ``eval_every``, and at the end); a seed with fewer
    reports shortens its cell's rows."""
    runs: dict[tuple, list] = {}
    for r in results:
        runs.setdefault(cell(r.config), []).append(r.metrics_dataframe)
    rows = []
    for (algo, shield, comm, policy, alpha), dfs in runs.items():
        k = min(len(df) for df in dfs)
        for mode in args.eval_shields:
            for i in range(k):
                rows.append({"algo": algo, "shield": shield, "eval_shield": mode, "comm_model": comm,
                             "policy": policy, "local_ratio": alpha, "seeds": len(dfs),
                             "timesteps": int(dfs[0]["timesteps"].iloc[i]),
                             **{m: summary([float(df[f"{m}@{mode}"].iloc[i]) for df in dfs])
                                for m in ("success_rate", "mean_return")},
                             "train_violations_per_1k": summary([float(df["train_violations_per_1k"].iloc[i])
                                                                 for df in dfs])})
    return rows


def curve_table(rows: list[dict]) -> str:
    lines = ["| algo | policy | α | shield (train) | shield (eval) | comm | timesteps | success | return |",
             "|---|---|---:|---|---|---|---:|---:|---:|"]
    for r in rows:
        cells = [r["algo"], r["policy"], f"{r['local_ratio']:g}", r["shield"], r["eval_shield"],
                 r["comm_model"], f"{r['timesteps']:,}"]
        for m in ("success_rate", "mean_return"):
            v = r[m]
            cells.append(f"{v['mean']:.3f}" + (f" ± {v['ci95']:.3f}" if r["seeds"] > 1 else ""))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def curves(along: list[dict], args: Args, path: Path) -> None:
    """Evaluation return (under the first evaluation mode) and training violations per 1,000 agent-steps
    (the running rate since the start) against timesteps, one line per training configuration: the means
    over seeds of :func:`curve_rows`, in one PNG."""
    from matplotlib.figure import Figure

    mode = args.eval_shields[0]
    series: dict[str, list] = {}
    for r in along:
        if r["eval_shield"] == mode:
            label = f"{r['algo']} {r['policy']} α={r['local_ratio']:g} train:{r['shield']} {r['comm_model']}"
            series.setdefault(label, []).append((r["timesteps"], r["mean_return"]["mean"],
                                                 r["train_violations_per_1k"]["mean"]))
    fig = Figure(figsize=(10.0, 3.8))
    ax_r, ax_v = fig.subplots(1, 2)
    for label, points in series.items():
        t, ret, viol = np.array(points, dtype=float).T
        ax_r.plot(t, ret, marker="o", label=label)
        ax_v.plot(t, viol, marker="o", label=label)
    ax_r.set(xlabel="timesteps", ylabel=f"evaluation return (shield: {mode})")
    ax_v.set(xlabel="timesteps", ylabel="training violations per 1,000 agent-steps, so far")
    for ax in (ax_r, ax_v):
        ax.grid(alpha=0.3)
        ax.ticklabel_format(axis="x", style="sci", scilimits=(0, 0))
    ax_v.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> list[dict]:
    args = _common.parse_dataclass(Args, argv, __doc__.splitlines()[0], choices=CHOICES, types=TYPES,
                                   checks=(lambda a: _common.check_warmup(a.resolved()),)).resolved()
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
                 "policy": tune.grid_search(args.policies),
                 "local_ratio": tune.grid_search(args.local_ratios),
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
        by_cell.setdefault(cell(r.config), []).append(r.metrics)
    rows = trial_rows(by_cell, args.eval_shields) + reference_rows(args)
    along = curve_rows(results, args)
    curves(along, args, out / "curves.png")
    text = table(rows)
    config = {"args": asdict(args), "seconds": time.perf_counter() - t0, "tune_dir": str(out / "tune")}
    save_json(out / "sweep.json", {"rows": rows, "curve_rows": along, "config": config})
    (out / "sweep.md").write_text(f"# Training sweep\n\n{args.timesteps:,} timesteps per trial, evaluation "
                                  f"with the shield in mode(s) {', '.join(args.eval_shields)} "
                                  f"({args.eval_episodes} episodes from seed {args.eval_seed}); mean ± 95 % "
                                  f"confidence half-width over seeds. Learning curves: curves.png."
                                  f"\n\n{text}\n\n## Every evaluation (every {args.eval_every:,} "
                                  f"timesteps, and at the end)\n\n{curve_table(along)}\n")
    print(text)
    print(f"\n{sum(len(v) for v in by_cell.values())} trials in {config['seconds']:.0f} s; outputs in {out}/")
    return rows


if __name__ == "__main__":
    main()
