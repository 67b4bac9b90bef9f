"""Train small, deploy large: the same policies evaluated at growing swarm sizes, with the shield.

The observation is local and of fixed size (own pose, goal and base offsets, k nearest neighbours, the
shield's fields), so a policy trained at n = 8 runs unchanged at any n. For every ``--sizes`` n and every
``--policies`` entry this runs ``--episodes`` episodes (seeds ``seed, seed+1, …``) through the dict API
of the shielded env (``scripts/evaluate.py``'s loop), with the env's defaults otherwise: the robots start
in the same disc about the base whatever n, so the swarm gets denser as it grows. Prints a markdown
table (success, return, violation steps, intervention rate per policy and n) and writes ``--json``.

    python scripts/scaling.py                                       # goto and ppo at n = 8 … 1024
    python scripts/scaling.py --policies goto ppo:outputs/ppo/model.zip --sizes 8 64 --episodes 2
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import _common  # noqa: F401  (first: it puts this checkout on sys.path)
import numpy as np
from _common import (
    count_guarantee_warnings,
    make_env,
    make_policy,
    nonneg_int,
    parse_dataclass,
    policy_error,
    positive_int,
    run_episode,
    save_json,
)

from agents.training import COMM_MODELS, SHIELD_MODES

METRICS = ("success_rate", "mean_return", "violation_steps", "intervention_rate", "fallbacks")


@dataclass
class Args:
    """Command-line arguments of the scaling evaluation."""

    policies: list[str] = field(default_factory=lambda: ["goto", "ppo"])
    """policies (``goto``, ``ppo``, ``ppo:PATH``, …; as scripts/evaluate.py's --policy)"""
    sizes: list[int] = field(default_factory=lambda: [8, 32, 128, 512, 1024])
    """swarm sizes n"""
    comm_model: str = "disk"
    """base-station link model: ``disk`` or ``probability``"""
    shield: str = "sampled"
    """the shield's mode"""
    episodes: int = 3
    """episodes per policy and size (seeds seed, seed+1, …)"""
    seed: int = 1000
    """seed of the first episode"""
    json: str = ""
    """path of the JSON result (empty: no file)"""


TYPES = {"sizes": positive_int, "episodes": positive_int, "seed": nonneg_int}


def check_policies(args: Args) -> str | None:
    return policy_error("--policies", args.policies)


def evaluate(args: Args, policy: str, n: int) -> dict:
    counter = [0]
    with count_guarantee_warnings(counter):
        env = make_env(args.shield, n_robots=n, comm_model=args.comm_model)
        pol = make_policy(policy, env)
        t0 = time.perf_counter()
        eps = [run_episode(env, pol, args.seed + e) for e in range(args.episodes)]
    row = {"policy": policy, "n_robots": n, "episodes": args.episodes, "guarantee_warnings": counter[0],
           "seconds": time.perf_counter() - t0}
    for m in METRICS:
        values = [float(getattr(ep, m)) for ep in eps]
        row[m] = float(np.sum(values)) if m in ("violation_steps", "fallbacks") else float(np.mean(values))
    return row


def markdown(rows: list[dict]) -> str:
    lines = ["| policy | n | success | return | violation steps | intervention rate | fallbacks |",
             "|---|---:|---:|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r['policy']} | {r['n_robots']} | {r['success_rate']:.3f} | "
                     f"{r['mean_return']:.3f} | "
                     f"{r['violation_steps']:.0f} | {r['intervention_rate']:.3f} | {r['fallbacks']:.0f} |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> list[dict]:
    args = parse_dataclass(Args, argv, __doc__.splitlines()[0], types=TYPES, checks=(check_policies,),
                           choices={"comm_model": COMM_MODELS, "shield": SHIELD_MODES})
    rows = [evaluate(args, p, n) for n in args.sizes for p in args.policies]
    print(f"{args.episodes} episodes per row from seed {args.seed}, shield {args.shield}, "
          f"comm model {args.comm_model}\n")
    print(markdown(rows))
    if args.json:
        save_json(Path(args.json), {"rows": rows, "config": asdict(args)})
    return rows


if __name__ == "__main__":
    main()
