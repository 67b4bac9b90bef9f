"""Fault matrix: does the sampled shield keep the requirement through robot failures and noisy messages?

Every trial is one shielded episode, judged from the true poses (``env.unwrapped.requirement_met()``):

* ``single``: each robot fails at each of ``--fail-steps``, under each policy, for each seed;
* ``double``: ``--doubles`` random pairs (seeded), the first failure in [30, 350), the second 0–40 steps
  later;
* ``delayed``: each robot fails at 150 or 350 with delayed messages (``--delays``), with and without
  one-sided link drops (p = 0.3), adversarial policy, first seed only;
* ``noise``: each ``--noise-levels`` σ of ``message_noise``, each comm model, each policy, each seed;
* ``delay``: each ``--delays`` message delay alone (no failure), each comm model, each policy, each seed;
* ``swap``: GoToGoal, seeds 0–9: once a single robot is in range, it swaps poses with the farthest robot
  (``env.unwrapped.poses = …``, mid-episode), and the episode goes on.

A failure trial counts as *recoverable* when, right after each failure, some live robot is in range: then
the shield must keep the requirement. When the last robots in range fail, no shield can restore it at
once (the shield warns, README, Reliability); those trials are counted apart.

    python scripts/fault_matrix.py                 # 192 single + 200 double + 64 delayed + 48 noise, ~5 min
    python scripts/fault_matrix.py --quick         # a smaller matrix, ~40 s
    python scripts/fault_matrix.py --graph knn_connected

Writes ``fault_matrix.json`` (every trial and the summary rows), ``fault_matrix.md`` and ``config.json``
to ``--out``.
"""

from __future__ import annotations

import sys
import time
import warnings
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts._common import (
    int_at_least,
    nonneg_int,
    parse_dataclass,
    positive_float,
    positive_int,
    save_json,
)

GROUPS = ("single", "double", "delayed", "noise", "delay", "swap")


@dataclass
class Args:
    """Command-line arguments."""

    groups: list[str] = field(default_factory=lambda: list(GROUPS))
    """which parts of the matrix to run"""
    seeds: int = 3
    """seeds per case (0 … seeds − 1)"""
    n_robots: int = 8
    """swarm size"""
    steps: int = 500
    """episode length"""
    fail_steps: list[int] = field(default_factory=lambda: [50, 150, 250, 350])
    """failure steps of the single-failure trials"""
    doubles: int = 200
    """number of double-failure trials"""
    delays: list[int] = field(default_factory=lambda: [2, 5])
    """message_delay (steps) of the delayed trials"""
    noise_levels: list[float] = field(default_factory=lambda: [1e-5, 1e-4, 1e-3, 1e-2])
    """message_noise σ of the noise trials"""
    graph: str = "knn"
    """the env's communication graph ('knn' or 'knn_connected')"""
    first_seed: int = 0
    """seed of the double-failure draw"""
    quick: bool = False
    """a smaller matrix: 1 seed, failure steps 150 and 350, 40 doubles, delay 5, noise 1e-4 and 1e-2"""
    out: str = "outputs/fault_matrix"
    """output directory"""


TYPES = {"seeds": positive_int, "n_robots": int_at_least(2), "steps": positive_int, "fail_steps": nonneg_int,
         "doubles": nonneg_int, "delays": positive_int, "noise_levels": positive_float,
         "first_seed": nonneg_int}
CHOICES = {"groups": GROUPS, "graph": ("knn", "knn_connected")}


def _check_steps(a: Args) -> str | None:
    late = [s for s in a.fail_steps if s >= a.steps]
    if "single" in a.groups and late:
        return f"argument --fail-steps: every step must be < --steps {a.steps}, got {late}"
    if ("double" in a.groups or "delayed" in a.groups) and a.steps < 360:
        return f"argument --steps: the double and delayed failures need --steps >= 360, got {a.steps}"
    return None


def _check_noise(a: Args) -> str | None:
    """Every noise level must be one the shield can carry for both comm models (a ConfigError otherwise)."""
    if "noise" not in a.groups:
        return None
    from ccbf_marl import CCBFShield, ConfigError
    from envs import swarm_comm_v0

    for sigma in a.noise_levels:
        for model in ("disk", "probability"):
            try:
                CCBFShield(swarm_comm_v0.parallel_env(n_robots=a.n_robots, comm_model=model,
                                                      message_noise=sigma))
            except ConfigError as err:
                return f"argument --noise-levels: {sigma:g} is refused for comm_model={model!r}: {err}"
    return None


def _swap_last_in_range(base) -> bool:
    """Swap the poses of the only robot in range with the farthest robot's; False if not one in range."""
    d = np.hypot(*(base.poses[:, :2] - base.base_station).T)
    inside = np.flatnonzero(d <= base.comm_radius)
    if len(inside) != 1:
        return False
    p = base.poses.copy()
    i, j = int(inside[0]), int(np.argmax(d))
    p[[i, j]] = p[[j, i]]
    base.poses = p
    return True


def episode(policy: str, seed: int, steps: int, fail: dict | None = None, swap: bool = False,
            **env_kw) -> dict:
    """One shielded episode; returns the broken steps, whether a live robot was in range right after
    every failure, the fallbacks and the success (robots at the goal at the end). ``swap``: the swap of
    the ``swap`` group, once (from step 100 on)."""
    from agents import AdversarialPolicy, GoToGoal
    from ccbf_marl import CCBFShield
    from envs import swarm_comm_v0

    env = CCBFShield(swarm_comm_v0.parallel_env(max_cycles=steps, failures=fail, **env_kw))
    pol = (GoToGoal if policy == "goto" else AdversarialPolicy)(env)
    pol.reset(seed)
    obs, _ = env.reset(seed=seed)
    base = env.unwrapped
    at = set((fail or {}).values())
    broken, recoverable = 0, True
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")      # the shield's warnings are counted in its summary instead
        while env.agents:
            if swap and env._t >= 100 and _swap_last_in_range(base):
                swap = False
            obs, _, _, _, infos = env.step(pol.act(obs))
            if env._t - 1 in at:             # the step right after a failure
                live = ~base.failed
                d = np.hypot(*(base.poses[:, :2] - base.base_station).T)
                if base.config.comm_model == "disk":
                    recoverable &= bool((d[live] <= base.comm_radius).any())
                else:
                    recoverable &= base.requirement_met()
            broken += not base.requirement_met()
    summary = env.stats.summary()
    recoverable &= not swap                  # a swap group trial that never swapped does not count
    return {"broken": broken, "recoverable": recoverable, "fallbacks": summary["fallbacks"],
            "holds": summary["holds"], "success": float(np.mean([i["at_goal"] for i in infos.values()]))}


def cases(args: Args) -> list[dict]:
    """The trials of the requested groups, as keyword dicts of :func:`episode` plus a group name."""
    out = []
    pols = ("goto", "adversarial")
    seeds = range(args.seeds)
    if "single" in args.groups:
        out += [dict(group="single", policy=p, seed=s, fail={f"robot_{r}": t})
                for r in range(args.n_robots) for t in args.fail_steps for p in pols for s in seeds]
    if "double" in args.groups:
        rng = np.random.default_rng(args.first_seed)
        for k in range(args.doubles):
            a, b = (int(i) for i in rng.choice(args.n_robots, 2, replace=False))
            t = int(rng.integers(30, min(350, args.steps - 41)))
            out.append(dict(group="double", policy=pols[k % 2], seed=int(rng.integers(0, 5)),
                            fail={f"robot_{a}": t, f"robot_{b}": t + int(rng.integers(0, 41))}))
    if "delayed" in args.groups:
        out += [dict(group=f"delayed {a} steps" + (", drops 0.3" if p else ""), policy="adversarial", seed=0,
                     fail={f"robot_{r}": t}, message_delay=a, link_drop=p, link_drop_mode="one_sided")
                for a in args.delays for p in (0.0, 0.3) for r in range(args.n_robots) for t in (150, 350)]
    if "delay" in args.groups:
        out += [dict(group=f"delay {a} steps {m}", policy=p, seed=s, message_delay=a, comm_model=m)
                for a in args.delays for m in ("disk", "probability") for p in pols for s in seeds]
    if "swap" in args.groups:
        out += [dict(group="swap", policy="goto", seed=s, swap=True) for s in range(10)]
    if "noise" in args.groups:
        out += [dict(group=f"noise {sigma:g} {m}", policy=p, seed=s, message_noise=sigma, comm_model=m)
                for sigma in args.noise_levels for m in ("disk", "probability") for p in pols for s in seeds]
    return out


def summarise(trials: list[dict]) -> list[dict]:
    rows = []
    for group in dict.fromkeys(t["group"] for t in trials):
        ts = [t for t in trials if t["group"] == group]
        rec = [t for t in ts if t["recoverable"]]
        rows.append({"group": group, "trials": len(ts), "broken": sum(t["broken"] > 0 for t in ts),
                     "recoverable": len(rec), "recoverable_broken": sum(t["broken"] > 0 for t in rec),
                     "broken_steps": int(sum(t["broken"] for t in ts)),
                     "fallbacks": int(sum(t["fallbacks"] for t in ts)),
                     "success": float(np.mean([t["success"] for t in ts]))})
    return rows


def table(rows: list[dict]) -> str:
    lines = ["| trials | n | broken | recoverable (a live robot in range after each failure; swapped) | "
             "of those broken | broken steps | fallbacks | success |",
             "|---|---:|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['group']} | {r['trials']} | {r['broken']} | {r['recoverable']} | "
                     f"{r['recoverable_broken']} | {r['broken_steps']} | {r['fallbacks']} | "
                     f"{r['success']:.2f} |")
    return "\n".join(lines)


def main(argv=None) -> dict:
    args = parse_dataclass(Args, argv, __doc__, choices=CHOICES, types=TYPES,
                           checks=(_check_steps, _check_noise))
    if args.quick:
        args.seeds, args.fail_steps, args.doubles, args.noise_levels = 1, [150, 350], 40, [1e-4, 1e-2]
        args.delays = [5]
    t0 = time.perf_counter()
    trials = []
    for c in cases(args):
        kw = {k: v for k, v in c.items() if k not in ("group", "policy", "seed")}
        kw.setdefault("swap", False)
        res = episode(c["policy"], c["seed"], args.steps, n_robots=args.n_robots, graph=args.graph, **kw)
        trials.append({**c, **res})
    rows = summarise(trials)
    text = table(rows)
    print(text)
    print(f"({len(trials)} trials in {time.perf_counter() - t0:.0f} s, graph={args.graph!r})")
    out = Path(args.out)
    save_json(out / "fault_matrix.json", {"rows": rows, "trials": trials, "config": asdict(args)})
    save_json(out / "config.json", asdict(args))
    (out / "fault_matrix.md").write_text(text + "\n")
    return {"rows": rows, "trials": trials}


if __name__ == "__main__":
    main()
