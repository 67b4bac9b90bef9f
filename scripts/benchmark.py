"""Benchmark: the CCBF shield against no shield on ``swarm_comm_v0``, and the dt sweep of the two modes.

The matrix is policy × shield × comm model × seeds:

* policies ``goto`` (the paper's §VI go-to-goal controller), ``relay`` (``agents.RelayGoToGoal``: goto
  whose rear robot turns back as the swarm's link), ``random``, ``adversarial`` (drives away
  from the base station) and ``ppo`` (``agents.SB3Policy.load`` of the comm model's pretrained model,
  ``agents/pretrained/ppo_swarm.zip`` or ``ppo_swarm_probability.zip``; ``ppo:PATH`` loads another
  file). A policy that cannot be built here (no ``SB3Policy``, no file) is skipped with a printed note
  and listed in the config.
* shields ``off`` (``CCBFShield(mode="off")``: same observations and telemetry, nothing filtered),
  ``continuous`` (eq. 16 as written, enforced once per step) and ``sampled`` (the exact sampled-time
  condition, docs/design.md §3). Continuous mode warns with ``GuaranteeWarning`` when ``n·γ·dt ≥ 1`` and
  (the shield's rule) when a robot gets the fallback; the warnings are caught and counted per cell.
* comm models ``disk`` (OR constraint, §V-A) and ``probability`` (§V-B).

Every cell runs the same seeds (seed ``s``, episode ``e`` resets env and policy with ``s + 10000·e``),
so cells are paired. Per episode:

* ``violation_steps``: steps after which ``env.unwrapped.requirement_met()`` is False;
  ``violation_rate`` = that / steps.
* ``min_barrier``: the smallest true ``B(x)`` after any step.
* ``success_rate``: fraction of robots within ``goal_radius`` of the goal at the episode's end. In the
  disk model a shielded swarm can reach at most ``(n−1)/n``: one robot must stay in range, and the
  default goal lies outside it. It can be lower still: the k-nearest graph (k = 3) can split into two
  closed cliques of 4, and then the robots left in the disc hold estimates ≈ 0 while the true B is
  well above 0 (the departed clique carries the surplus), so they stay put (e.g. goto, seed 4).
* ``mean_return``: mean over robots of the robot's summed reward.
* ``intervention_rate``, ``mean_delta_u`` (mean ‖Δu‖ per robot-step), ``fallbacks`` (robot-steps that
  got the fallback action): from the shield's episode summary.
* ``steps_per_s``: env steps per second of the whole loop (policy + shield + env).

Per cell each metric is averaged over the episodes of a seed, then reported over seeds as
``{"mean": …, "std": …}`` (sample std, ddof = 1; 0 for one seed). ``benchmark.json`` is
``{"rows": [...], "config": {...}}``; each row has ``policy``, ``shield``, ``comm_model``, ``n_robots``,
``dt``, ``max_cycles``, ``seeds``, ``episodes``, ``n_gamma_dt``, ``guarantee_warnings`` (count over the
cell) and the metrics above as ``{"mean", "std"}`` dicts. Also written: ``benchmark.md`` (the table),
``violations.png``, ``success.png``, ``barrier_trace.png`` (B(t) and every robot's estimate for one
shielded GoToGoal episode per comm model) and ``config.json`` (the resolved configuration).

``--dt-sweep`` runs instead the continuous and sampled modes for ``goto`` and ``adversarial`` on both
comm models over dt ∈ {0.01 … 0.3} with a fixed horizon in seconds, and writes ``dt_sweep.json``
(``{"rows": [...], "config": {...}}``, one row per policy × comm model × mode × dt), ``dt_sweep.md``,
``dt_sweep.png`` and ``dt_sweep.config.json``.

Each finished cell is also written to ``OUT/cells/`` at once, with the settings that made it; ``--resume``
reuses the cells there that match the current settings and runs only the rest (an interrupted run picks
up where it stopped). ``--ray`` runs every seed of every cell as a Ray task (``scripts/_cluster.py``): a
bare ``--ray`` starts a local Ray on this machine's cores (``--ray-cpus`` of them), ``--ray auto`` or
``--ray ray://HOST:10001`` joins a cluster. The rows are those of the serial run (the same function on the
same seeds; only ``steps_per_s`` is a timing); a task that fails is run again (twice at most), and every
failure is listed under ``ray.retries`` in ``config.json``, named ``policy/shield/comm/seed N``.

    python scripts/benchmark.py                 # full matrix, about 1 min on 2 cores
    python scripts/benchmark.py --quick         # about 15 s
    python scripts/benchmark.py --ray           # the matrix on a local Ray (pip install -e '.[ray]')
    python scripts/benchmark.py --dt-sweep      # about 1 min
"""

from __future__ import annotations

import json
import math
import os
import platform
import subprocess
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import _common  # first: it puts this checkout on sys.path
import numpy as np
from _common import (
    count_guarantee_warnings,
    make_env,
    make_policy,
    mean_std,
    nonneg_int,
    policy_error,
    policy_unavailable,
    positive_float,
    positive_int,
    progress,
    run_episode,
    save_json,
)
from matplotlib.figure import Figure

METRICS = ("violation_steps", "violation_rate", "min_barrier", "success_rate", "mean_return",
           "intervention_rate", "mean_delta_u", "fallbacks", "steps_per_s")
ROW_KEYS = ("policy", "shield", "comm_model", "n_robots", *METRICS)
SHIELD_COLOURS = {"off": "0.55", "continuous": "tab:orange", "sampled": "tab:blue"}
SWEEP_DTS = [0.01, 0.02, 0.03, 0.05, 0.1, 0.2, 0.3]


@dataclass
class Args:
    """Command-line arguments of the benchmark."""

    n_robots: int = 8
    """number of robots n"""
    seeds: int = 10
    """number of seeds per cell (seeds first_seed … first_seed + seeds − 1)"""
    first_seed: int = 0
    """the first seed"""
    episodes_per_seed: int = 1
    """episodes per seed (episode e of seed s resets with s + 10000·e)"""
    max_cycles: int = 400
    """steps per episode (400 × dt 0.05 = 20 s: long enough for GoToGoal to reach the goal)"""
    dt: float = 0.05
    """control period in seconds (the env's default; continuous mode warns when n·γ·dt ≥ 1)"""
    gamma: float = 5.0
    """γ of the shield's condition"""
    k_l: float = 5.0
    """consensus gain k_L of eq. (15)"""
    policies: list[str] = field(default_factory=lambda: ["goto", "relay", "random", "adversarial", "ppo"])
    """policies: goto, relay, random, adversarial, ppo (default pretrained file) or ppo:PATH"""
    shields: list[str] = field(default_factory=lambda: ["off", "continuous", "sampled"])
    """shield modes"""
    comm_models: list[str] = field(default_factory=lambda: ["disk", "probability"])
    """communication models"""
    out: str = "outputs/benchmark"
    """output directory"""
    quick: bool = False
    """a short run (≤ 3 seeds, ≤ 300 steps; sweep: 1 seed, 12 s horizon)"""
    dt_sweep: bool = False
    """run the dt sweep (continuous vs sampled) instead of the matrix"""
    sweep_dts: list[float] = field(default_factory=lambda: list(SWEEP_DTS))
    """control periods of the dt sweep"""
    sweep_seeds: int = 3
    """seeds per point of the dt sweep"""
    sweep_horizon: float = 15.0
    """episode length of the dt sweep in seconds (max_cycles = ceil(horizon / dt))"""
    sweep_policies: list[str] = field(default_factory=lambda: ["goto", "adversarial"])
    """policies of the dt sweep"""
    plots: bool = True
    """write the PNG plots"""
    progress: bool = True
    """show a progress bar"""
    ray: str = ""
    """run every seed of every cell as a Ray task: 'local' (or a bare --ray) on this machine, or a cluster
    address ('auto', 'ray://host:10001'); empty: serial"""
    ray_cpus: int = 0
    """CPUs of a local Ray (0: all of this machine's)"""
    resume: bool = False
    """reuse the cells under OUT/cells/ written by an earlier run with the same settings"""

    def resolved(self) -> Args:
        """The arguments with ``--quick`` applied."""
        if not self.quick:
            return self
        return replace(self, seeds=min(self.seeds, 3), max_cycles=min(self.max_cycles, 300),
                       sweep_seeds=1, sweep_horizon=min(self.sweep_horizon, 12.0))


TYPES = {"n_robots": positive_int, "seeds": positive_int, "first_seed": nonneg_int,
         "episodes_per_seed": positive_int, "max_cycles": positive_int, "dt": positive_float,
         "gamma": positive_float, "k_l": positive_float, "sweep_dts": positive_float,
         "sweep_seeds": positive_int, "sweep_horizon": positive_float, "ray_cpus": nonneg_int}
COMM_MODELS = ("disk", "probability")


def check_choices(args: Args) -> str | None:
    """Every shield mode and comm model is known (the message lists the unknown ones)."""
    for flag, values, known, what in (("--shields", args.shields, tuple(SHIELD_COLOURS), "mode"),
                                      ("--comm-models", args.comm_models, COMM_MODELS, "model")):
        bad = [v for v in values if v not in known]
        if bad:
            return f"argument {flag}: unknown {what}(s) {bad}; choose from {list(known)}"
    return None


MAX_SWEEP_STEPS = 10**7   # an episode of the sweep is at most this many steps (the env's max_cycles)


def check_sweep(args: Args) -> str | None:
    """Each point of the sweep has a step count ``ceil(--sweep-horizon / dt)`` of at most
    ``MAX_SWEEP_STEPS`` (finite, and an episode that ends)."""
    bad = [dt for dt in args.sweep_dts
           if not (math.isfinite(args.sweep_horizon / dt) and args.sweep_horizon / dt <= MAX_SWEEP_STEPS)]
    if args.dt_sweep and bad:
        return (f"arguments --sweep-horizon, --sweep-dts: --sweep-horizon / dt must be at most "
                f"{MAX_SWEEP_STEPS:.0e} steps, got {args.sweep_horizon:g} / {bad[0]:g}")
    return None


def check_policies(args: Args) -> str | None:
    """The policies the run needs: every one of the sweep's; at least one of the matrix's (the others are
    skipped with a note)."""
    if args.dt_sweep:
        return policy_error("--sweep-policies", args.sweep_policies)
    if all(policy_unavailable(p) is not None for p in args.policies):
        reasons = "; ".join(f"{p!r}: {policy_unavailable(p)}" for p in args.policies)
        return f"argument --policies: no policy to run here ({reasons})"
    return None


def provenance() -> dict:
    """Where and with what the run was made."""
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=_common.ROOT, capture_output=True,
                                text=True, check=False).stdout.strip() or None
        dirty = bool(subprocess.run(["git", "status", "--porcelain"], cwd=_common.ROOT, capture_output=True,
                                    text=True, check=False).stdout.strip())
    except OSError:
        commit, dirty = None, None
    return {"python": platform.python_version(), "numpy": np.__version__, "platform": platform.platform(),
            "cpu_count": os.cpu_count(), "git_commit": commit, "git_dirty": dirty,
            "command": " ".join([Path(sys.argv[0]).name, *sys.argv[1:]])}


# -- the matrix ---------------------------------------------------------------------------------------
def build_cell(args: Args, policy: str, shield: str, comm_model: str) -> tuple[Any, Any, int]:
    """The env and the policy of one cell, and the guarantee warnings raised while building them (a
    cell counts them once, however many parts it runs in)."""
    built = [0]
    with count_guarantee_warnings(built):
        env = make_env(shield, gamma=args.gamma, k_L=args.k_l, n_robots=args.n_robots, dt=args.dt,
                       comm_model=comm_model, max_cycles=args.max_cycles)
        pol = make_policy(policy, env)
    return env, pol, built[0]


def run_seeds(args: Args, policy: str, shield: str, comm_model: str, seeds: list[int],
              on_episode=None, built: tuple[Any, Any, int] | None = None) -> dict:
    """The episodes of ``seeds`` in one cell, on one env (``on_episode()`` after each episode; ``built``:
    the cell's :func:`build_cell`, made here if not given). Every episode starts from ``reset(seed)``,
    so the result does not depend on what the env ran before.

    Returns the per-seed means of every metric (in ``seeds``' order), the build's guarantee warnings
    (``build_warnings``) and those of the episodes, whether the shield's log agreed with the env, and
    the env's config. :func:`cell_row` assembles a cell from one or more of these parts.
    """
    env, pol, build_warnings = built or build_cell(args, policy, shield, comm_model)
    counter = [0]
    per_seed: dict[str, list[float]] = {m: [] for m in METRICS}
    agree = True
    with count_guarantee_warnings(counter):
        for s in seeds:
            eps = [run_episode(env, pol, s + 10000 * e) for e in range(args.episodes_per_seed)]
            for ep in eps:
                agree &= ep.summary["violation_steps"] == ep.violation_steps
                if on_episode is not None:
                    on_episode()
            for m in METRICS:
                per_seed[m].append(float(np.mean([getattr(ep, m) for ep in eps])))
    return {"per_seed": per_seed, "build_warnings": build_warnings, "episode_warnings": counter[0],
            "agree": bool(agree), "env_config": asdict(env.unwrapped.config)}


def cell_seeds(args: Args) -> list[int]:
    return list(range(args.first_seed, args.first_seed + args.seeds))


def cell_row(args: Args, policy: str, shield: str, comm_model: str, parts: list[dict]) -> dict:
    """A cell's row from the :func:`run_seeds` parts of all its seeds, in seed order."""
    per_seed = {m: [v for part in parts for v in part["per_seed"][m]] for m in METRICS}
    row = {"policy": policy, "shield": shield, "comm_model": comm_model, "n_robots": args.n_robots,
           "dt": args.dt, "max_cycles": args.max_cycles, "seeds": args.seeds,
           "episodes": args.seeds * args.episodes_per_seed,
           "n_gamma_dt": args.n_robots * args.gamma * args.dt,
           "guarantee_warnings": parts[0]["build_warnings"] + sum(p["episode_warnings"] for p in parts),
           "shield_log_agrees": all(p["agree"] for p in parts)}
    row.update({m: mean_std(per_seed[m]) for m in METRICS})
    row["_env_config"] = parts[0]["env_config"]
    return row


def run_cell(args: Args, policy: str, shield: str, comm_model: str, on_episode=None) -> dict:
    """All seeds and episodes of one cell, on one env; returns its row."""
    part = run_seeds(args, policy, shield, comm_model, cell_seeds(args), on_episode)
    return cell_row(args, policy, shield, comm_model, [part])


def ray_seed(args: Args, policy: str, shield: str, comm_model: str, seed: int) -> dict:
    """One seed of one cell (:func:`run_seeds`) as a Ray task: the matrix is split by seed, so that the
    workers share the work evenly whatever the cells cost (a cell of the continuous shield takes several
    times one of ``off``) and the last task to finish is short. ``CCBF_BENCHMARK_CRASH_ONCE=PATH``
    (forwarded to the workers) makes the first task that finds no file at PATH create it and kill its own
    worker process: the fault with which tests/scripts/test_benchmark_ray.py checks that a failed task is
    run again and reported.

    A worker keeps the env and the policy of the last cells it ran (``_cluster.worker_memo``), so that the
    tasks of one cell do not each build them again (loading a PPO model and building a shield cost about
    as much as a short episode)."""
    marker = os.environ.get("CCBF_BENCHMARK_CRASH_ONCE")
    if marker:
        try:
            with open(marker, "x"):
                pass
        except FileExistsError:
            pass
        else:
            os._exit(17)
    import _cluster

    built = _cluster.worker_memo((repr(args), policy, shield, comm_model),
                                 lambda: build_cell(args, policy, shield, comm_model))
    return run_seeds(args, policy, shield, comm_model, [seed], built=built)


# What a cell's row depends on: a cell written under other settings (or by other code) is not reused.
FINGERPRINT_ARGS = ("n_robots", "seeds", "first_seed", "episodes_per_seed", "max_cycles", "dt", "gamma",
                    "k_l")


def cell_fingerprint(args: Args) -> dict:
    prov = provenance()
    return {**{k: getattr(args, k) for k in FINGERPRINT_ARGS}, "git_commit": prov["git_commit"],
            "git_dirty": prov["git_dirty"]}


def cell_file(out: Path, cell: tuple[str, str, str]) -> Path:
    name = "__".join(cell).replace("/", "_").replace(":", "_")     # (ppo:PATH)
    return out / "cells" / f"{name}.json"


def save_cell(out: Path, fingerprint: dict, cell: tuple[str, str, str], row: dict) -> dict:
    """Write one finished cell (its row and the settings that made it); returns the row."""
    save_json(cell_file(out, cell), {"cell": list(cell), "fingerprint": fingerprint, "row": row})
    return row


def load_cells(out: Path, fingerprint: dict, cells: list[tuple[str, str, str]]) -> dict:
    """The cells under ``OUT/cells/`` made with ``fingerprint``'s settings (others are run again)."""
    found = {}
    for cell in cells:
        path = cell_file(out, cell)
        if not path.is_file():
            continue
        data = json.loads(path.read_text())
        if data.get("fingerprint") == fingerprint and tuple(data.get("cell", ())) == cell:
            found[cell] = data["row"]
        else:
            print(f"note: not resuming {path.name}: it was made with other settings or code")
    return found


def fmt(ms: dict, spec: str) -> str:
    """``mean ± std``, both in the format ``spec``."""
    return f"{ms['mean']:{spec}} ± {ms['std']:{spec}}"


TABLE = (("policy", None, None), ("shield", None, None), ("comm", "comm_model", None),
         ("violation steps", "violation_steps", ".1f"), ("violation rate", "violation_rate", ".3f"),
         ("min B", "min_barrier", ".2g"), ("success", "success_rate", ".2f"),
         ("return", "mean_return", ".2f"),
         ("intervention", "intervention_rate", ".3f"), ("‖Δu‖", "mean_delta_u", ".4f"),
         ("fallbacks", "fallbacks", ".1f"), ("steps/s", "steps_per_s", ".0f"),
         ("warnings", "guarantee_warnings", None))


def markdown_table(rows: list[dict]) -> str:
    """The benchmark table in markdown, one line per cell."""
    head = "| " + " | ".join(t[0] for t in TABLE) + " |"
    sep = "|" + "|".join("---" if t[2] is None and t[0] in ("policy", "shield", "comm") else "---:"
                         for t in TABLE) + "|"
    lines = [head, sep]
    for r in rows:
        cells = []
        for title, key, digits in TABLE:
            v = r[key or title]
            cells.append(str(v) if digits is None else fmt(v, digits))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def bar_plot(rows: list[dict], metric: str, ylabel: str, title: str, path: Path) -> None:
    """Grouped bars of ``metric`` per policy × shield, one panel per comm model, ±std error bars."""
    comms = list(dict.fromkeys(r["comm_model"] for r in rows))
    policies = list(dict.fromkeys(r["policy"] for r in rows))
    shields = list(dict.fromkeys(r["shield"] for r in rows))
    fig = Figure(figsize=(5.2 * len(comms), 3.8))
    axes = fig.subplots(1, len(comms), squeeze=False, sharey=True)
    width = 0.8 / len(shields)
    for ax, comm in zip(axes[0], comms, strict=True):
        for k, shield in enumerate(shields):
            vals = [next((r[metric] for r in rows if (r["policy"], r["shield"], r["comm_model"])
                          == (p, shield, comm)), {"mean": np.nan, "std": 0.0}) for p in policies]
            x = np.arange(len(policies)) + (k - (len(shields) - 1) / 2) * width
            mean, std = np.array([v["mean"] for v in vals]), np.array([v["std"] for v in vals])
            ax.bar(x, mean, width, yerr=[np.minimum(std, np.nan_to_num(mean)), std], capsize=3,
                   color=SHIELD_COLOURS[shield], label=f"shield {shield}")
        ax.set_xticks(np.arange(len(policies)), policies)
        ax.set_title(f"{comm} model")
        ax.grid(axis="y", alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def trace_plot(args: Args, path: Path) -> dict:
    """B(t) and every robot's estimate for one sampled-shield GoToGoal episode per comm model (seed
    ``first_seed``), with the unshielded B(t) of the same seed for contrast."""
    fig = Figure(figsize=(5.6 * len(args.comm_models), 3.8))
    axes = fig.subplots(1, len(args.comm_models), squeeze=False)
    info = {}
    for ax, comm in zip(axes[0], args.comm_models, strict=True):
        traces = {}
        for mode in ("sampled", "off"):
            counter = [0]
            with count_guarantee_warnings(counter):
                env = make_env(mode, gamma=args.gamma, k_L=args.k_l, n_robots=args.n_robots, dt=args.dt,
                               comm_model=comm, max_cycles=args.max_cycles)
                traces[mode] = run_episode(env, make_policy("goto", env), args.first_seed, trace=True)
        t = np.arange(len(traces["sampled"].barrier)) * args.dt
        est = np.asarray(traces["sampled"].estimates)
        for i in range(est.shape[1]):
            ax.plot(t, est[:, i], "-.", lw=0.9, alpha=0.8, label="Φ(n·y_i), shielded" if i == 0 else None)
        ax.plot(t, traces["off"].barrier, ":", color="0.3", lw=1.5,
                label=f"B(x), no shield ({traces['off'].violation_steps} steps violated)")
        ax.plot(t, traces["sampled"].barrier, "r-", lw=2.0,
                label=f"B(x), shielded, sampled ({traces['sampled'].violation_steps} violated)")
        ax.axhline(0.0, color="k", lw=0.6)
        ax.set_xlabel("t [s]")
        ax.set_ylabel("barrier value")
        ax.set_title(f"GoToGoal, {comm} model, n = {args.n_robots}, seed {args.first_seed}")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
        info[comm] = {"min_B_shielded": float(min(traces["sampled"].barrier)),
                      "min_B_unshielded": float(min(traces["off"].barrier)),
                      "violation_steps_shielded": traces["sampled"].violation_steps,
                      "violation_steps_unshielded": traces["off"].violation_steps}
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    return info


def benchmark(args: Args) -> list[dict]:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    policies, skipped = [], {}
    for p in args.policies:
        reason = policy_unavailable(p)
        if reason is None:
            policies.append(p)
        else:
            skipped[p] = reason
            print(f"note: skipping policy {p!r}: {reason}")
    cells = [(p, s, c) for p in policies for s in args.shields for c in args.comm_models]
    per_cell = args.seeds * args.episodes_per_seed
    total = len(cells) * per_cell
    fingerprint = cell_fingerprint(args)
    found = load_cells(out, fingerprint, cells) if args.resume else {}
    if not args.resume:
        for old in (out / "cells").glob("*.json"):
            old.unlink()
    if found:
        print(f"resuming: {len(found)} of {len(cells)} cells from {out / 'cells'}/")
    todo = [c for c in cells if c not in found]
    rows_by_cell, ray_info = dict(found), None
    t0 = time.perf_counter()
    with progress(total, "benchmark", disable=not args.progress) as bar:
        bar.update(len(found) * per_cell)
        if args.ray:
            import _cluster

            started = time.perf_counter()
            ray_info = {"address": args.ray, "resources": _cluster.start(args.ray, args.ray_cpus or None),
                        "retries": {}}
            ray_info["start_seconds"] = time.perf_counter() - started
            jobs = [(args, *c, s) for c in todo for s in cell_seeds(args)]
            parts: dict[tuple[str, str, str], dict[int, dict]] = {c: {} for c in todo}
            try:
                for i, part, failures in _cluster.run(ray_seed, jobs):
                    cell, seed = tuple(jobs[i][1:4]), jobs[i][4]
                    parts[cell][seed] = part
                    if failures:
                        name = f"{'/'.join(cell)}/seed {seed}"
                        ray_info["retries"][name] = failures
                        print(f"note: {name} was run again after: {'; '.join(failures)}")
                    if len(parts[cell]) == args.seeds:      # the cell is complete: its row, written at once
                        row = cell_row(args, *cell, [parts[cell][s] for s in cell_seeds(args)])
                        rows_by_cell[cell] = save_cell(out, fingerprint, cell, row)
                    bar.update(args.episodes_per_seed)
            finally:
                _cluster.stop()
        else:
            for cell in todo:
                bar.set_postfix_str("/".join(cell))
                row = run_cell(args, *cell, lambda: bar.update(1))
                rows_by_cell[cell] = save_cell(out, fingerprint, cell, row)
    elapsed = time.perf_counter() - t0
    rows = [dict(rows_by_cell[c]) for c in cells]                 # the matrix's order, however they ran
    env_configs = {r["comm_model"]: r.pop("_env_config") for r in rows}
    config = {"args": asdict(args), "skipped_policies": skipped, "env_config": env_configs,
              "metrics": list(METRICS), "row_keys": list(ROW_KEYS), "dispersion": "mean and sample std "
              "(ddof=1) over seeds of the per-seed mean over episodes", "seconds": elapsed,
              "resumed_cells": ["/".join(c) for c in found], "ray": ray_info, **provenance()}
    save_json(out / "config.json", config)
    save_json(out / "benchmark.json", {"rows": rows, "config": config})
    table = markdown_table(rows)
    notes = [f"n = {args.n_robots}, dt = {args.dt} s, {args.max_cycles} steps per episode, γ = {args.gamma}, "
             f"k_L = {args.k_l}, {args.seeds} seed(s) × {args.episodes_per_seed} episode(s) per cell; "
             "mean ± std over seeds. `warnings`: GuaranteeWarnings caught in the cell (continuous mode "
             f"warns at construction when n·γ·dt ≥ 1, here {args.n_robots * args.gamma * args.dt:.3g}, "
             "and, once per episode, when a robot first got the fallback; `fallbacks` counts every such "
             "robot-step)."]
    if skipped:
        notes.append("Skipped: " + "; ".join(f"`{k}` ({v})" for k, v in skipped.items()) + ".")
    (out / "benchmark.md").write_text("# Benchmark: CCBF shield vs no shield\n\n" + "\n\n".join(notes)
                                      + "\n\n" + table + "\n")
    if args.plots:
        bar_plot(rows, "violation_rate", "violation rate (fraction of steps)",
                 "Steps with the base-station requirement broken", out / "violations.png")
        bar_plot(rows, "success_rate", "success rate (robots at the goal at the end)",
                 "Task success", out / "success.png")
        trace = trace_plot(args, out / "barrier_trace.png")
        config["barrier_trace"] = trace
        save_json(out / "config.json", config)
    if not all(r["shield_log_agrees"] for r in rows):
        print("note: the shield's episode summary disagrees with requirement_met() in some cell "
              "(see shield_log_agrees in benchmark.json)")
    print(table)
    print(f"\n{len(rows)} cells, {total} episodes in {elapsed:.1f} s; outputs in {out}/")
    return rows


# -- the dt sweep -------------------------------------------------------------------------------------
def dt_sweep(args: Args) -> list[dict]:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    combos = [(p, c, m, dt) for p in args.sweep_policies for c in args.comm_models
              for m in ("continuous", "sampled") for dt in args.sweep_dts]
    rows = []
    t0 = time.perf_counter()
    with progress(len(combos) * args.sweep_seeds, "dt sweep", disable=not args.progress) as bar:
        for p, c, m, dt in combos:
            bar.set_postfix_str(f"{p}/{c}/{m}/dt={dt}")
            steps = math.ceil(args.sweep_horizon / dt)
            counter = [0]
            eps = []
            with count_guarantee_warnings(counter):
                env = make_env(m, gamma=args.gamma, k_L=args.k_l, n_robots=args.n_robots, dt=dt,
                               comm_model=c, max_cycles=steps)
                pol = make_policy(p, env)
                for s in range(args.first_seed, args.first_seed + args.sweep_seeds):
                    eps.append(run_episode(env, pol, s))
                    bar.update(1)
            rows.append({"policy": p, "comm_model": c, "mode": m, "dt": dt, "n_robots": args.n_robots,
                         "steps": steps, "n_gamma_dt": args.n_robots * args.gamma * dt,
                         "seeds": args.sweep_seeds, "guarantee_warnings": counter[0],
                         "violation_steps": mean_std([e.violation_steps for e in eps]),
                         "violation_rate": mean_std([e.violation_rate for e in eps]),
                         "min_barrier": mean_std([e.min_barrier for e in eps]),
                         "fallbacks": mean_std([e.fallbacks for e in eps]),
                         "violating_seeds": int(sum(e.violation_steps > 0 for e in eps))})
    elapsed = time.perf_counter() - t0
    config = {"args": asdict(args), "horizon_s": args.sweep_horizon, "seconds": elapsed,
              "judged_by": "env.unwrapped.requirement_met() after every step", **provenance()}
    save_json(out / "dt_sweep.config.json", config)
    save_json(out / "dt_sweep.json", {"rows": rows, "config": config})
    if args.plots:
        sweep_plot(args, rows, out / "dt_sweep.png")
    (out / "dt_sweep.md").write_text(sweep_markdown(args, rows))
    print(sweep_table(args, rows))
    print(f"\n{len(rows)} points × {args.sweep_seeds} seed(s) in {elapsed:.1f} s; outputs in {out}/")
    return rows


def first_break(rows: list[dict], policy: str, comm: str, mode: str) -> float | None:
    """The smallest dt at which some seed broke the requirement, or None."""
    dts = [r["dt"] for r in rows if (r["policy"], r["comm_model"], r["mode"]) == (policy, comm, mode)
           and r["violating_seeds"] > 0]
    return min(dts) if dts else None


def sweep_table(args: Args, rows: list[dict]) -> str:
    """Mean violation steps per dt, one line per policy × comm model × mode, and the verdicts."""
    dts = args.sweep_dts
    head = f"{'policy':<12}{'comm':<12}{'mode':<11}" + "".join(f"{'dt=' + format(d, 'g'):>9}" for d in dts)
    head += f"{'breaks from':>13}"
    lines = [f"violation steps (mean over {args.sweep_seeds} seed(s), {args.sweep_horizon:g} s horizon, "
             f"n = {args.n_robots}, γ = {args.gamma}, k_L = {args.k_l}); n·γ·dt = 1 at dt = "
             f"{1.0 / (args.n_robots * args.gamma):.3g}", head,
             f"{'(steps per episode)':<35}" + "".join(f"{math.ceil(args.sweep_horizon / d):>9}" for d in dts)]
    verdicts = []
    for p in args.sweep_policies:
        for c in args.comm_models:
            for m in ("continuous", "sampled"):
                line = f"{p:<12}{c:<12}{m:<11}"
                for d in dts:
                    r = next(r for r in rows if (r["policy"], r["comm_model"], r["mode"], r["dt"])
                             == (p, c, m, d))
                    line += f"{r['violation_steps']['mean']:>9.1f}"
                br = first_break(rows, p, c, m)
                line += f"{'never' if br is None else format(br, 'g'):>13}"
                lines.append(line)
                if br is not None:
                    verdicts.append(f"{m} mode breaks from dt = {br:g} (n·γ·dt = "
                                    f"{args.n_robots * args.gamma * br:.3g}) with {p}, {c} model")
                else:
                    verdicts.append(f"{m} mode: 0 violations at every dt with {p}, {c} model")
    return "\n".join([*lines, "", *verdicts])


def sweep_markdown(args: Args, rows: list[dict]) -> str:
    """The sweep as a markdown table: mean violation steps per dt, and where each mode first breaks."""
    dts = args.sweep_dts
    lines = ["# dt sweep: continuous (eq. 16 once per step) vs sampled mode", "",
             f"Steps with `requirement_met()` False, mean over {args.sweep_seeds} seed(s) of a "
             f"{args.sweep_horizon:g} s episode (`ceil({args.sweep_horizon:g}/dt)` steps), "
             f"n = {args.n_robots}, γ = {args.gamma}, k_L = {args.k_l}; n·γ·dt = 1 at dt = "
             f"{1.0 / (args.n_robots * args.gamma):.3g}.",
             "", "| policy | comm | mode | " + " | ".join(f"dt={d:g}" for d in dts) + " | breaks from dt |",
             "|---|---|---|" + "---:|" * (len(dts) + 1)]
    for p in args.sweep_policies:
        for c in args.comm_models:
            for m in ("continuous", "sampled"):
                vals = [next(r for r in rows if (r["policy"], r["comm_model"], r["mode"], r["dt"])
                             == (p, c, m, d))["violation_steps"]["mean"] for d in dts]
                br = first_break(rows, p, c, m)
                lines.append(f"| {p} | {c} | {m} | " + " | ".join(f"{v:.1f}" for v in vals)
                             + f" | {'never' if br is None else format(br, 'g')} |")
    return "\n".join(lines) + "\n"


def sweep_plot(args: Args, rows: list[dict], path: Path) -> None:
    """Violation rate against dt (log x), one panel per policy × comm model."""
    ps, cs = args.sweep_policies, args.comm_models
    fig = Figure(figsize=(5.0 * len(cs), 3.3 * len(ps)))
    axes = fig.subplots(len(ps), len(cs), squeeze=False, sharex=True, sharey=True)
    for a, p in enumerate(ps):
        for b, c in enumerate(cs):
            ax = axes[a][b]
            for m in ("continuous", "sampled"):
                sel = sorted((r for r in rows if (r["policy"], r["comm_model"], r["mode"]) == (p, c, m)),
                             key=lambda r: r["dt"])
                mean = np.array([r["violation_rate"]["mean"] for r in sel])
                std = np.array([r["violation_rate"]["std"] for r in sel])
                ax.errorbar([r["dt"] for r in sel], mean, yerr=[np.minimum(std, mean), std], marker="o", ms=4,
                            capsize=3, color=SHIELD_COLOURS[m], label=f"{m} mode",
                            zorder=3 if m == "sampled" else 2)
            ax.axvline(1.0 / (args.n_robots * args.gamma), color="k", ls=":", lw=1, label="n·γ·dt = 1")
            ax.set_xscale("log")
            ax.set_title(f"{p}, {c} model", fontsize=9)
            ax.grid(alpha=0.3, which="both")
            if b == 0:
                ax.set_ylabel("violation rate")
            if a == len(ps) - 1:
                ax.set_xlabel("dt [s]")
    axes[0][-1].legend(fontsize=8)
    fig.suptitle(f"Requirement broken (fraction of a {args.sweep_horizon:g} s episode), n = {args.n_robots}, "
                 f"γ = {args.gamma}", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main(argv: list[str] | None = None) -> list[dict]:
    argv = list(sys.argv[1:] if argv is None else argv)
    for i, a in enumerate(argv):          # a bare --ray (no address): a local Ray
        if a == "--ray" and (i + 1 == len(argv) or argv[i + 1].startswith("--")):
            argv.insert(i + 1, "local")
    args = _common.parse_dataclass(Args, argv, __doc__.splitlines()[0], types=TYPES,
                                   checks=(check_choices, check_sweep, check_policies)).resolved()
    return dt_sweep(args) if args.dt_sweep else benchmark(args)


if __name__ == "__main__":
    main()
