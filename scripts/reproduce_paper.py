"""Reproduce Figs. 2, 3 and 4 of the CCBF paper on ``swarm_comm_v0`` and check what they show.

* Fig. 2 — OR constraint (§V-A), single integrators, γ = k_L = 5, GoToGoal: one robot stays in the
  base station's disc, the others reach the destination.
* Fig. 3 — probability constraint (§V-B), single integrators, γ = 5, k_L = 20, q = 0.1: the true
  ``B(x(t))`` (solid red) against every robot's ``Φ(n·y_i(t))`` (dash-dotted), and the bound of
  Theorem 2, ``min_i Φ(n·y_i(t)) ≤ B(x(t))``, at every step.
* Fig. 4 — 8 unicycles, |N_i| = 3, u_v ∈ [0, 0.1], u_w ∈ [−1, 1] (``preset="paper_fig4"``), OR
  constraint: one robot stays in range, seven reach the destination.

Each figure is simulated in every mode of ``--modes`` (default: the paper's ``continuous`` eq. (16)
and the exact ``sampled`` mode) and checked in each; the PNGs show the first mode. Checks print as
``PASS``/``FAIL`` lines and the exit code is 1 if any fails. The parameters the paper leaves open
(start positions, r, p(x), dt, gains, horizon, destination) are printed and written with the checks
to ``reproduce_paper.json`` in ``--out``.

``--gif`` also writes ``shield_vs_noshield.gif``: a GoToGoal episode with the sampled shield beside the
same episode without it (env defaults: 8 unicycles, disk model, dt = 0.05 s), every 4th step.

    python scripts/reproduce_paper.py                 # about 30 s, PNGs in docs/figures/
    python scripts/reproduce_paper.py --gif           # plus the GIF
    python scripts/reproduce_paper.py --dt 0.02 --horizon 25 --modes sampled --out /tmp/figs
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path

import _common  # first: it puts this checkout on sys.path
import numpy as np
from _common import (
    count_guarantee_warnings,
    env_config_error,
    make_env,
    make_policy,
    nonneg_int,
    open_probability,
    positive_float,
    positive_int,
    run_episode,
    save_json,
)
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

THEOREM2_TOL = 1e-12  # rounding slack of min_i Φ(n·y_i) ≤ B(x)


@dataclass
class Args:
    """Command-line arguments of the reproduction."""

    out: str = "docs/figures"
    """output directory of the PNGs, the GIF and reproduce_paper.json"""
    seed: int = 0
    """seed of the start positions (uniform in the disc of start_radius = 0.3 m about the base)"""
    n_robots: int = 8
    """robots in Figs. 2 and 3 (the paper does not say; Fig. 4 has 8)"""
    dt: float = 0.01
    """control period in seconds (n·γ·dt = 0.4 < 1 for n = 8: the continuous mode is sound)"""
    horizon: float = 30.0
    """simulated time per figure in seconds"""
    gamma: float = 5.0
    """γ of eq. (16) (all three figures)"""
    k_l_or: float = 5.0
    """k_L of Figs. 2 and 4"""
    k_l_probability: float = 20.0
    """k_L of Fig. 3"""
    q: float = 0.1
    """q of Fig. 3 (required swarm link success probability)"""
    modes: list[str] = field(default_factory=lambda: ["continuous", "sampled"])
    """shield modes to simulate and check; the figures show the first"""
    goal_tol: float = 0.15
    """a robot 'reached the destination' within this distance of its centre (the env's goal_radius)"""
    figures: list[str] = field(default_factory=lambda: ["2", "3", "4"])
    """which figures to make"""
    gif: bool = False
    """also write shield_vs_noshield.gif"""
    gif_steps: int = 400
    """steps of the GIF's episodes (dt = 0.05 s)"""
    gif_every: int = 4
    """a GIF frame every this many steps"""
    gif_width: int = 360
    """pixel width of each of the two panels of the GIF"""


FIG_SETTINGS = {
    "2": dict(title="Fig. 2: OR constraint, single integrators", dynamics="single_integrator",
              comm_model="disk", file="fig2_or_constraint.png"),
    "3": dict(title="Fig. 3: probability constraint, single integrators", dynamics="single_integrator",
              comm_model="probability", file="fig3_probability_estimates.png"),
    "4": dict(title="Fig. 4: 8 unicycles, |N_i| = 3", preset="paper_fig4", file="fig4_unicycles.png"),
}


TYPES = {"seed": nonneg_int, "n_robots": positive_int, "dt": positive_float, "horizon": positive_float,
         "gamma": positive_float, "k_l_or": positive_float, "k_l_probability": positive_float,
         "q": open_probability, "goal_tol": positive_float, "gif_steps": positive_int,
         "gif_every": positive_int, "gif_width": positive_int}
CHOICES = {"modes": ("continuous", "sampled"), "figures": tuple(FIG_SETTINGS)}


def check_gif(args: Args) -> str | None:
    """The GIF needs a frame after the first: ``--gif-every`` at most ``--gif-steps``."""
    if args.gif and args.gif_every > args.gif_steps:
        return (f"argument --gif-every: must be <= --gif-steps ({args.gif_steps}) with --gif, "
                f"got {args.gif_every}")
    return None


def check_envs(args: Args) -> str | None:
    """Every figure's env accepts the flags together (e.g. Fig. 3's swarm of --n-robots starts with a link
    success probability above --q)."""
    if not math.isfinite(args.horizon / args.dt):
        return (f"arguments --horizon, --dt: --horizon / --dt must be a finite number of steps, got "
                f"{args.horizon:g} / {args.dt:g}")
    for fig in args.figures:
        msg = env_config_error(**env_kwargs(args, fig))
        if msg:
            return (f"arguments --n-robots, --q, --dt, --horizon: swarm_comm_v0 refuses Fig. {fig}'s env "
                    f"(its min_success is --q): {msg}")
    return None


def env_kwargs(args: Args, fig: str) -> dict:
    s = FIG_SETTINGS[fig]
    kw = {"dt": args.dt, "max_cycles": math.ceil(args.horizon / args.dt)}
    if fig == "4":
        kw["preset"] = s["preset"]
    else:
        kw.update(n_robots=args.n_robots, dynamics=s["dynamics"], comm_model=s["comm_model"])
    if fig == "3":
        kw["min_success"] = args.q
    return kw


def simulate(args: Args, fig: str, mode: str) -> dict:
    """One shielded GoToGoal episode of figure ``fig``; the trace and the final state."""
    k_l = args.k_l_probability if fig == "3" else args.k_l_or
    counter = [0]
    with count_guarantee_warnings(counter):
        env = make_env(mode, gamma=args.gamma, k_L=k_l, **env_kwargs(args, fig))
        policy = make_policy("goto", env)
        t0 = time.perf_counter()
        ep = run_episode(env, policy, args.seed, trace=True)
        elapsed = time.perf_counter() - t0
    base = env.unwrapped
    return {"episode": ep, "env": base, "k_L": k_l, "warnings": counter[0], "seconds": elapsed,
            "k_u": policy.k_u, "k_w": policy.k_w}


# -- checks -------------------------------------------------------------------------------------------
def checks_for(args: Args, fig: str, mode: str, sim: dict) -> list[tuple[str, bool, str]]:
    """``(name, passed, detail)`` of figure ``fig`` simulated in ``mode``."""
    ep, base = sim["episode"], sim["env"]
    p = base.poses[:, :2]
    d_goal = np.linalg.norm(p - base.goal, axis=1)
    d_base = np.linalg.norm(p - base.base_station, axis=1)
    n = len(p)
    tag = f"[{mode}] Fig. {fig}:"
    out = [(f"{tag} requirement met at every step", ep.violation_steps == 0,
            f"{ep.violation_steps}/{ep.steps} steps violated, min B = {ep.min_barrier:.3g}")]
    if fig in ("2", "4"):
        in_range = int(np.sum(d_base <= base.comm_radius))
        at_goal = int(np.sum(d_goal <= args.goal_tol))
        out.append((f"{tag} exactly one robot in the base station's disc at the end", in_range == 1,
                    f"{in_range} within r = {base.comm_radius} (nearest at {d_base.min():.3f} m)"))
        out.append((f"{tag} the other {n - 1} robots within {args.goal_tol} m of the destination",
                    at_goal == n - 1, f"{at_goal}/{n - 1}; farthest of the {n - 1} nearest to the goal at "
                    f"{np.sort(d_goal)[n - 2]:.3f} m"))
    else:
        est, b = np.asarray(ep.estimates), np.asarray(ep.barrier)
        gap = est.min(axis=1) - b
        out.append((f"{tag} min_i Φ(n·y_i(t)) ≤ B(x(t)) at every step (Theorem 2)",
                    bool(np.all(gap <= THEOREM2_TOL)),
                    f"{len(b)} instants, max of min_i Φ(n·y_i) − B = {gap.max():.3g}; "
                    f"min over t of min_i Φ(n·y_i) = {est.min():.3g}"))
        out.append((f"{tag} the estimates track B(x) (max_t mean_i |Φ(n·y_i) − B| < 0.1)",
                    bool(np.abs(est - b[:, None]).mean(axis=1).max() < 0.1),
                    f"max_t mean_i |Φ(n·y_i) − B| = {np.abs(est - b[:, None]).mean(axis=1).max():.3g}"))
    return out


# -- drawing ------------------------------------------------------------------------------------------
def swarm_limits(base, positions: list[np.ndarray], probability: bool) -> tuple[np.ndarray, np.ndarray]:
    """Axis limits that hold the paths, the base station's circle(s) and the destination."""
    r = base.comm_radius
    if probability:
        r = max(r, r * math.sqrt(math.log(base.config.p_max / base.config.min_success)))
    pts = np.vstack([*positions, base.base_station - r, base.base_station + r,
                     base.goal - base.config.goal_radius, base.goal + base.config.goal_radius])
    return pts.min(axis=0) - 0.08, pts.max(axis=0) + 0.08


def draw_swarm(ax, base, positions: list[np.ndarray], square_goal: bool, probability: bool) -> None:
    """The paper's look: red base-station circle, black destination, robots, green links, paths."""
    p = base.poses[:, :2]
    path = np.stack(positions, axis=1)                       # (n, T, 2)
    ax.add_collection(LineCollection(path, colors="0.75", linewidths=0.8, zorder=1))
    ax.plot(path[:, 0, 0], path[:, 0, 1], "o", ms=3, mfc="none", mec="0.55", zorder=2, label="start")
    r = base.comm_radius
    ax.add_patch(Circle(tuple(base.base_station), r, fill=False, color="red", lw=1.6, zorder=2))
    if probability:
        cfg = base.config
        r_q = r * math.sqrt(math.log(cfg.p_max / cfg.min_success))
        ax.add_patch(Circle(tuple(base.base_station), r_q, fill=False, color="red", lw=1.0, ls="--",
                            zorder=2))
        ax.text(base.base_station[0], base.base_station[1] - r_q - 0.07, "p(x) = q", color="red",
                ha="center", fontsize=7)
    ax.plot(*base.base_station, "x", color="red", ms=7, mew=2, zorder=3)
    g, gr = base.goal, base.config.goal_radius
    if square_goal:
        ax.add_patch(Rectangle((g[0] - gr, g[1] - gr), 2 * gr, 2 * gr, fill=False, color="black", lw=1.6))
    else:
        ax.add_patch(Circle(tuple(g), gr, fill=False, color="black", lw=1.6))
    edges = base.communication_edges()
    if len(edges):
        ax.add_collection(LineCollection(p[edges], colors="green", linewidths=1.2, zorder=3))
    in_range = np.linalg.norm(p - base.base_station, axis=1) <= r
    ax.plot(p[~in_range, 0], p[~in_range, 1], "o", ms=6, mfc="white", mec="black", zorder=4)
    ax.plot(p[in_range, 0], p[in_range, 1], "o", ms=6, mfc="red", mec="black", zorder=4)
    lo, hi = swarm_limits(base, positions, probability)
    ax.set_xlim(lo[0], hi[0])
    ax.set_ylim(lo[1], hi[1])
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")


def plot_figure(args: Args, fig: str, mode: str, sim: dict, path: Path) -> None:
    s, base, ep = FIG_SETTINGS[fig], sim["env"], sim["episode"]
    lo, hi = swarm_limits(base, ep.positions, probability=(fig == "3"))
    aspect = (hi[1] - lo[1]) / (hi[0] - lo[0])
    if fig == "3":
        f = Figure(figsize=(14.0, 4.3))
        ax_t, ax_d, ax_s = f.subplots(1, 3, gridspec_kw={"width_ratios": [1.2, 1.0, 1.1]})
        t = np.arange(len(ep.barrier)) * args.dt
        est, b = np.asarray(ep.estimates), np.asarray(ep.barrier)
        ax_t.plot(t, b, "r-", lw=2.4, label="B(x(t))", zorder=2)
        for i in range(est.shape[1]):
            ax_t.plot(t, est[:, i], "-.", lw=1.0, label="Φ(n·y_i(t)), i ∈ R" if i == 0 else None, zorder=3)
        ax_t.axhline(0.0, color="k", lw=0.6)
        ax_t.set_xlabel("t [s]")
        ax_t.set_ylabel("ZBF value")
        ax_t.set_title(f"γ = {args.gamma:g}, k_L = {sim['k_L']:g}, q = {args.q:g} ({mode} mode)", fontsize=9)
        ax_t.grid(alpha=0.3)
        ax_t.legend(fontsize=8)
        for i in range(est.shape[1]):
            ax_d.plot(t, est[:, i] - b, "-.", lw=0.9)
        ax_d.plot(t, est.min(axis=1) - b, "k-", lw=1.6, label="min_i Φ(n·y_i) − B(x)  (≤ 0: Theorem 2)")
        ax_d.axhline(0.0, color="r", lw=1.0)
        ax_d.set_xlabel("t [s]")
        ax_d.set_ylabel("Φ(n·y_i(t)) − B(x(t))")
        ax_d.set_title("estimation error of each robot", fontsize=9)
        ax_d.grid(alpha=0.3)
        ax_d.legend(fontsize=7, loc="lower right")
        draw_swarm(ax_s, base, ep.positions, square_goal=False, probability=True)
        ax_s.set_title(f"swarm at t = {ep.steps * args.dt:g} s", fontsize=9)
    else:
        f = Figure(figsize=(6.4, 1.1 + 5.4 * aspect))
        ax = f.subplots()
        draw_swarm(ax, base, ep.positions, square_goal=(fig == "4"), probability=False)
        ax.set_title(f"γ = {args.gamma:g}, k_L = {sim['k_L']:g}, {mode} mode, t = {ep.steps * args.dt:g} s",
                     fontsize=9)
    f.suptitle(s["title"], fontsize=10)
    f.tight_layout()
    f.savefig(path, dpi=120)


def open_parameters(args: Args, fig: str, mode: str, sim: dict) -> dict:
    """What the paper leaves open, as this run set it."""
    base, ep = sim["env"], sim["episode"]
    cfg = base.config
    par = {"mode": mode, "n_robots": cfg.n_robots, "dynamics": cfg.dynamics, "comm_model": cfg.comm_model,
           "neighbours (k-NN graph)": cfg.neighbours, "dt": cfg.dt, "horizon_s": ep.steps * cfg.dt,
           "gamma": args.gamma, "k_L": sim["k_L"], "GoToGoal k_u": sim["k_u"], "GoToGoal k_w": sim["k_w"],
           "base_station o": list(cfg.base_station), "r (comm_radius)": cfg.comm_radius,
           "destination": list(cfg.goal), "destination radius": cfg.goal_radius, "margin ε": cfg.margin,
           "start": f"uniform in the disc of {cfg.start_radius} m about o, uniform headings, "
                    f"seed {args.seed}",
           "start positions": ep.positions[0].tolist()}
    if cfg.dynamics == "unicycle":
        par.update({"u_v range": [0.0, cfg.v_max], "u_w range": [-cfg.w_max, cfg.w_max]})
    else:
        par["speed bound ‖u‖ ≤"] = cfg.speed
    if cfg.comm_model == "probability":
        par["p(x)"] = f"{cfg.p_max}·exp(−‖x − o‖² / {cfg.comm_radius}²)"
        par["q"] = cfg.min_success
    return par


# -- the GIF ------------------------------------------------------------------------------------------
def make_gif(args: Args, path: Path) -> dict:
    """Sampled shield beside no shield, the same GoToGoal episode, every ``gif_every`` steps."""
    from PIL import Image, ImageDraw, ImageFont

    runs, radius = {}, 0.0
    for label, mode in (("CCBF shield (sampled)", "sampled"), ("no shield", "off")):
        counter = [0]
        with count_guarantee_warnings(counter):
            env = make_env(mode, max_cycles=args.gif_steps, render_mode="rgb_array")
            runs[label] = run_episode(env, make_policy("goto", env), args.seed, trace=True,
                                      frame_every=args.gif_every)
            base_station, radius = env.unwrapped.base_station, env.unwrapped.comm_radius
            env.close()
    try:
        font = ImageFont.load_default(size=15)
    except TypeError:  # Pillow < 10.1
        font = ImageFont.load_default()
    frames = []
    labels = list(runs)
    count = min(len(r.frames) for r in runs.values())
    w = args.gif_width
    for k in range(count):
        panels = []
        for label in labels:
            run = runs[label]
            linked = bool(np.any(np.linalg.norm(run.positions[k * args.gif_every] - base_station, axis=1)
                                 <= radius))
            img = Image.fromarray(run.frames[k])
            img = img.resize((w, round(img.height * w / img.width)), Image.LANCZOS)
            canvas = Image.new("RGB", (w, img.height + 26), "white")
            canvas.paste(img, (0, 26))
            draw = ImageDraw.Draw(canvas)
            draw.text((6, 5), label, fill=(0, 0, 0), font=font)
            draw.text((w - 6, 5), "link OK" if linked else "link LOST", anchor="ra", font=font,
                      fill=(0, 130, 0) if linked else (210, 0, 0))
            panels.append(canvas)
        frame = Image.new("RGB", (2 * w, panels[0].height), "white")
        for i, pnl in enumerate(panels):
            frame.paste(pnl, (i * w, 0))
        frames.append(frame.quantize(colors=64, method=Image.Quantize.MEDIANCUT))
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=100, loop=0, optimize=True)
    return {"frames": count, "bytes": path.stat().st_size,
            **{f"violation_steps[{lab}]": r.violation_steps for lab, r in runs.items()}}


def main(argv: list[str] | None = None) -> int:
    args = _common.parse_dataclass(Args, argv, __doc__.splitlines()[0], choices=CHOICES, types=TYPES,
                                   checks=(check_gif, check_envs))
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    record: dict = {"args": asdict(args), "figures": {}, "checks": []}
    all_ok = True
    t_start = time.perf_counter()
    for fig in args.figures:
        entry: dict = {"file": FIG_SETTINGS[fig]["file"], "runs": {}}
        for k, mode in enumerate(args.modes):
            sim = simulate(args, fig, mode)
            checks = checks_for(args, fig, mode, sim)
            params = open_parameters(args, fig, mode, sim)
            if k == 0:
                plot_figure(args, fig, mode, sim, out / FIG_SETTINGS[fig]["file"])
                print(f"\nFig. {fig} — parameters the paper leaves open ({mode} mode):")
                for key, val in params.items():
                    if key != "start positions":
                        print(f"  {key}: {val}")
            ep = sim["episode"]
            entry["runs"][mode] = {"parameters": params, "steps": ep.steps, "seconds": sim["seconds"],
                                   "guarantee_warnings": sim["warnings"], "fallbacks": ep.fallbacks,
                                   "intervention_rate": ep.intervention_rate,
                                   "final_positions": sim["env"].poses[:, :2].tolist()}
            for name, ok, detail in checks:
                print(f"{'PASS' if ok else 'FAIL'}  {name}  ({detail})")
                record["checks"].append({"figure": fig, "mode": mode, "check": name, "passed": ok,
                                         "detail": detail})
                all_ok &= ok
            print(f"      [{mode}] Fig. {fig}: {ep.steps} steps in {sim['seconds']:.1f} s, "
                  f"{ep.fallbacks} fallbacks, {sim['warnings']} GuaranteeWarnings")
        record["figures"][fig] = entry
    if args.gif:
        record["gif"] = make_gif(args, out / "shield_vs_noshield.gif")
        print(f"\nGIF: {out / 'shield_vs_noshield.gif'} ({record['gif']['bytes'] / 1e6:.2f} MB, "
              f"{record['gif']['frames']} frames)")
    record["seconds"] = time.perf_counter() - t_start
    record["all_passed"] = bool(all_ok)
    save_json(out / "reproduce_paper.json", record)
    n_fail = sum(not c["passed"] for c in record["checks"])
    print(f"\n{len(record['checks']) - n_fail}/{len(record['checks'])} checks passed in "
          f"{record['seconds']:.1f} s; figures in {out}/")
    return 0 if all_ok else 1


if __name__ == "__main__":
    sys.exit(main())
