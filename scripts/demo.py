"""Demo: one go-to-goal episode with the CCBF shield and one without, same seed, side by side.

The swarm of ``swarm_comm_v0`` heads for a destination outside the base station's range. Unshielded
(``CCBFShield(mode="off")``: same consensus, estimates and logging, no filtering) every robot leaves the
base station's disc and the requirement breaks; shielded (``mode="sampled"``) the filter keeps the swarm
barrier ``B(x) ≥ 0`` at every step. Prints a summary table per run, writes a PNG (final swarm state of
each run, and ``B(t)`` of both) and, next to it, a JSON with the resolved configuration and the summaries.

    python scripts/demo.py                          # 8 robots, disk model, about 5 s
    python scripts/demo.py --comm-model probability --n-robots 20 --out outputs/prob.png
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import asdict, dataclass, fields
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
import numpy as np
from _common import field_type, nonneg_int, positive_float, positive_int

from agents import GoToGoal
from ccbf_marl import CCBFShield
from envs import swarm_comm_v0

RUNS = (("shielded", "sampled"), ("unshielded", "off"))


@dataclass
class Args:
    """Command-line arguments of the demo."""

    n_robots: int = 8
    """number of robots in the swarm"""
    comm_model: str = "disk"
    """base-station link model: ``disk`` (OR constraint, §V-A) or ``probability`` (§V-B)"""
    seed: int = 0
    """seed of ``env.reset`` (both runs use the same one)"""
    max_cycles: int = 400
    """steps per episode (dt = 0.05 s, so 400 steps are 20 s)"""
    gamma: float = 5.0
    """γ of the shield's condition"""
    k_l: float = 5.0
    """consensus gain k_L of eq. (15)"""
    out: str = "outputs/demo.png"
    """path of the PNG; the JSON of config and results is written next to it (same stem, ``.json``)"""


TYPES = {"n_robots": positive_int, "seed": nonneg_int, "max_cycles": positive_int, "gamma": positive_float,
         "k_l": positive_float}
CHOICES = {"comm_model": ("disk", "probability")}


def parse_args(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=field_type(f.name, f.default, TYPES),
                       choices=CHOICES.get(f.name), default=f.default, help=f"(default: {f.default})")
    return Args(**vars(p.parse_args(argv)))


def run_episode(args: Args, mode: str) -> dict:
    """One episode of GoToGoal under ``CCBFShield(mode=mode)``; returns summary, B(t) and the last frame."""
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=args.n_robots, comm_model=args.comm_model,
                                                max_cycles=args.max_cycles, render_mode="rgb_array"),
                     gamma=args.gamma, k_L=args.k_l, mode=mode)
    policy = GoToGoal(env)
    policy.reset(seed=args.seed)
    obs, infos = env.reset(seed=args.seed)
    first = env.possible_agents[0]
    barrier = [infos[first]["shield_barrier_true"]]
    t0 = time.perf_counter()
    steps = 0
    while env.agents:
        obs, _, _, _, infos = env.step(policy.act(obs))
        barrier.append(infos[first]["shield_barrier_true"])
        steps += 1
    elapsed = time.perf_counter() - t0
    episode = env.last_episode
    frame = env.render()
    env.close()
    summary = {
        "mode": mode,
        "steps": steps,
        "violation_steps": int(episode["violation_steps"]),
        "min_barrier": float(episode["min_barrier"]),
        "robots_at_goal": int(sum(info["at_goal"] for info in infos.values())),
        "robots_in_range": int(sum(info["in_range"] for info in infos.values())),
        "intervention_rate": float(episode["intervention_rate"]),
        "fallbacks": int(episode["fallbacks"]),
        "steps_per_s": steps / elapsed,
    }
    config = {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(env.unwrapped.config).items()}
    return {"summary": summary, "barrier": np.asarray(barrier), "frame": frame, "dt": env.unwrapped.dt,
            "env_config": config}


def print_table(results: dict[str, dict], n: int) -> None:
    cols = ("violation steps", "min B", "at goal", "in range", "interv. rate", "fallbacks", "steps/s")
    print(f"{'run':<12}" + "".join(f"{c:>16}" for c in cols))
    for name, r in results.items():
        s = r["summary"]
        cells = (f"{s['violation_steps']}/{s['steps']}", f"{s['min_barrier']:.3g}",
                 f"{s['robots_at_goal']}/{n}", f"{s['robots_in_range']}/{n}", f"{s['intervention_rate']:.3f}",
                 f"{s['fallbacks']}", f"{s['steps_per_s']:,.0f}")
        print(f"{name:<12}" + "".join(f"{c:>16}" for c in cells))


def plot(results: dict[str, dict], args: Args, path: Path) -> None:
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.8), gridspec_kw={"width_ratios": [1, 1, 1.4]})
    for ax, (name, r) in zip(axes[:2], results.items(), strict=True):
        s = r["summary"]
        ax.imshow(r["frame"])
        ax.set_title(f"{name} ({s['mode']}): final state\n{s['violation_steps']} violation steps, "
                     f"{s['robots_at_goal']} at goal, {s['robots_in_range']} in range", fontsize=10)
        ax.axis("off")
    ax = axes[2]
    for name, r in results.items():
        t = np.arange(len(r["barrier"])) * r["dt"]
        ax.plot(t, r["barrier"], label=f"{name} ({r['summary']['mode']})")
    ax.axhline(0.0, color="k", lw=0.8, ls="--")
    # symlog: B sits within ~1e-6 of 0 once the task pulls the swarm out; a linear axis hides the sign
    ax.set_yscale("symlog", linthresh=1e-7)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("B(x), true swarm barrier (symlog)")
    ax.set_title(f"B(t), n = {args.n_robots}, {args.comm_model} model, seed {args.seed}", fontsize=10)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=100, bbox_inches="tight")
    plt.close(fig)


def main(argv: list[str] | None = None) -> dict:
    """Run both episodes, print the table, write the PNG and the JSON; returns the JSON's content."""
    args = parse_args(argv)
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    results = {name: run_episode(args, mode) for name, mode in RUNS}
    print_table(results, args.n_robots)
    plot(results, args, out)
    record = {
        "args": asdict(args),
        "env_config": results["shielded"]["env_config"],
        "shield": {name: {"mode": mode, "gamma": args.gamma, "k_L": args.k_l} for name, mode in RUNS},
        "policy": "GoToGoal",
        "results": {name: r["summary"] for name, r in results.items()},
    }
    json_path = out.with_suffix(".json")
    json_path.write_text(json.dumps(record, indent=2, default=str) + "\n")
    print(f"wrote {out} and {json_path}")
    return record


if __name__ == "__main__":
    main(sys.argv[1:])
