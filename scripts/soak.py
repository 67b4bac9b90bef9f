"""Soak test: one long shielded episode with random link faults; the invariants and memory over time.

Checks, over ``--steps`` steps (default 10⁵): the sum invariant ``|Σy − Σφ|`` (absolute, and relative
to the largest ``Σ|φ|`` of the run: near the boundary ``Σφ`` itself shrinks to the margin, so relative
to the current value would measure nothing), the requirement at every step, that the last robot in
the disc is never rounded out (disk model: the deepest robot's depth ``r² − d²`` stays > 0),
fallbacks, and the process's resident memory at 10 checkpoints (the violation log is capped by
``--log-rows``, so memory must be flat once the cap is reached).

    python scripts/soak.py                      # 10⁵ steps, about a minute
    python scripts/soak.py --steps 2000 --json outputs/soak.json
"""

from __future__ import annotations

import json
import resource
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from scripts._common import float_in, nonneg_int, parse_dataclass, positive_int


@dataclass
class Args:
    """Command-line arguments."""

    steps: int = 100_000
    """episode length (one episode, no reset)"""
    n_robots: int = 8
    """swarm size"""
    comm_model: str = "disk"
    """'disk' or 'probability'"""
    link_drop: float = 0.3
    """per-step link drop probability"""
    link_drop_mode: str = "one_sided"
    """'symmetric' or 'one_sided' (the handshake makes both safe)"""
    seed: int = 0
    """env and policy seed"""
    log_rows: int = 20_000
    """cap of the shield's violation log (rows)"""
    json: str = ""
    """write the figures here"""


TYPES = {"steps": positive_int, "n_robots": positive_int, "link_drop": float_in(0.0, 1.0, high_open=True),
         "seed": nonneg_int, "log_rows": positive_int}
CHOICES = {"comm_model": ("disk", "probability"), "link_drop_mode": ("symmetric", "one_sided")}


def main(argv=None) -> dict:
    args = parse_dataclass(Args, argv, __doc__, choices=CHOICES, types=TYPES)
    from agents import GoToGoal
    from ccbf_marl import CCBFShield
    from envs import swarm_comm_v0

    env = CCBFShield(swarm_comm_v0.parallel_env(
        n_robots=args.n_robots, comm_model=args.comm_model, max_cycles=args.steps, link_drop=args.link_drop,
        link_drop_mode=args.link_drop_mode))
    policy = GoToGoal(env)  # drives the swarm to the boundary of the safe set and keeps it there
    policy.reset(args.seed)
    obs, _ = env.reset(seed=args.seed)
    env.log.max_rows = args.log_rows
    base = env.unwrapped
    r2 = base.comm_radius**2
    checkpoints, max_err, scale, min_depth, broken = [], 0.0, 0.0, np.inf, 0
    t0 = time.perf_counter()
    every = max(args.steps // 10, 1)
    step = 0
    while env.agents:
        obs, _, _, _, _infos = env.step(policy.act(obs))
        step += 1
        phi = env.barrier.phi(base.poses)
        max_err = max(max_err, abs(env.core.y.sum() - phi.sum()))
        scale = max(scale, float(np.abs(phi).sum()))
        d2 = np.sum((base.poses[:, :2] - base.base_station) ** 2, axis=1)
        min_depth = min(min_depth, r2 - d2.min())
        broken += not base.requirement_met()
        if step % every == 0:
            checkpoints.append(_rss_bytes())
    elapsed = time.perf_counter() - t0
    summary = env.last_episode
    mem = np.array(checkpoints, dtype=float)
    out = {
        "config": asdict(args), "steps": step, "steps_per_s": step / elapsed,
        "max_abs_sum_error": max_err, "max_relative_sum_error": max_err / max(scale, 1e-300),
        "min_depth_of_deepest_robot": float(min_depth) if args.comm_model == "disk" else None,
        "requirement_broken_steps": broken, "fallbacks": summary["fallbacks"],
        "links_lost": summary["links_lost"], "rss_bytes": mem.tolist(), "log_rows": env.log.rows,
        "memory_growth_bytes": float(mem[-1] - mem[len(mem) // 2]) if mem.size > 1 else 0.0,
    }
    print(f"steps                       {step:,} ({out['steps_per_s']:,.0f} steps/s)")
    print(f"max |Σy − Σφ|               {max_err:.2e} absolute, {out['max_relative_sum_error']:.2e} relative "
          "to max Σ|φ| (target ≤ 1e-9)")
    if args.comm_model == "disk":
        print(f"deepest robot's r² − d²     min {min_depth:.3e} m²   (> 0: never rounded out of the disc)")
    print(f"requirement broken          {broken} steps; fallbacks {summary['fallbacks']}; "
          f"links lost {summary['links_lost']:,}")
    print(f"resident memory             {mem.min() / 1e6:.1f}–{mem.max() / 1e6:.1f} MB over the run; "
          f"growth over the second half {out['memory_growth_bytes'] / 1e3:+.0f} kB; "
          f"log rows {env.log.rows:,}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(out, indent=2))
    return out


def _rss_bytes() -> int:
    """Current resident set size (Linux /proc; the peak from getrusage elsewhere)."""
    try:
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * resource.getpagesize()
    except OSError:  # pragma: no cover - non-Linux
        return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


if __name__ == "__main__":
    main()
