"""Speed of the env and the shield: dict API (raw vs each shield mode), the batched array path, MPE2.

All rates in one run, so ratios compare like with like on a noisy machine. Dict-API rows draw one
uniform random action per agent from its action box (seeded) and time ``step`` only; batched rows time
``SwarmVecEnv.step`` (E copies × n robots, shield included) on fixed random actions.

    python scripts/bench_speed.py --quick          # ~1 minute
    python scripts/bench_speed.py --json outputs/bench_speed.json
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np


@dataclass
class Args:
    """Command-line arguments."""

    sizes: list[int] = field(default_factory=lambda: [8, 100, 1000])
    """robot counts for the dict-API rows"""
    modes: list[str] = field(default_factory=lambda: ["raw", "off", "sampled", "continuous"])
    """``raw`` (no wrapper) and CCBFShield modes"""
    batch: list[int] = field(default_factory=lambda: [1, 64, 1024])
    """env copies E of the batched rows (n = 8 robots each)"""
    mpe: list[int] = field(default_factory=lambda: [3, 10, 30])
    """N of MPE2's simple_spread_v3 rows"""
    seconds: float = 3.0
    """timed budget per row"""
    quick: bool = False
    """shorter budget (1 s per row)"""
    json: str = ""
    """write the figures to this path"""
    seed: int = 0
    """seed of envs and actions"""


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        default = f.default_factory() if callable(f.default_factory) else f.default
        name = f"--{f.name.replace('_', '-')}"
        if isinstance(default, bool):
            p.add_argument(name, action="store_true")
        elif isinstance(default, list):
            p.add_argument(name, type=type(default[0]), nargs="+", default=default)
        else:
            p.add_argument(name, type=type(default), default=default)
    return Args(**vars(p.parse_args(argv)))


def dict_rate(make, seconds: float, seed: int) -> tuple[float, int]:
    """Env steps/s through the PettingZoo dict API under random actions; and the agent count."""
    env = make()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n = len(env.agents)
    bounds = {a: (env.action_space(a).low, env.action_space(a).high) for a in env.possible_agents}
    env.step({a: rng.uniform(*bounds[a]).astype(np.float32) for a in env.agents})  # warm-up (numba load)
    steps, timed = 0, 0.0
    while timed < seconds:
        if not env.agents:
            env.reset()
        actions = {a: rng.uniform(*bounds[a]).astype(np.float32) for a in env.agents}
        t0 = time.perf_counter()
        env.step(actions)
        timed += time.perf_counter() - t0
        steps += 1
    return steps / timed, n


def batched_rate(n_envs: int, shield: str, seconds: float, seed: int) -> tuple[float, int]:
    from agents.vec_env import SwarmVecEnv

    venv = SwarmVecEnv(n_envs=n_envs, shield=shield, n_robots=8, seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    a = rng.uniform(venv.action_space.low, venv.action_space.high, size=(venv.num_envs, 2))
    venv.step(a)
    steps, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        venv.step(a)
        steps += 1
    return steps / (time.perf_counter() - t0), venv.num_envs


def main(argv=None) -> list[dict]:
    args = parse_args(argv)
    secs = 1.0 if args.quick else args.seconds
    try:  # the baseline the figures were measured with; mpe2 >= 1.2 renamed it (pyproject pins < 1.2)
        from mpe2 import simple_spread_v3 as spread
    except ImportError:  # pragma: no cover - a newer mpe2 installed by hand
        from mpe2 import simple_spread_v4 as spread
    spread_name = spread.__name__.rsplit(".", 1)[-1]

    from ccbf_marl import CCBFShield
    from envs import swarm_comm_v0

    rows = []

    def add(kind, name, agents, rate):
        rows.append({"kind": kind, "name": name, "agents": agents, "env_steps_per_s": rate,
                     "agent_steps_per_s": rate * agents, "us_per_step": 1e6 / rate})
        print(f"{kind:<8}{name:<34}{agents:>7}{rate:>14,.0f}{rate * agents:>16,.0f}{1e6 / rate:>12,.1f}",
              flush=True)

    print(f"{'kind':<8}{'name':<34}{'agents':>7}{'env steps/s':>14}{'agent-steps/s':>16}{'µs/step':>12}")
    for n in args.sizes:
        for mode in args.modes:
            def make(n=n, mode=mode):
                env = swarm_comm_v0.parallel_env(n_robots=n, dt=0.02 if mode == "continuous" else 0.05)
                return env if mode == "raw" else CCBFShield(env, mode=mode)
            import warnings
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # continuous mode warns at large n·γ·dt; speed only here
                rate, agents = dict_rate(make, secs, args.seed)
            add("dict", f"swarm_comm_v0 n={n} {mode}", agents, rate)
    for E in args.batch:
        for shield in ("off", "sampled"):
            rate, agents = batched_rate(E, shield, secs, args.seed)
            add("batched", f"SwarmVecEnv E={E} n=8 {shield}", agents, rate)
    for N in args.mpe:
        rate, agents = dict_rate(lambda N=N: spread.parallel_env(N=N, continuous_actions=True),
                                 secs, args.seed)
        add("dict", f"mpe2 {spread_name} N={N}", agents, rate)

    def get(name):
        return next(r for r in rows if r["name"] == name)

    print("\nratios (same run):")
    for n in args.sizes:
        raw = get(f"swarm_comm_v0 n={n} raw")["env_steps_per_s"]
        for mode in args.modes[1:]:
            r = get(f"swarm_comm_v0 n={n} {mode}")["env_steps_per_s"]
            print(f"  n={n:<5} {mode:<10} shielded/raw steps/s = {r / raw:.2f}")
    if 10 in args.mpe and 8 in args.sizes:
        mpe = get(f"mpe2 {spread_name} N=10")["agent_steps_per_s"]
        shielded = get("swarm_comm_v0 n=8 sampled")["agent_steps_per_s"]
        print(f"  shielded n=8 (sampled) vs MPE2 N=10 agent-steps/s = {shielded / mpe:.1f}x (target >= 20x)")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps({"config": asdict(args), "rows": rows}, indent=2))
    return rows


if __name__ == "__main__":
    main()
