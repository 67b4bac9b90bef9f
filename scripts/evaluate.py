"""Evaluate a policy gym-style: episodes through the PettingZoo dict API of the shielded env.

``CCBFShield(swarm_comm_v0.parallel_env(...), mode=--shield)`` runs ``--episodes`` episodes (seeds
``seed, seed+1, …``); prints one row per episode and the mean, and writes a JSON with ``summary`` and
``rows`` (one per episode). Metrics:

* ``mean_return``: the mean over robots of each robot's summed reward, averaged over episodes.
* ``success_rate``: the fraction of robots within ``goal_radius`` of the goal at the episode's end,
  averaged over episodes (with the disk model and the shield on, at most (n−1)/n: one robot must stay
  with the base station).
* ``violation_steps``: steps on which the env's cost is 1 (the requirement itself broken), summed over
  episodes. ``min_barrier``: the smallest true B(x) seen after any step.
* ``intervention_rate``: the fraction of robot-steps whose action the shield changed (mean over
  episodes); ``fallbacks``: robot-steps that got the fallback action (sum); ``steps_per_s``: env steps
  per second of the whole loop (policy, shield, env), mean over episodes.

``--policy``: ``goto``, ``random``, ``adversarial``, ``ppo`` (the repository's pretrained model of the
comm model: ``agents/pretrained/ppo_swarm.zip`` for ``disk``, ``ppo_swarm_probability.zip`` for
``probability``) or ``ppo:PATH`` (a model of ``scripts/train.py``).

    python scripts/evaluate.py --policy ppo --episodes 20 --json outputs/eval_ppo.json
    python scripts/evaluate.py --policy goto --shield off --render outputs/goto_off.gif
"""

from __future__ import annotations

import warnings
from dataclasses import asdict, dataclass
from pathlib import Path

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

ROW_KEYS = ("seed", "steps", "mean_return", "success_rate", "violation_steps", "min_barrier",
            "intervention_rate", "mean_delta_u", "fallbacks", "steps_per_s")


@dataclass
class Args:
    """Command-line arguments of the evaluation."""

    policy: str = "goto"
    """``goto``, ``random``, ``adversarial``, ``ppo`` (the pretrained model) or ``ppo:PATH``"""
    shield: str = "sampled"
    """the shield's mode: ``sampled``, ``continuous`` or ``off`` (no filtering, same observations)"""
    n_robots: int = 8
    """robots per swarm"""
    comm_model: str = "disk"
    """base-station link model: ``disk`` or ``probability``"""
    neighbours: int = 3
    """k nearest neighbours in the observation (a PPO model needs the value it was trained with)"""
    episodes: int = 10
    """number of episodes (seeds seed, seed+1, …)"""
    seed: int = 0
    """seed of the first episode"""
    max_cycles: int = 400
    """steps per episode (the env's default)"""
    json: str = ""
    """path of the JSON result (empty: no file)"""
    render: str = ""
    """path of an animated GIF of the first episode (empty: none)"""
    frame_every: int = 5
    """with --render: one frame every this many steps (at most --max-cycles)"""


TYPES = {"n_robots": positive_int, "neighbours": positive_int, "episodes": positive_int, "seed": nonneg_int,
         "max_cycles": positive_int, "frame_every": positive_int}


def check_frames(args: Args) -> str | None:
    """A GIF needs a frame after the first: ``--frame-every`` at most ``--max-cycles``."""
    if args.render and args.frame_every > args.max_cycles:
        return (f"argument --frame-every: must be <= --max-cycles ({args.max_cycles}) with --render, "
                f"got {args.frame_every}")
    return None


def summarise(rows: list[dict]) -> dict:
    """The ``summary`` of the episode rows (module docstring)."""
    col = {k: np.array([r[k] for r in rows], dtype=float) for k in ROW_KEYS}
    return {"episodes": len(rows), "mean_return": float(col["mean_return"].mean()),
            "success_rate": float(col["success_rate"].mean()),
            "violation_steps": int(col["violation_steps"].sum()),
            "min_barrier": float(col["min_barrier"].min()),
            "intervention_rate": float(col["intervention_rate"].mean()),
            "fallbacks": int(col["fallbacks"].sum()), "steps_per_s": float(col["steps_per_s"].mean())}


def write_gif(path: Path, frames: list[np.ndarray], fps: float) -> None:
    """An animated GIF of ``frames`` (imageio if installed, else Pillow), halved in size."""
    small = [f[::2, ::2] for f in frames if f is not None]
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        import imageio.v2 as imageio
    except ImportError:
        from PIL import Image

        imgs = [Image.fromarray(f) for f in small]
        imgs[0].save(path, save_all=True, append_images=imgs[1:], duration=int(1000 / fps), loop=0)
        return
    imageio.mimsave(path, small, duration=1.0 / fps, loop=0)


def print_table(rows: list[dict], summary: dict, title: str) -> None:
    cols = ("seed", "return", "success", "viol. steps", "min B", "interv.", "fallbacks", "steps/s")
    print(title)
    print("".join(f"{c:>12}" for c in cols))
    for r in rows:
        cells = (r["seed"], f"{r['mean_return']:.3f}", f"{r['success_rate']:.3f}", r["violation_steps"],
                 f"{r['min_barrier']:.3g}", f"{r['intervention_rate']:.3f}", r["fallbacks"],
                 f"{r['steps_per_s']:,.0f}")
        print("".join(f"{c!s:>12}" for c in cells))
    s = summary
    cells = ("mean", f"{s['mean_return']:.3f}", f"{s['success_rate']:.3f}", f"{s['violation_steps']} (sum)",
             f"{s['min_barrier']:.3g}", f"{s['intervention_rate']:.3f}", f"{s['fallbacks']} (sum)",
             f"{s['steps_per_s']:,.0f}")
    print("".join(f"{c!s:>12}" for c in cells))


def main(argv: list[str] | None = None) -> dict:
    """Run the episodes, print the table, write the JSON (and the GIF); returns the JSON's content."""
    args = parse_dataclass(Args, argv, __doc__.splitlines()[0],
                           choices={"shield": SHIELD_MODES, "comm_model": COMM_MODELS}, types=TYPES,
                           checks=(check_frames, lambda a: policy_error("--policy", a.policy)))
    render = bool(args.render)
    env = make_env(args.shield, n_robots=args.n_robots, comm_model=args.comm_model,
                   neighbours=args.neighbours, max_cycles=args.max_cycles,
                   render_mode="rgb_array" if render else None)
    policy = make_policy(args.policy, env)
    rows, warned = [], [0]
    frames: list[np.ndarray] = []
    with count_guarantee_warnings(warned):
        for k in range(args.episodes):
            seed = args.seed + k
            ep = run_episode(env, policy, seed, frame_every=args.frame_every if render and k == 0 else 0)
            if k == 0:
                frames = ep.frames
            rows.append({"seed": seed, **{key: getattr(ep, key) for key in ROW_KEYS if key != "seed"}})
    env.close()
    summary = summarise(rows)
    print_table(rows, summary, f"policy {args.policy}, shield {args.shield}, {args.n_robots} robots, "
                               f"{args.comm_model} model, {args.max_cycles} steps")
    if warned[0]:
        warnings.warn(f"{warned[0]} guarantee warning(s) during the episodes "
                      f"(fallbacks: {summary['fallbacks']})", RuntimeWarning)
    result = {"args": asdict(args), "env_config": _plain_config(env.unwrapped.config), "summary": summary,
              "guarantee_warnings": warned[0], "rows": rows}
    if render:
        write_gif(Path(args.render), frames, fps=env.unwrapped.metadata["render_fps"] / args.frame_every)
        print(f"wrote {args.render} ({len(frames)} frames)")
    if args.json:
        save_json(Path(args.json), result)
        print(f"wrote {args.json}")
    return result


def _plain_config(cfg) -> dict:
    return {k: (list(v) if isinstance(v, tuple) else v) for k, v in asdict(cfg).items()}


if __name__ == "__main__":
    main()
