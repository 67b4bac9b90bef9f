"""Shared helpers of the scripts: the repository on the path, the argument validators and dataclass
arguments, the episode runner, the policy registry, warning counting and JSON output.

Importing this module puts the repository root first on ``sys.path``, so ``python scripts/<name>.py``
finds ``agents``, ``ccbf_marl`` and ``envs`` of this checkout whatever is installed.
"""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import itertools
import json
import math
import sys
import time
import warnings
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import agents  # noqa: E402
from ccbf_marl import CCBFShield, ConfigError, GuaranteeWarning  # noqa: E402
from envs import swarm_comm_v0  # noqa: E402

DEFAULT_PPO = ROOT / "agents" / "pretrained" / "ppo_swarm.zip"
# ``ppo`` is the pretrained model of the env's comm model: the shield's y fields differ between the models
# (φ is a disc term for one, a log failure probability for the other), and so do their bounds
PRETRAINED_PPO = {"disk": DEFAULT_PPO,
                  "probability": ROOT / "agents" / "pretrained" / "ppo_swarm_probability.zip"}
BUILTIN_POLICIES = {"goto": agents.GoToGoal, "transfer": agents.TransferGoToGoal,
                    "relay": agents.RelayGoToGoal, "random": agents.RandomPolicy,
                    "adversarial": agents.AdversarialPolicy}


# -- argument validators -----------------------------------------------------------------------------
# argparse ``type=`` callables: a bad value is refused while parsing, before any work runs, with exit
# code 2 and ``argument --flag: must be …, got …`` on stderr (argparse prefixes the flag to the message of
# an ArgumentTypeError). Every numeric field of a script's arguments gets one (:func:`field_type`).
def int_at_least(low: int, name: str = "") -> Callable[[str], int]:
    """An integer ``>= low`` (``name``: the callable's ``__name__``)."""
    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {text!r}") from None
        if value < low:
            raise argparse.ArgumentTypeError(f"must be an integer >= {low}, got {value}")
        return value

    parse.__name__ = name or f"int_at_least({low})"
    return parse


def float_in(low: float = -math.inf, high: float = math.inf, *, low_open: bool = False,
             high_open: bool = False, name: str = "") -> Callable[[str], float]:
    """A finite float in the interval from ``low`` to ``high`` (each end open or closed); nan and ±inf
    are refused whatever the interval (``name``: the callable's ``__name__``)."""
    if math.isinf(low) and math.isinf(high):
        want = "a finite number"
    elif math.isinf(high):
        want = f"a finite number {'>' if low_open else '>='} {low:g}"
    elif math.isinf(low):
        want = f"a finite number {'<' if high_open else '<='} {high:g}"
    else:
        want = f"a number in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be {want}, got {text!r}") from None
        inside = (math.isfinite(value) and (low < value if low_open else low <= value)
                  and (value < high if high_open else value <= high))
        if not inside:
            raise argparse.ArgumentTypeError(f"must be {want}, got {value:g}")
        return value

    parse.__name__ = name or f"float_in({want})"
    return parse


positive_int = int_at_least(1, "positive_int")
"""counts, sizes, steps, episodes, intervals: an integer >= 1"""
nonneg_int = int_at_least(0, "nonneg_int")
"""seeds, and counts where 0 means something (documented at the flag): an integer >= 0"""
positive_float = float_in(0.0, low_open=True, name="positive_float")
"""periods, horizons, gains, time budgets: a finite float > 0"""
nonneg_float = float_in(0.0, name="nonneg_float")
"""penalties and coefficients: a finite float >= 0"""
finite_float = float_in(name="finite_float")
"""any finite float (e.g. a log std)"""
probability = float_in(0.0, 1.0, name="probability")
"""a float in [0, 1]"""
open_probability = float_in(0.0, 1.0, low_open=True, high_open=True, name="open_probability")
"""a float in (0, 1)"""


def field_type(name: str, default: Any, types: dict[str, Callable[[str], Any]]) -> Callable[[str], Any]:
    """The ``type=`` of the argument of field ``name`` (for a list field: of each element).

    ``types[name]`` if given; else the default's type for a string field. A numeric field (int, float,
    ``float | None``, a list of numbers) without a validator in ``types`` is a mistake of the script: it
    raises ``TypeError``, so a new numeric flag cannot go unchecked.
    """
    if name in types:
        return types[name]
    elem = (default[0] if default else "") if isinstance(default, list) else default
    if isinstance(elem, str):
        return str
    raise TypeError(f"argument field {name!r} (default {default!r}) needs a validator in types= "
                    "(one of the argparse types of scripts/_common.py)")


# -- arguments ---------------------------------------------------------------------------------------
Check = Callable[[Any], str | None]


def check_warmup(args) -> str | None:
    """The critic's warm-up must leave the actor some of the run (``TrainConfig``'s own check, said as the
    flags of ``train.py`` and ``sweep.py``)."""
    if args.critic_warmup >= args.timesteps:
        return (f"arguments --critic-warmup, --timesteps: the warm-up must be shorter than the run, got "
                f"--critic-warmup {args.critic_warmup} with --timesteps {args.timesteps}")
    return None


def parse_dataclass(cls: type, argv: list[str] | None, description: str,
                    choices: dict[str, tuple] | None = None,
                    types: dict[str, Callable[[str], Any]] | None = None,
                    checks: tuple[Check, ...] = ()) -> Any:
    """Parse ``argv`` into the dataclass ``cls``: one ``--flag`` per field, its docstring as help.

    Booleans become ``--flag`` switches, lists take ``nargs="+"`` (at least one value). ``types`` maps
    fields to their argparse ``type=`` (the validators above; required for every numeric field, see
    :func:`field_type`), ``choices`` to their allowed values (of each element, for a list). Each of
    ``checks`` is called with the parsed arguments and returns ``None`` or the message of a constraint
    between flags, reported by ``parser.error`` (exit code 2) before the script does anything.
    """
    p = argparse.ArgumentParser(description=description,
                                formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    docs = field_docs(cls)
    choices = choices or {}
    for f in dataclasses.fields(cls):
        flag = f"--{f.name.replace('_', '-')}"
        default = f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default
        kw: dict[str, Any] = {"default": default, "help": docs.get(f.name, "")}
        if f.name in choices:
            kw["choices"] = choices[f.name]
        if isinstance(default, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, **kw)
        elif isinstance(default, list):
            p.add_argument(flag, type=field_type(f.name, default, types or {}), nargs="+", **kw)
        else:
            p.add_argument(flag, type=field_type(f.name, default, types or {}), **kw)
    args = cls(**vars(p.parse_args(argv)))
    for check in checks:
        msg = check(args)
        if msg:
            p.error(msg)  # exit code 2, the usage and the message on stderr
    return args


def policy_error(flag: str, specs: list[str] | str) -> str | None:
    """``argument FLAG: …`` if some policy of ``specs`` cannot be built here (:func:`policy_unavailable`)."""
    for spec in [specs] if isinstance(specs, str) else specs:
        reason = policy_unavailable(spec)
        if reason is not None:
            return f"argument {flag}: policy {spec!r} is unavailable: {reason}"
    return None


def env_config_error(**env_kwargs: Any) -> str | None:
    """Why ``swarm_comm_v0`` would refuse ``env_kwargs`` (the message of its ``ConfigError``), or ``None``.

    For constraints between flags that the env checks (e.g. whether the swarm starts in the safe set)."""
    from envs.swarm_comm import make_config

    try:
        make_config(**env_kwargs)
    except ConfigError as e:
        return str(e)
    return None


def field_docs(cls: type) -> dict[str, str]:
    """The attribute docstrings (the string literal after each field) of a dataclass."""
    import ast

    tree = ast.parse(inspect.getsource(cls))
    body = tree.body[0].body  # type: ignore[attr-defined]
    docs = {}
    for a, b in itertools.pairwise(body):
        if (isinstance(a, ast.AnnAssign) and isinstance(a.target, ast.Name) and isinstance(b, ast.Expr)
                and isinstance(b.value, ast.Constant) and isinstance(b.value.value, str)):
            docs[a.target.id] = " ".join(b.value.value.split())
    return docs


def save_json(path: Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON (numpy scalars and arrays converted; NaN/inf as strings)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(_plain(obj), indent=2) + "\n")
    return path


def _plain(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _plain(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _plain(obj.tolist())
    if isinstance(obj, np.generic):
        return _plain(obj.item())
    if isinstance(obj, float) and not np.isfinite(obj):
        return str(obj)
    if isinstance(obj, Path):
        return str(obj)
    return obj


# -- warnings ----------------------------------------------------------------------------------------
@contextmanager
def count_guarantee_warnings(counter: list[int]) -> Iterator[None]:
    """Catch :class:`GuaranteeWarning` inside the block (each one is counted in ``counter[0]``, none is
    shown or raised); every other warning is re-issued after the block."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", GuaranteeWarning)
        yield
    others = []
    for w in caught:
        if issubclass(w.category, GuaranteeWarning):
            counter[0] += 1
        else:
            others.append(w)
    for w in others:
        warnings.warn_explicit(w.message, w.category, w.filename, w.lineno)


# -- policies ----------------------------------------------------------------------------------------
def policy_unavailable(spec: str) -> str | None:
    """Why the policy ``spec`` cannot be built here, or ``None`` if it can.

    Specs: ``goto``, ``random``, ``adversarial``, ``ppo`` (the pretrained model of the env's comm model,
    :data:`PRETRAINED_PPO`: ``agents/pretrained/ppo_swarm.zip`` for the disk model,
    ``ppo_swarm_probability.zip`` for the probability model) and ``ppo:PATH`` (a saved SB3 model), both
    loaded with ``agents.SB3Policy.load``.
    """
    name, _, path = spec.partition(":")
    if name in BUILTIN_POLICIES and not path:
        return None
    if name != "ppo":
        return f"unknown policy {spec!r}; known: {[*BUILTIN_POLICIES, 'ppo', 'ppo:PATH']}"
    if _sb3_policy() is None:
        return "agents has no SB3Policy (or its dependencies are missing)"
    for file in ([Path(path)] if path else PRETRAINED_PPO.values()):
        if not file.is_file():
            shown = file.relative_to(ROOT) if file.is_absolute() and file.is_relative_to(ROOT) else file
            return f"no pretrained model at {shown}"
    return None


def _sb3_policy():
    """``agents.SB3Policy`` (or ``agents.learned.SB3Policy`` if not re-exported yet), else ``None``."""
    cls = getattr(agents, "SB3Policy", None)
    if cls is None:
        try:
            from agents.learned import SB3Policy as cls
        except ImportError:
            return None
    return cls


def make_policy(spec: str, env) -> agents.Policy:
    """Build the policy ``spec`` (see :func:`policy_unavailable`) for ``env``."""
    reason = policy_unavailable(spec)
    if reason is not None:
        raise ValueError(f"policy {spec!r} is unavailable: {reason}")
    name, _, path = spec.partition(":")
    if name in BUILTIN_POLICIES:
        return BUILTIN_POLICIES[name](env)
    load = _sb3_policy().load
    file = Path(path) if path else PRETRAINED_PPO[env.unwrapped.config.comm_model]
    # SB3Policy.load(path) is the agreed entry point; pass the env too if the loader takes one
    if "env" in inspect.signature(load).parameters:
        return load(file, env=env)
    return load(file)


# -- episodes ----------------------------------------------------------------------------------------
def make_env(mode: str, gamma: float = 5.0, k_L: float = 5.0, **env_kwargs: Any) -> CCBFShield:
    """``CCBFShield(swarm_comm_v0.parallel_env(**env_kwargs), mode=mode)``; ``mode="off"`` filters nothing
    but keeps observations, estimates and logging identical, so every policy sees the same inputs."""
    return CCBFShield(swarm_comm_v0.parallel_env(**env_kwargs), gamma=gamma, k_L=k_L, mode=mode)


@dataclass
class Episode:
    """One episode's measurements (see :func:`run_episode`)."""

    steps: int
    violation_steps: int
    """steps after which ``env.unwrapped.requirement_met()`` is False"""
    min_barrier: float
    success_rate: float
    mean_return: float
    intervention_rate: float
    mean_delta_u: float
    fallbacks: int
    steps_per_s: float
    summary: dict
    """the shield's episode summary (``env.last_episode`` of the last step)"""
    barrier: list[float] = field(default_factory=list)
    """B(x(t)) at reset and after every step (with ``trace=True``)"""
    estimates: list[list[float]] = field(default_factory=list)
    """every robot's ``barrier_estimate`` Φ(n·y_i(t)), same instants (with ``trace=True``)"""
    positions: list[np.ndarray] = field(default_factory=list)
    """``(n, 2)`` positions at the same instants (with ``trace=True``)"""
    frames: list[np.ndarray] = field(default_factory=list)
    """``rgb_array`` frames every ``frame_every`` steps (with ``frame_every``)"""

    @property
    def violation_rate(self) -> float:
        """``violation_steps / steps``."""
        return self.violation_steps / max(self.steps, 1)


def run_episode(env: CCBFShield, policy, seed: int | None, trace: bool = False,
                frame_every: int = 0, on_step: Callable[[dict], None] | None = None) -> Episode:
    """Run one episode of ``policy`` in the shielded ``env`` from ``reset(seed=seed)``.

    Violations are judged from the env's own ``requirement_met()`` after every step (not from the
    barrier, whose margin is stricter). ``success_rate`` is the fraction of robots within
    ``goal_radius`` of the goal at the episode's end; ``mean_return`` the mean over robots of the summed
    rewards; ``intervention_rate``, ``mean_delta_u`` and ``fallbacks`` come from the shield's summary.
    ``on_step(infos)`` is called after the reset and after every step (the reproduction's recorder).
    """
    base = env.unwrapped
    policy.reset(seed)
    obs, infos = env.reset(seed=seed)
    agents_ = list(env.possible_agents)
    ep = Episode(0, 0, float("inf"), 0.0, 0.0, 0.0, 0.0, 0, 0.0, {})

    def record(infos):
        if on_step is not None:
            on_step(infos)
        if trace:
            ep.barrier.append(float(base.barrier_value()))
            ep.estimates.append([float(infos[a]["shield_barrier_estimate"]) for a in agents_])
            ep.positions.append(base.poses[:, :2].copy())

    record(infos)
    if frame_every:
        ep.frames.append(env.render())
    returns = np.zeros(len(agents_))
    t0 = time.perf_counter()
    while env.agents:
        obs, rewards, _, _, infos = env.step(policy.act(obs))
        ep.steps += 1
        ep.violation_steps += not base.requirement_met()
        ep.min_barrier = min(ep.min_barrier, float(base.barrier_value()))
        returns += [rewards[a] for a in agents_]
        record(infos)
        if frame_every and ep.steps % frame_every == 0:
            ep.frames.append(env.render())
    elapsed = time.perf_counter() - t0
    summary = env.last_episode
    d_goal = np.linalg.norm(base.poses[:, :2] - base.goal, axis=1)
    ep.success_rate = float(np.mean(d_goal <= base.config.goal_radius))
    ep.mean_return = float(returns.mean())
    ep.intervention_rate = float(summary["intervention_rate"])
    ep.mean_delta_u = float(summary["mean_delta_u"])
    ep.fallbacks = int(summary["fallbacks"])
    ep.steps_per_s = ep.steps / elapsed if elapsed > 0 else float("nan")
    ep.summary = summary
    return ep


def mean_std(values: list[float]) -> dict[str, float]:
    """``{"mean", "std"}`` of ``values``; the std is the sample std (ddof = 1), 0 for a single value."""
    a = np.asarray(values, dtype=float)
    return {"mean": float(a.mean()), "std": float(a.std(ddof=1)) if a.size > 1 else 0.0}


def progress(total: int, desc: str, disable: bool = False):
    """A tqdm progress bar on stderr, or a minimal stand-in if tqdm is not installed."""
    try:
        from tqdm import tqdm
    except ImportError:
        return _Progress(total, desc, disable)
    return tqdm(total=total, desc=desc, disable=disable, unit="ep", dynamic_ncols=True, mininterval=0.5)


class _Progress:
    """Prints ``desc: k/total`` every 10 % when tqdm is missing."""

    def __init__(self, total: int, desc: str, disable: bool) -> None:
        self.total, self.desc, self.disable, self.k = max(total, 1), desc, disable, 0

    def update(self, k: int = 1) -> None:
        before = 10 * self.k // self.total
        self.k += k
        if not self.disable and 10 * self.k // self.total > before:
            print(f"{self.desc}: {self.k}/{self.total}", file=sys.stderr, flush=True)

    def set_postfix_str(self, s: str) -> None:
        pass

    def close(self) -> None:
        pass

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()
