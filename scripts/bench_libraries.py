"""Agent-steps/s of the shielded swarm through each library's env API, in one run (README, "Use it with …").

Every row steps the same task (``swarm_comm_v0``, 8 robots, the shield in ``sampled`` mode unless the row
says ``raw``) with uniform random actions from the action box, drawn outside the timer where the API
allows (TorchRL's ``rollout`` draws them from the spec, inside). Only the env side is timed: no policy,
no learner. Episode ends are included (each API resets the way it does: by hand for the dict env,
automatically in the vector envs, by ``"_reset"`` in TorchRL).

    python scripts/bench_libraries.py                 # ~1 minute
    python scripts/bench_libraries.py --seconds 1 --copies 32 --markdown outputs/libraries.md

The target of the MARL-libraries issue: the native TorchRL env (``agents.SwarmTorchRLEnv``) at ≥ 20× the
env-steps/s of TorchRL's ``PettingZooWrapper`` over the dict shield; both run in this one process, and
an env step is ``n`` agent-steps for both, so the ratio of the rows is the ratio asked for.
"""

from __future__ import annotations

import argparse
import time
import warnings
from collections.abc import Callable
from pathlib import Path

import _common  # noqa: F401  (first: it puts this checkout on sys.path)
import numpy as np
from _common import nonneg_int, positive_float, positive_int

TARGET_NATIVE_VS_WRAPPER = 20.0


def timed(step: Callable[[], int], seconds: float) -> float:
    """Agent-steps/s of ``step`` (which returns the agent-steps it made), after one warm-up call."""
    step()
    done, start = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - start) < seconds:
        done += step()
    return done / elapsed


def dict_stepper(env, seed: int) -> Callable[[], int]:
    rng = np.random.default_rng(seed)
    space = env.action_space(env.possible_agents[0])
    pool = rng.uniform(space.low, space.high, size=(64, len(env.possible_agents), 2))
    env.reset(seed=seed)
    k = [0]

    def step() -> int:
        if not env.agents:
            env.reset()
        a = pool[k[0] % len(pool)]
        k[0] += 1
        env.step({agent: a[i] for i, agent in enumerate(env.agents)})
        return len(env.possible_agents)
    return step


def vec_stepper(venv, slots: int, seed: int) -> Callable[[], int]:
    rng = np.random.default_rng(seed)
    low, high = venv.action_space.low, venv.action_space.high
    pool = rng.uniform(low, high, size=(16, slots, *venv.action_space.shape)).astype(np.float32)
    venv.reset()
    k = [0]

    def step() -> int:
        venv.step(pool[k[0] % len(pool)])
        k[0] += 1
        return slots
    return step


def gym_stepper(env, n: int, seed: int) -> Callable[[], int]:
    rng = np.random.default_rng(seed)
    pool = rng.uniform(env.action_space.low, env.action_space.high, size=(64, *env.action_space.shape))
    env.reset(seed=seed)
    k = [0]

    def step() -> int:
        _, _, term, trunc, _ = env.step(pool[k[0] % len(pool)])
        k[0] += 1
        if term or trunc:
            env.reset()
        return n
    return step


def rllib_stepper(env, n: int, seed: int) -> Callable[[], int]:
    """RLlib's MultiAgentEnv API: dict actions, ``"__all__"`` in the truncation dict."""
    rng = np.random.default_rng(seed)
    agents = [f"robot_{i}" for i in range(n)]
    space = env.get_action_space(agents[0])
    pool = rng.uniform(space.low, space.high, size=(64, n, 2))
    env.reset(seed=seed)
    k = [0]

    def step() -> int:
        a = pool[k[0] % len(pool)]
        k[0] += 1
        _, _, term, trunc, _ = env.step({agent: a[i] for i, agent in enumerate(agents)})
        if term["__all__"] or trunc["__all__"]:
            env.reset()
        return n
    return step


def rollout_stepper(env, agents_per_step: int, steps: int) -> Callable[[], int]:
    def step() -> int:
        env.rollout(steps, break_when_any_done=False)
        return steps * agents_per_step
    return step


def rows(seconds: float, copies: int, n: int, seed: int) -> list[dict]:
    import gymnasium
    import torch

    import ccbf_marl  # noqa: F401  (registers ccbf_marl/SwarmComm-v0)
    from agents import SwarmVecEnv
    from ccbf_marl import CCBFShield
    from envs import swarm_comm_v0

    torch.set_num_threads(1)

    def shielded():
        return CCBFShield(swarm_comm_v0.parallel_env(n_robots=n), mode="sampled")

    out = []

    def add(library: str, api: str, size: str, make: Callable[[], Callable[[], int]]) -> None:
        try:
            stepper = make()
        except ImportError as e:
            out.append({"library": library, "api": api, "size": size, "agent_steps_s": None,
                        "note": f"not installed ({e.name})"})
            return
        out.append({"library": library, "api": api, "size": size, "agent_steps_s": timed(stepper, seconds)})
        print(f"  {library:<34} {api:<46} {size:>8} {out[-1]['agent_steps_s']:>12,.0f} agent-steps/s",
              flush=True)

    add("PettingZoo (raw env, no shield)", "swarm_comm_v0.parallel_env", f"1 × {n}",
        lambda: dict_stepper(swarm_comm_v0.parallel_env(n_robots=n), seed))
    add("PettingZoo", "CCBFShield(parallel_env)", f"1 × {n}", lambda: dict_stepper(shielded(), seed))
    add("Gymnasium (centralised view)", 'gymnasium.make("ccbf_marl/SwarmComm-v0")', f"1 × {n}",
        lambda: gym_stepper(gymnasium.make("ccbf_marl/SwarmComm-v0", shield="sampled", n_robots=n), n, seed))

    def supersuit():
        import supersuit as ss
        venv = ss.concat_vec_envs_v1(ss.pettingzoo_env_to_vec_env_v1(shielded()), 8, num_cpus=0,
                                     base_class="stable_baselines3")
        venv.venv.reset(seed=seed)
        return vec_stepper(venv, 8 * n, seed)
    add("SuperSuit + SB3 VecEnv", "concat_vec_envs_v1(…, 8)", f"8 × {n}", supersuit)
    add("SB3 VecEnv (batched core)", "agents.SwarmVecEnv", f"{copies} × {n}",
        lambda: vec_stepper(SwarmVecEnv(copies, shield="sampled", seed=seed, n_robots=n), copies * n, seed))

    def wrapper():
        from torchrl.envs.libs.pettingzoo import PettingZooWrapper
        env = PettingZooWrapper(shielded())
        env.set_seed(seed)
        return rollout_stepper(env, n, 100)
    add("TorchRL", "PettingZooWrapper(CCBFShield(…))", f"1 × {n}", wrapper)

    def rllib():
        from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
        return rllib_stepper(ParallelPettingZooEnv(shielded()), n, seed)
    add("RLlib (env API, no sampler)", "ParallelPettingZooEnv(CCBFShield(…))", f"1 × {n}", rllib)

    def native():
        from agents import SwarmTorchRLEnv
        env = SwarmTorchRLEnv(copies, shield="sampled", seed=seed, n_robots=n)
        return rollout_stepper(env, copies * n, 50)
    add("TorchRL (native)", "agents.SwarmTorchRLEnv", f"{copies} × {n}", native)
    return out


def markdown(table: list[dict], ratio: float | None) -> str:
    base = next(r["agent_steps_s"] for r in table if r["api"] == "CCBFShield(parallel_env)")
    lines = ["| library | env API | copies × robots | agent-steps/s | × shielded dict env |",
             "|---|---|---:|---:|---:|"]
    for r in table:
        rate = r["agent_steps_s"]
        cells = (f"{rate:,.0f}", f"{rate / base:.2f}") if rate else (r["note"], "—")
        lines.append(f"| {r['library']} | `{r['api']}` | {r['size']} | {cells[0]} | {cells[1]} |")
    if ratio is not None:
        lines.append("")
        lines.append(f"Native TorchRL env / `PettingZooWrapper`: **{ratio:.0f}×** (target ≥ "
                     f"{TARGET_NATIVE_VS_WRAPPER:.0f}×).")
    return "\n".join(lines)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seconds", type=positive_float, default=3.0, help="timed seconds per row (default 3)")
    p.add_argument("--copies", type=positive_int, default=64, help="copies of the batched rows (default 64)")
    p.add_argument("--n-robots", type=positive_int, default=8)
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--markdown", type=Path, help="also write the table to this file")
    args = p.parse_args(argv)
    print(f"agent-steps/s through each library ({args.n_robots} robots, shield sampled, "
          f"{args.seconds:g} s per row):")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")          # TorchRL's PettingZoo version note, SB3's render_mode note
        table = rows(args.seconds, args.copies, args.n_robots, args.seed)
    rate = {r["api"]: r["agent_steps_s"] for r in table}
    native, wrapped = rate.get("agents.SwarmTorchRLEnv"), rate.get("PettingZooWrapper(CCBFShield(…))")
    ratio = native / wrapped if native and wrapped else None
    text = markdown(table, ratio)
    print()
    print(text)
    if args.markdown:
        args.markdown.parent.mkdir(parents=True, exist_ok=True)
        args.markdown.write_text(text + "\n")
    return {"rows": table, "native_vs_wrapper": ratio,
            "target_met": None if ratio is None else ratio >= TARGET_NATIVE_VS_WRAPPER}


if __name__ == "__main__":
    main()
