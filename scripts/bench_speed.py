"""Speed of the env and the shield: dict API (raw, each shield mode and solver), the array path, batched
copies, the filter vs a per-robot OSQP loop, MPE2, and SB3 PPO rollouts with and without the shield.

All rates come from one run, so ratios compare like with like on a noisy machine.

* ``dict`` rows: ``swarm_comm_v0`` through the PettingZoo dict API, raw (no wrapper) or wrapped in
  ``CCBFShield`` (``off``, ``sampled``, ``continuous``; ``continuous-osqp`` is continuous mode with
  ``solver="osqp"``). One uniform random action per agent from its box (seeded, drawn outside the
  timer); only ``step`` is timed (episode resets are not). Continuous modes run at ``dt = 0.02`` (their
  guarantee needs a small ``n·γ·dt``), the others at the env's 0.05. MPE2's ``simple_spread`` rows
  are timed the same way.
* ``array`` rows: ``SwarmVecEnv(n_envs=E, n_robots=n, shield=...).step`` (E copies × n robots as arrays,
  shield included), fresh random actions drawn outside the timer. E = 1 is the "array path" the dict
  path is compared with; E > 1 are the batched rows.
* ``filter`` rows: one ``SafetyFilter`` call for all n robots (the shield's filter) next to the
  per-robot OSQP loop of ``scripts/bench_filter.py`` on the same inputs (robot-solves/s).
* ``ppo`` rows: SB3 ``PPO("MlpPolicy")`` on ``VecMonitor(SwarmVecEnv(E copies × 8 robots))`` with the
  shield ``off`` and ``sampled`` (the default backend), ``sampled-numpy`` (the numpy backend), and on a
  zero-cost VecEnv with the same spaces, slot count and episode ends (preallocated zeros): SB3's own
  ceiling. Rollout slot-steps/s and the iteration (rollout + train) time; the shield's own time is its
  ``ShieldCore.decide/observe/features/reset_rows`` calls, timed in place.
  The four models run interleaved, one iteration each per round, the first round discarded; the two
  iteration-time targets are medians of the per-round ratios, each iteration its rollout plus the
  round's mean update time (SB3's update is the same work for the four models).
* The MPE2 ratio target (shielded dict env at n = 10 / MPE2 at N = 10) comes from **interleaved
  pairs**: both sides stepped in turn, ``--pair-rounds`` rounds of ``seconds / rounds`` each, the median
  of the per-round ratios. The rows above are minutes apart, and this machine's speed drifts by up to 2×
  between minutes.

    python scripts/bench_speed.py --quick          # ~1.5 minutes
    python scripts/bench_speed.py --json outputs/bench_speed.json --plot   # docs/figures/bench_speed.png
"""

from __future__ import annotations

import argparse
import time
import warnings
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import _common  # first: it puts this checkout on sys.path
import bench_filter
import numpy as np
from _common import field_type, int_at_least, nonneg_int, positive_float, positive_int

# Targets of the performance issue (ratios from rows of one run).
TARGET_VS_MPE = 20.0           # × MPE2 simple_spread N = 10, agent-steps/s, shielded dict env at n = 10
TARGET_BATCHED = 3e6           # agent-steps/s, SwarmVecEnv 1024 × 8, shield on
TARGET_STEP_US = 1000.0        # µs per shielded step at n = 1000, one env (array path)
TARGET_SHIELD_SHARE = 0.05     # shield time / PPO iteration time
TARGET_PPO_SHIELDED = 0.95     # PPO iteration time unshielded / shielded (E = 64 × 8)
TARGET_PPO_NUMPY = 1.3         # PPO iteration time, numpy backend / numba backend (shielded)
TARGET_COMPILED_LINES = 800    # lines of the numba modules in all (docs/design.md §4)
# retired (issue 15): dict path within 2× of the array path at n = 1000 (the per-agent dict floor alone
# exceeds it) and rollouts ≥ 0.9 of SB3's zero-cost ceiling (SB3's own loop dominates)
COMPILED_MODULES = ("ccbf_marl/kernels.py", "ccbf_marl/consensus_kernels.py",
                    "envs/swarm_comm/graph_kernels.py", "envs/swarm_comm/world_kernels.py")
TARGET_FILTER = 10e6           # SafetyFilter robot-solves/s at n >= 1000 (sampled)
TARGET_EXACT = 1e-9            # max |u_closed_form − u_OSQP| at n >= 1000 (continuous mode)

DEFAULT_PLOT = "docs/figures/bench_speed.png"


@dataclass
class Args:
    """Command-line arguments."""

    sizes: list[int] = field(default_factory=lambda: [8, 10, 100, 1000, 10000])
    """robot counts of the dict-API rows"""
    modes: list[str] = field(
        default_factory=lambda: ["raw", "off", "sampled", "continuous", "continuous-osqp"])
    """``raw`` (no wrapper) and CCBFShield modes; ``continuous-osqp`` = continuous with solver="osqp\""""
    large: int = 10000
    """from this n on only ``large_modes`` run (time budget)"""
    large_modes: list[str] = field(default_factory=lambda: ["raw", "sampled"])
    """the modes of the dict rows at n ≥ ``large``"""
    array_sizes: list[int] = field(default_factory=lambda: [8, 100, 1000])
    """robot counts n of the array-path rows (one env, shield sampled)"""
    batch: list[int] = field(default_factory=lambda: [1, 64, 1024])
    """env copies E of the batched rows (n = 8 robots each, shield off and sampled)"""
    filter_sizes: list[int] = field(default_factory=lambda: [8, 1000])
    """n of the SafetyFilter vs per-robot OSQP loop rows"""
    mpe: list[int] = field(default_factory=lambda: [3, 10, 30])
    """N of MPE2's simple_spread rows"""
    ppo: bool = True
    """run the SB3 PPO section (``--no-ppo`` skips it)"""
    ppo_envs: int = 64
    """env copies E of the PPO section (× 8 robots = SB3 slots)"""
    ppo_steps: int = 128
    """PPO n_steps (vec steps per rollout)"""
    ppo_batch: int = 2048
    """PPO batch_size (capped at the rollout size)"""
    ppo_epochs: int = 5
    """PPO n_epochs"""
    ppo_rounds: int = 5
    """timed PPO iterations per model (after one discarded warm-up iteration)"""
    ppo_threads: int = 1
    """torch intra-op threads in the PPO section, 1 as in training (TrainConfig.torch_threads); 0 leaves
    torch's default (one per core; on a shared 2-core machine its iterations vary up to 20×)"""
    seconds: float = 3.0
    """timed budget per row"""
    pair_rounds: int = 6
    """rounds of the interleaved pairs behind the two ratio targets (each side ``seconds`` in all)"""
    quick: bool = False
    """shorter budget: 1 s per row, 2 timed PPO iterations"""
    json: str = ""
    """write every row and the target checks to this path"""
    markdown: str = ""
    """write the rows and the target checks as the README's markdown tables to this path"""
    plot: str = ""
    """write the scaling plot to this path (``--plot`` alone: docs/figures/bench_speed.png)"""
    seed: int = 0
    """seed of envs and actions"""


DICT_MODES = ("raw", "off", "sampled", "continuous", "continuous-osqp")
TYPES = {"sizes": positive_int, "large": positive_int, "array_sizes": positive_int, "batch": positive_int,
         "filter_sizes": positive_int, "mpe": positive_int, "ppo_envs": positive_int,
         "ppo_steps": positive_int, "ppo_batch": int_at_least(2),  # SB3's PPO refuses batch_size 1
         "ppo_epochs": positive_int, "ppo_rounds": positive_int, "ppo_threads": nonneg_int,
         "seconds": positive_float, "pair_rounds": positive_int, "seed": nonneg_int}
CHOICES = {"modes": DICT_MODES, "large_modes": DICT_MODES}


def parse_args(argv=None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        default = f.default_factory() if callable(f.default_factory) else f.default
        name = f"--{f.name.replace('_', '-')}"
        if isinstance(default, bool):
            p.add_argument(name, action=argparse.BooleanOptionalAction, default=default)
        elif isinstance(default, list):
            p.add_argument(name, type=field_type(f.name, default, TYPES), nargs="+", default=default,
                           choices=CHOICES.get(f.name))
        elif f.name == "plot":
            p.add_argument(name, nargs="?", const=DEFAULT_PLOT, default=default)
        else:
            p.add_argument(name, type=field_type(f.name, default, TYPES), default=default)
    args = Args(**vars(p.parse_args(argv)))
    if args.quick:
        args.seconds = min(args.seconds, 1.0)
        args.ppo_rounds = min(args.ppo_rounds, 2)
    return args


# -- dict and array rows -----------------------------------------------------------------------------
def dict_stepper(make, seed: int):
    """``(run, agents)``: ``run(seconds)`` steps a fresh ``make()`` env through the PettingZoo dict API
    under random actions for ``seconds`` of timed ``step`` calls and returns env steps/s.

    Each step's actions are one uniform draw per agent from its box (rows of one array draw: the drawing
    stays cheap next to the timed ``step`` even at n = 10000), drawn outside the timer; episode resets
    are not timed."""
    env = make()
    rng = np.random.default_rng(seed)
    env.reset(seed=seed)
    n = len(env.agents)
    agents = list(env.possible_agents)
    row = {a: i for i, a in enumerate(agents)}
    lo = np.stack([env.action_space(a).low for a in agents]).astype(np.float64)
    hi = np.stack([env.action_space(a).high for a in agents]).astype(np.float64)

    def actions():
        u = rng.uniform(lo, hi).astype(np.float32)
        return {a: u[row[a]] for a in env.agents}

    for _ in range(bench_filter.WARMUP_CALLS):  # warm-up: numba load
        env.step(actions())

    def run(seconds: float) -> float:
        steps, timed = 0, 0.0
        while timed < seconds:
            if not env.agents:
                env.reset()
            act = actions()
            t0 = time.perf_counter()
            env.step(act)
            timed += time.perf_counter() - t0
            steps += 1
        return steps / timed

    return run, n


def dict_rate(make, seconds: float, seed: int) -> tuple[float, int]:
    """Env steps/s through the PettingZoo dict API under random actions (:func:`dict_stepper`); and the
    agent count."""
    run, n = dict_stepper(make, seed)
    return run(seconds), n


def make_dict_env(n: int, mode: str):
    from ccbf_marl import CCBFShield
    from envs import swarm_comm_v0

    shield_mode, _, solver = mode.partition("-")
    env = swarm_comm_v0.parallel_env(n_robots=n, dt=0.02 if shield_mode == "continuous" else 0.05)
    return env if mode == "raw" else CCBFShield(env, mode=shield_mode, solver=solver or "auto")


def array_stepper(n_envs: int, n_robots: int, shield: str, seed: int):
    """``(run, slots)``: ``run(seconds)`` times ``SwarmVecEnv.step`` (E copies × n robots, shield
    included) under fresh random actions, drawn outside the timer, and returns calls/s."""
    from agents.vec_env import SwarmVecEnv

    venv = SwarmVecEnv(n_envs=n_envs, shield=shield, n_robots=n_robots, seed=seed)
    venv.reset()
    rng = np.random.default_rng(seed)
    lo, hi = venv.action_space.low, venv.action_space.high
    for _ in range(bench_filter.WARMUP_CALLS):  # warm-up: numba load
        venv.step(rng.uniform(lo, hi, size=(venv.num_envs, len(lo))))

    def run(seconds: float) -> float:
        steps, timed = 0, 0.0
        while timed < seconds:
            a = rng.uniform(lo, hi, size=(venv.num_envs, len(lo)))
            t0 = time.perf_counter()
            venv.step(a)
            timed += time.perf_counter() - t0
            steps += 1
        return steps / timed

    return run, venv.num_envs


def array_rate(n_envs: int, n_robots: int, shield: str, seconds: float, seed: int) -> tuple[float, int]:
    """``SwarmVecEnv.step`` calls/s (:func:`array_stepper`); and the slot count."""
    run, slots = array_stepper(n_envs, n_robots, shield, seed)
    return run(seconds), slots


def threads_vs_one(n_envs: int, seed: int):
    """Two :func:`array_stepper` runs of ``SwarmVecEnv`` E × 8 sampled: numba's threads
    (:mod:`ccbf_marl.threads`), and the same loops on one thread."""
    from ccbf_marl import threads

    run, _ = array_stepper(n_envs, 8, "sampled", seed)

    def one_thread(seconds: float) -> float:
        was, threads._state["off"] = threads._state["off"], True
        try:
            return run(seconds)
        finally:
            threads._state["off"] = was

    return run, one_thread


def paired(a, b, seconds: float, rounds: int) -> dict:
    """Steps/s of two steppers' ``run`` (:func:`dict_stepper`, :func:`array_stepper`) timed in turn,
    ``rounds`` times ``seconds / rounds`` each, so that a change of the machine's speed during the run
    hits both alike: the median of the per-round ratios a / b, and the rounds."""
    per = max(seconds / rounds, 0.05)
    pairs = [(a(per), b(per)) for _ in range(rounds)]
    return {"ratio": float(np.median([x / y for x, y in pairs])), "rounds": pairs}


# -- the filter vs the per-robot OSQP loop -----------------------------------------------------------
def filter_rows(sizes: list[int], seconds: float, seed: int) -> tuple[list[dict], list[dict]]:
    """``bench_filter.bench_size`` for each n: the SafetyFilter (both modes) and the OSQP loop."""

    # every robot of the loop is timed (no extrapolation); 3 rounds of seconds/4 per measurement
    bf_args = bench_filter.Args(sizes=sizes, osqp_subset=max(sizes), seconds=seconds / 4, rounds=3, seed=seed)
    rng = np.random.default_rng(seed)
    rows, agreement = [], []
    for n in sizes:
        r, a = bench_filter.bench_size(bf_args, n, rng)
        rows += r
        agreement.append(a)
    return rows, agreement


def knn_rate(n: int, compiled: bool, seconds: float, seed: int) -> float:
    """Calls/s of the env's k-NN graph (k = 3) for ``n`` robots spread as the env spreads them over an
    episode: the compiled grid search (the numba backend) or scipy's KD-tree (the numpy backend)."""
    from envs.swarm_comm.graph import k_nearest

    p = np.random.default_rng(seed).uniform(-3.0, 3.0, (n, 2))
    k_nearest(p, 3, compiled=compiled)                          # (compile or cache load)
    calls, t0 = 0, time.perf_counter()
    while (elapsed := time.perf_counter() - t0) < seconds:
        k_nearest(p, 3, compiled=compiled)
        calls += 1
    return calls / elapsed


# -- SB3 PPO -----------------------------------------------------------------------------------------
class Stopwatch:
    """Accumulated wall time and calls of the functions :meth:`wrap` put it around."""

    def __init__(self) -> None:
        self.total, self.calls = 0.0, 0

    def wrap(self, obj, name: str) -> None:
        fn = getattr(obj, name)

        def timed(*a, **k):
            t0 = time.perf_counter()
            try:
                return fn(*a, **k)
            finally:
                self.total += time.perf_counter() - t0
                self.calls += 1

        setattr(obj, name, timed)  # an instance attribute: found before the class's method


def zero_cost_vec_env(like, max_cycles: int):
    """A VecEnv with ``like``'s spaces and slot count whose step costs (almost) nothing: preallocated
    zero observations and rewards, ``dones`` all False except every ``max_cycles`` steps (all True, with
    ``terminal_observation`` and ``TimeLimit.truncated`` as the real env gives them), prebuilt infos."""
    from stable_baselines3.common.vec_env.base_vec_env import VecEnv

    class ZeroCostVecEnv(VecEnv):
        def __init__(self) -> None:
            super().__init__(like.num_envs, like.observation_space, like.action_space)
            n, shape = like.num_envs, like.observation_space.shape
            self.max_cycles, self.t = max_cycles, 0
            self._obs = np.zeros((n, *shape), dtype=np.float32)
            self._rew = np.zeros(n, dtype=np.float32)
            self._running, self._ended = np.zeros(n, dtype=bool), np.ones(n, dtype=bool)
            self._infos = [{} for _ in range(n)]
            terminal = np.zeros((n, *shape), dtype=np.float32)
            self._end_infos = [{"terminal_observation": terminal[i], "TimeLimit.truncated": True}
                               for i in range(n)]

        def reset(self):
            self.t = 0
            return self._obs

        def step_async(self, actions) -> None:
            pass

        def step_wait(self):
            self.t += 1
            if self.t < self.max_cycles:
                return self._obs, self._rew, self._running, self._infos
            self.t = 0
            # SB3 adds the bootstrapped value to rewards in place at episode ends: a fresh array
            return self._obs, np.zeros_like(self._rew), self._ended, self._end_infos

        def close(self) -> None:
            pass

        def get_attr(self, attr_name, indices=None):
            return [getattr(self, attr_name, None) for _ in self._get_indices(indices)]

        def set_attr(self, attr_name, value, indices=None) -> None:
            setattr(self, attr_name, value)

        def env_method(self, method_name, *method_args, indices=None, **method_kwargs):
            return [getattr(self, method_name)(*method_args, **method_kwargs)
                    for _ in self._get_indices(indices)]

        def env_is_wrapped(self, wrapper_class, indices=None):
            return [False for _ in self._get_indices(indices)]

    return ZeroCostVecEnv()


def ppo_rows(args: Args) -> tuple[list[dict], dict]:
    """Rollout throughput and iteration times of PPO on the zero-cost env, shield off and sampled."""
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.vec_env import VecMonitor

    from agents.vec_env import SwarmVecEnv

    if args.ppo_threads > 0:
        torch.set_num_threads(args.ppo_threads)

    class Phases(BaseCallback):
        """Per iteration: rollout and train wall time, and the stopwatches' time in each."""

        def __init__(self, env_watch: Stopwatch, shield_watch: Stopwatch) -> None:
            super().__init__()
            self.watches = (env_watch, shield_watch)
            self.log: list[dict] = []

        def _read(self) -> tuple[float, float, float]:
            return time.perf_counter(), self.watches[0].total, self.watches[1].total

        def _on_rollout_start(self) -> None:
            self._start = self._read()

        def _on_rollout_end(self) -> None:
            self._end = self._read()

        def _on_training_end(self) -> None:
            (t0, e0, s0), (t1, e1, _), (t2, _, s2) = self._start, self._end, self._read()
            self.log.append({"rollout_s": t1 - t0, "train_s": t2 - t1, "env_s": e1 - e0, "shield_s": s2 - s0})

        def _on_step(self) -> bool:
            return True

    # "sampled-numpy": the shielded env on the numpy backend (a reader's edit of the reference trains at
    # that speed); the shield's own work is in ShieldCore calls that a stopwatch times in place
    real = {s: SwarmVecEnv(n_envs=args.ppo_envs, n_robots=8, shield=s.split("-")[0], seed=args.seed,
                           backend="numpy" if s.endswith("numpy") else None)
            for s in ("off", "sampled", "sampled-numpy")}
    envs = {"zero-cost": zero_cost_vec_env(real["off"], int(real["off"].world.max_cycles)), **real}
    runs = {}
    for name, venv in envs.items():
        env_watch, shield_watch = Stopwatch(), Stopwatch()
        env_watch.wrap(venv, "step_wait")
        if name.startswith("sampled"):
            for method in ("decide", "observe", "features", "reset_rows"):
                shield_watch.wrap(venv.core, method)
        rollout = args.ppo_steps * venv.num_envs
        model = PPO("MlpPolicy", VecMonitor(venv), n_steps=args.ppo_steps,
                    batch_size=min(args.ppo_batch, rollout), n_epochs=args.ppo_epochs, device="cpu",
                    seed=args.seed, verbose=0)
        runs[name] = (model, Phases(env_watch, shield_watch), shield_watch)
    # interleaved: one iteration of each model per round, so drift of the machine hits all three alike
    for _ in range(1 + args.ppo_rounds):
        for model, phases, _ in runs.values():
            model.learn(args.ppo_steps * model.n_envs, callback=phases, reset_num_timesteps=False)
    rows = []
    slots = 8 * args.ppo_envs
    logs = {name: phases.log[1:] for name, (_, phases, _) in runs.items()}  # round 0 (warm-up) dropped
    for name, (_, _, shield_watch) in runs.items():
        timed = logs[name]
        tot = {k: sum(it[k] for it in timed) for k in timed[0]}
        steps = args.ppo_steps * len(timed)
        rate = steps / tot["rollout_s"]
        iteration = tot["rollout_s"] + tot["train_s"]
        # per round (the three models ran back to back in it): rollout rate / the ceiling's, shield share;
        # their medians are robust to a burst of load from other processes on this shared machine
        vs_ceiling = [logs["zero-cost"][i]["rollout_s"] / it["rollout_s"] for i, it in enumerate(timed)]
        share = [it["shield_s"] / (it["rollout_s"] + it["train_s"]) for it in timed]
        rows.append({
            "kind": "ppo", "name": f"PPO rollout E={args.ppo_envs} n=8 {name}", "agents": slots,
            "env_steps_per_s": rate, "agent_steps_per_s": rate * slots, "us_per_step": 1e6 / rate,
            "shield": name, "iterations": len(timed), "rollout_s": tot["rollout_s"] / len(timed),
            "train_s": tot["train_s"] / len(timed), "iteration_s": iteration / len(timed),
            "env_us_per_step": 1e6 * tot["env_s"] / steps,
            "sb3_us_per_step": 1e6 * (tot["rollout_s"] - tot["env_s"]) / steps,
            "shield_s": tot["shield_s"] / len(timed), "shield_calls": shield_watch.calls,
            "vs_ceiling": float(np.median(vs_ceiling)),
            "shield_share": float(np.median(share)) if shield_watch.calls else float("nan"),
            "rounds": timed,
        })
    info = {"torch_threads": torch.get_num_threads(), "n_steps": args.ppo_steps,
            "batch_size": min(args.ppo_batch, args.ppo_steps * slots), "n_epochs": args.ppo_epochs,
            "max_cycles": int(real["off"].world.max_cycles)}
    return rows, info


# -- targets, plot -----------------------------------------------------------------------------------
def compiled_lines() -> tuple[int, dict[str, int]]:
    """Lines of the numba modules (the compiled mirror), in all and per module."""
    root = Path(__file__).resolve().parents[1]
    per = {m: len((root / m).read_text(encoding="utf-8").splitlines()) for m in COMPILED_MODULES}
    return sum(per.values()), per



def check(target: str, value, threshold: float, op: str, unit: str = "") -> dict:
    met = None if value is None or not np.isfinite(value) else bool(
        value >= threshold if op == ">=" else value <= threshold)
    return {"target": target, "value": value, "threshold": threshold, "op": op, "unit": unit, "met": met}


def targets(rows: list[dict], args: Args, spread_name: str, agreement: list[dict],
            pairs: dict | None = None) -> list[dict]:
    by = {r["name"]: r for r in rows}

    def val(name, key):
        return by[name][key] if name in by else None

    def ratio(a, b):
        return None if a is None or b is None else a / b

    E = args.ppo_envs
    big = max((n for n in args.filter_sizes if n >= 1000), default=None)   # the filter target's n
    array_1000 = val("SwarmVecEnv E=1 n=1000 sampled", "us_per_step")
    pairs = pairs or {}
    # the ratios from the interleaved pairs where they ran (both sides have N = n = 10 agents), else rows
    vs_mpe = pairs["vs_mpe"]["ratio"] if "vs_mpe" in pairs else ratio(
        val("swarm_comm_v0 n=10 sampled", "agent_steps_per_s"),
        val(f"mpe2 {spread_name} N=10", "agent_steps_per_s"))
    def iterations(a, b):
        """The median over rounds of the iteration time of ``a`` / that of ``b``, each iteration its own
        rollout plus the round's update time. The models ran one iteration each per round, back to back.
        SB3's update phase (~85 % of an iteration) is the same work for every model (the same network,
        batch and epochs, no early stop), but its time varies by ±20 % between iterations on this shared
        machine: taken per model, it made the ratio of one run 0.94 and of the next 1.00 with the
        rollouts the same. So every model's iteration in a round counts the round's mean update time
        (over the models that ran), and the ratio measures what differs: the rollouts."""
        names = [r["name"] for r in rows if r["kind"] == "ppo"]
        ra, rb = val(f"PPO rollout E={E} n=8 {a}", "rounds"), val(f"PPO rollout E={E} n=8 {b}", "rounds")
        if ra is None or rb is None:
            return None
        update = np.mean([[x["train_s"] for x in val(name, "rounds")] for name in names], axis=0)
        return float(np.median([(x["rollout_s"] + u) / (y["rollout_s"] + u)
                                for x, y, u in zip(ra, rb, update, strict=True)]))

    lines, _ = compiled_lines()
    return [
        check("compiled (numba) code, lines in all", float(lines), TARGET_COMPILED_LINES, "<=", "lines"),
        check("shielded dict env (sampled) n=10 / MPE2 N=10, agent-steps/s (interleaved)",
              vs_mpe, TARGET_VS_MPE, ">=", "x"),
        check("SwarmVecEnv 1024 x 8, shield sampled, agent-steps/s",
              val("SwarmVecEnv E=1024 n=8 sampled", "agent_steps_per_s"), TARGET_BATCHED, ">=", "/s"),
        check("n=1000, one env, shielded step (array path, sampled), µs",
              array_1000, TARGET_STEP_US, "<=", "µs"),
        check(f"PPO iteration (E={E} x 8), time off / time sampled (median of rounds, the round's update)",
              iterations("off", "sampled"), TARGET_PPO_SHIELDED, ">=", ""),
        check(f"PPO iteration (E={E} x 8, sampled), time numpy / numba backend (median of rounds, "
              "the round's update)",
              iterations("sampled-numpy", "sampled"), TARGET_PPO_NUMPY, "<=", "x"),
        check(f"shield time / PPO iteration time (E={E} x 8, sampled)",
              val(f"PPO rollout E={E} n=8 sampled", "shield_share"), TARGET_SHIELD_SHARE, "<=", ""),
        check(f"SafetyFilter n={big} sampled, robot-solves/s", val(f"SafetyFilter n={big} sampled",
              "agent_steps_per_s") if big else None, TARGET_FILTER, ">=", "/s"),
        check(f"SafetyFilter n={big} continuous, closed form vs OSQP, max |du|",
              next((a["max_abs_du"] for a in agreement if a["n"] == big), None), TARGET_EXACT, "<=", "e"),
    ]


PAIR_LABELS = {"vs_mpe": "shielded dict n=10 / MPE2 N=10 steps/s",
               "threads": "SwarmVecEnv {E} x 8 sampled, threads / one thread steps/s"}


def markdown(rows: list[dict], checks: list[dict], pairs: dict | None = None, batch: int = 0) -> str:
    """The rows, the interleaved pairs and the target checks as markdown tables (the README's
    Performance section)."""
    out = ["| benchmark | robots | env steps/s | agent-steps/s | µs/step |", "|---|---:|---:|---:|---:|"]
    for r in rows:
        out.append(f"| {r['name']} | {r['agents']:,} | {r['env_steps_per_s']:,.0f} | "
                   f"{r['agent_steps_per_s']:,.0f} | {r['us_per_step']:,.1f} |")
    if pairs:
        out += ["", "| interleaved pair (median of per-round ratios) | ratio |", "|---|---:|"]
        out += [f"| {PAIR_LABELS[k].format(E=batch)} | {v['ratio']:.2f}x |" for k, v in pairs.items()]
    out += ["", "| target | value | threshold | |", "|---|---:|---:|---|"]
    for t in checks:
        state = {True: "met", False: "**not met**", None: "not measured"}[t["met"]]
        target = t["target"].replace("|", "\\|")
        out.append(f"| {target} | {fmt(t['value'], t['unit'])} | {t['op']} "
                   f"{fmt(t['threshold'], t['unit'])} | {state} |")
    return "\n".join(out) + "\n"


def fmt(value, unit: str) -> str:
    if value is None or not np.isfinite(value):
        return "not measured"
    if unit == "/s":
        return f"{value / 1e6:.2f} M/s"
    if unit == "x":
        return f"{value:.2f}x"
    if unit == "µs":
        return f"{value:,.0f} µs"
    if unit == "e":
        return f"{value:.1e}"
    if unit == "lines":
        return f"{value:,.0f} lines"
    return f"{value:.3f}"


def plot(rows: list[dict], path: Path, spread_name: str) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(7, 4.5))
    ax = fig.add_subplot()

    def series(kind, suffix, filt=lambda r: True):
        pts = sorted((r["robots"], r["agent_steps_per_s"]) for r in rows
                     if r["kind"] == kind and r["name"].endswith(suffix) and filt(r))
        return [p[0] for p in pts], [p[1] for p in pts]

    for suffix, style, label in ((" raw", "o-", "dict API, no shield"),
                                 (" sampled", "s-", "dict API, shield sampled")):
        x, y = series("dict", suffix, lambda r: r["name"].startswith("swarm_comm_v0"))
        ax.plot(x, y, style, label=label)
    x, y = series("array", " sampled", lambda r: r["envs"] == 1)
    ax.plot(x, y, "^-", label="array path (SwarmVecEnv E=1), sampled")
    for r in rows:
        if r["kind"] == "array" and r["envs"] > 1 and r["name"].endswith(" sampled"):
            ax.plot([r["robots"]], [r["agent_steps_per_s"]], "D", color="C3")
            ax.annotate(f"E={r['envs']}", (r["robots"], r["agent_steps_per_s"]), textcoords="offset points",
                        xytext=(6, -3), fontsize=8)
    ax.plot([], [], "D", color="C3", label="batched SwarmVecEnv E x 8, sampled")
    x, y = series("dict", "", lambda r: r["name"].startswith("mpe2"))
    ax.plot(x, y, "x--", color="grey", label=f"MPE2 {spread_name}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("robots per env")
    ax.set_ylabel("agent-steps/s")
    ax.set_title("swarm_comm_v0 + CCBFShield throughput (one run)")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)


# -- main --------------------------------------------------------------------------------------------
def main(argv=None) -> dict:
    args = parse_args(argv)
    secs = args.seconds
    try:  # the baseline the figures were measured with; mpe2 >= 1.2 renamed it (pyproject pins < 1.2)
        from mpe2 import simple_spread_v3 as spread
    except ImportError:  # pragma: no cover - a newer mpe2 installed by hand
        from mpe2 import simple_spread_v4 as spread
    spread_name = spread.__name__.rsplit(".", 1)[-1]

    rows: list[dict] = []
    notes: list[str] = []
    wall: dict[str, float] = {}  # seconds per section
    mark = [time.perf_counter()]

    def lap(section):
        now = time.perf_counter()
        wall[section] = now - mark[0]
        mark[0] = now


    def add(kind, name, agents, rate, **extra):
        row = {"kind": kind, "name": name, "agents": agents, "env_steps_per_s": rate,
               "agent_steps_per_s": rate * agents, "us_per_step": 1e6 / rate, **extra}
        rows.append(row)
        show(row)

    def show(row):
        print(f"{row['kind']:<8}{row['name']:<40}{row['agents']:>7}{row['env_steps_per_s']:>14,.0f}"
              f"{row['agent_steps_per_s']:>16,.0f}{row['us_per_step']:>12,.1f}", flush=True)

    print(f"{'kind':<8}{'name':<40}{'agents':>7}{'env steps/s':>14}{'agent-steps/s':>16}{'µs/step':>12}")
    for n in args.sizes:
        modes = [m for m in args.modes if n < args.large or m in args.large_modes]
        if len(modes) < len(args.modes):
            skipped = [m for m in args.modes if m not in modes]
            notes.append(f"n={n}: skipped {skipped} (n >= --large {args.large})")
        for mode in modes:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")  # continuous mode warns at large n·γ·dt; speed only here
                rate, agents = dict_rate(lambda n=n, mode=mode: make_dict_env(n, mode), secs, args.seed)
            add("dict", f"swarm_comm_v0 n={n} {mode}", agents, rate, envs=1, robots=n, mode=mode)
    lap("dict")
    configs = [(1, n, "sampled") for n in args.array_sizes]
    configs += [(E, 8, s) for E in args.batch for s in ("off", "sampled") if (E, 8, s) not in configs]
    for E, n, shield in configs:
        rate, agents = array_rate(E, n, shield, secs, args.seed)
        add("array", f"SwarmVecEnv E={E} n={n} {shield}", agents, rate, envs=E, robots=n, mode=shield)
    lap("array")
    for N in args.mpe:
        rate, agents = dict_rate(lambda N=N: spread.parallel_env(N=N, continuous_actions=True), secs,
                                 args.seed)
        add("dict", f"mpe2 {spread_name} N={N}", agents, rate, envs=1, robots=N, mode="mpe2")
    lap("mpe2")
    # the two ratio targets from interleaved pairs: the rows above are minutes apart, and this machine's
    # speed drifts by up to 2× between minutes
    pairs = {}
    if 10 in args.sizes and 10 in args.mpe:
        pairs["vs_mpe"] = paired(dict_stepper(lambda: make_dict_env(10, "sampled"), args.seed)[0],
                                 dict_stepper(lambda: spread.parallel_env(N=10, continuous_actions=True),
                                              args.seed)[0], secs, args.pair_rounds)
    if args.batch:   # what the threads buy (ccbf_marl.threads): the largest batch, threads vs one thread
        pairs["threads"] = paired(*threads_vs_one(max(args.batch), args.seed), secs, args.pair_rounds)
    lap("pairs")
    agreement = []
    if args.filter_sizes:
        f_rows, agreement = filter_rows(args.filter_sizes, secs, args.seed)
        for r in f_rows:
            name = (f"OSQP loop n={r['n']} per robot" if r["solver"] == "osqp/loop"
                    else f"SafetyFilter n={r['n']} {r['solver'].split('/')[1]}")
            add("filter", name, r["n"], 1.0 / r["seconds_per_call"], envs=1, robots=r["n"], mode=r["solver"],
                ratio_vs_osqp=r["ratio_vs_osqp"])
    lap("filter")
    for n in (m for m in args.array_sizes if m > 64):   # the grid search the compiled mirror keeps (k-NN)
        for compiled, label in ((True, "grid (numba)"), (False, "KD-tree (numpy)")):
            add("knn", f"k-NN n={n} {label}", n, knn_rate(n, compiled, secs, args.seed), envs=1, robots=n,
                mode=label)
    lap("knn")
    ppo_info = {}
    if args.ppo:
        p_rows, ppo_info = ppo_rows(args)
        for r in p_rows:
            r.update(envs=args.ppo_envs, robots=8, mode=r["shield"])
            rows.append(r)
            show(r)
    lap("ppo")
    print("(filter rows: calls/s, robot-solves/s, µs per call; ppo rows: SB3 vec steps/s while collecting a "
          "rollout, slot-steps/s, µs per vec step)")
    for note in notes:
        print(f"note: {note}")
    print("wall time per section: " + ", ".join(f"{k} {v:.0f} s" for k, v in wall.items()))

    by = {r["name"]: r for r in rows}
    print("\nratios (same run):")
    for n in args.sizes:
        raw = by.get(f"swarm_comm_v0 n={n} raw")
        for mode in args.modes:
            r = by.get(f"swarm_comm_v0 n={n} {mode}")
            if raw and r and mode != "raw":
                q = r['env_steps_per_s'] / raw['env_steps_per_s']
                print(f"  n={n:<6} {mode:<16} shielded/raw steps/s = {q:.2f}")
    for n in args.array_sizes:
        d, a = by.get(f"swarm_comm_v0 n={n} sampled"), by.get(f"SwarmVecEnv E=1 n={n} sampled")
        if d and a:
            q = d['us_per_step'] / a['us_per_step']
            print(f"  n={n:<6} sampled dict path / array path step time = {q:.2f}")
    for n in args.filter_sizes:
        loop = by[f"OSQP loop n={n} per robot"]
        for mode in ("sampled", "continuous"):
            f = by[f"SafetyFilter n={n} {mode}"]
            print(f"  n={n:<6} SafetyFilter {mode:<10} / per-robot OSQP loop robot-solves/s = "
                  f"{f['agent_steps_per_s'] / loop['agent_steps_per_s']:,.0f}x")
    mpe10 = by.get(f"mpe2 {spread_name} N=10")
    for name in ("swarm_comm_v0 n=10 raw", "swarm_comm_v0 n=10 sampled"):
        if mpe10 and name in by:
            print(f"  {name} / MPE2 N=10 agent-steps/s = "
                  f"{by[name]['agent_steps_per_s'] / mpe10['agent_steps_per_s']:.1f}x")
    if args.ppo:
        E = args.ppo_envs
        ceil, off, on, comp = (by[f"PPO rollout E={E} n=8 {s}"]
                               for s in ("zero-cost", "off", "sampled", "sampled-numpy"))
        print(f"  PPO (E={E} x 8 = {8 * E} slots, n_steps={ppo_info['n_steps']}, "
              f"batch={ppo_info['batch_size']}, "
              f"epochs={ppo_info['n_epochs']}, torch threads={ppo_info['torch_threads']}, "
              f"{on['iterations']} timed iteration(s) each):")
        for r in (ceil, off, on, comp):
            print(f"    {r['shield']:<16} rollout {r['rollout_s']:.3f} s + train {r['train_s']:.3f} s = "
                  f"{r['iteration_s']:.3f} s/iteration; per vec step {r['us_per_step']:,.0f} µs = env "
                  f"{r['env_us_per_step']:,.0f} + SB3 {r['sb3_us_per_step']:,.0f}")
        print(f"    rollout slot-steps/s vs the zero-cost ceiling (median of per-round ratios): "
              f"off {off['vs_ceiling']:.2f}, sampled {on['vs_ceiling']:.2f}, sampled-numpy "
              f"{comp['vs_ceiling']:.2f}")
        print(f"    shield (ShieldCore calls) {on['shield_s']:.3f} s per iteration, median share of the "
              f"iteration {100 * on['shield_share']:.1f} %; iteration time sampled/off = "
              f"{on['iteration_s'] / off['iteration_s']:.3f}, numpy/numba backend = "
              f"{comp['iteration_s'] / on['iteration_s']:.3f}")

    for key, label in PAIR_LABELS.items():
        label = label.format(E=max(args.batch, default=0))
        if key in pairs:
            print(f"  interleaved ({args.pair_rounds} rounds, median of per-round ratios): {label} = "
                  f"{pairs[key]['ratio']:.2f}x")
    checks = targets(rows, args, spread_name, agreement, pairs)
    print("\ntargets (performance issue, one run):")
    for t in checks:
        state = {True: "MET    ", False: "NOT MET", None: "n/a    "}[t["met"]]
        print(f"  {state}  {t['target']}: {fmt(t['value'], t['unit'])} (threshold {t['op']} "
              f"{fmt(t['threshold'], t['unit'])})")

    record = {"config": asdict(args), "rows": rows, "targets": checks, "pairs": pairs,
              "filter_agreement": agreement,
              "ppo": ppo_info, "notes": notes, "wall_s": wall, "numpy": np.__version__}
    if args.json:
        print(f"\nwrote {_common.save_json(Path(args.json), record)}")
    if args.markdown:
        path = Path(args.markdown)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(markdown(rows, checks, pairs, max(args.batch, default=0)), encoding="utf-8")
        print(f"wrote {path}")
    if args.plot:
        plot(rows, Path(args.plot), spread_name)
        print(f"wrote {args.plot}")
    return record


if __name__ == "__main__":
    main()
