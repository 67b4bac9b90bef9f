"""Speed of ``swarm_comm_v0`` against MPE2's ``simple_spread_v3`` (N = 10), both through the dict API.

Every step draws one uniform random action per live agent from its action-space box with a seeded
numpy generator (``rng.uniform(low, high)``, float32), then calls ``parallel_env.step``; episodes that end
are reset. Only ``step`` is timed (action sampling and resets are not). Prints env steps/s and
agent-steps/s (= env steps/s × agents) and the ratio to MPE2.

    python scripts/bench_env.py            # about 30 s
    python scripts/bench_env.py --seconds 0.5
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass, field, fields

import numpy as np


@dataclass
class Args:
    """Command-line arguments."""

    sizes: list[int] = field(default_factory=lambda: [8, 100, 1000])
    """robot counts of ``swarm_comm_v0`` to measure"""
    mpe_n: int = 10
    """N of MPE2's ``simple_spread_v3``"""
    seconds: float = 4.0
    """wall-clock budget of timed steps per measurement"""
    max_cycles: int = 400
    """episode length of both envs (episodes are reset when they end)"""
    seed: int = 0
    """seed of the envs and of the action generator"""


def parse_args() -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        default = f.default_factory() if callable(f.default_factory) else f.default
        if isinstance(default, list):
            p.add_argument(f"--{f.name.replace('_', '-')}", type=int, nargs="+", default=default)
        else:
            p.add_argument(f"--{f.name.replace('_', '-')}", type=type(default), default=default)
    return Args(**vars(p.parse_args()))


def measure(make: Callable[[], object], seconds: float, seed: int) -> tuple[float, int]:
    """Env steps per second of ``make()`` under random actions, and its number of agents."""
    env = make()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n_agents = len(env.agents)
    bounds = {a: (env.action_space(a).low, env.action_space(a).high) for a in env.possible_agents}
    steps, timed = 0, 0.0
    while timed < seconds:
        if not env.agents:
            env.reset()
        actions = {a: rng.uniform(*bounds[a]).astype(np.float32) for a in env.agents}
        t0 = time.perf_counter()
        env.step(actions)
        timed += time.perf_counter() - t0
        steps += 1
    env.close()
    return steps / timed, n_agents


def main(args: Args) -> None:
    from mpe2 import simple_spread_v3

    from envs import swarm_comm_v0

    rows = []
    for n in args.sizes:
        rate, agents = measure(lambda n=n: swarm_comm_v0.parallel_env(n_robots=n, max_cycles=args.max_cycles),
                               args.seconds, args.seed)
        rows.append((f"swarm_comm_v0 n={n}", agents, rate))
    mpe_rate, mpe_agents = measure(
        lambda: simple_spread_v3.parallel_env(N=args.mpe_n, continuous_actions=True,
                                              max_cycles=args.max_cycles),
        args.seconds, args.seed)
    rows.append((f"mpe2 simple_spread_v3 N={args.mpe_n}", mpe_agents, mpe_rate))
    mpe_agent_rate = mpe_rate * mpe_agents
    print(f"{'env':<32}{'agents':>7}{'env steps/s':>14}{'agent-steps/s':>16}{'vs MPE2 (agent-steps)':>24}")
    for name, agents, rate in rows:
        print(f"{name:<32}{agents:>7}{rate:>14,.0f}{rate * agents:>16,.0f}"
              f"{rate * agents / mpe_agent_rate:>23.2f}x")


if __name__ == "__main__":
    main(parse_args())
