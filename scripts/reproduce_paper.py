"""Reproduce Figs. 2, 3 and 4 of the CCBF paper on ``swarm_comm_v0`` and check what they show.

* Fig. 2 — OR constraint (§V-A), single integrators, γ = k_L = 5, GoToGoal: one robot stays in the
  base station's disc, the others reach the destination.
* Fig. 3 — probability constraint (§V-B), single integrators, γ = 5, k_L = 20, q = 0.1: the true
  ``B(x(t))`` (solid red) against every robot's ``Φ(n·y_i(t))`` (dash-dotted), and the bound of
  Theorem 2, ``min_i Φ(n·y_i(t)) ≤ B(x(t))``, at every step.
* Fig. 4 — 8 unicycles, |N_i| = 3, u_v ∈ [0, 0.1], u_w ∈ [−1, 1] (``preset="paper_fig4"``), OR
  constraint, the paper's §VI law (``agents.TransferGoToGoal``, eqs. 28–32): one robot stays in range
  and slides to the boundary point nearest the destination, seven reach the destination.

Besides what each figure shows, every run is replayed from its recorded states with the paper's formulas
written out here, independently of the library: ``Σ_i y_i = Σ_i φ_i`` to 1e-9 (relative), Theorems 1 and
2 to 1e-12 at every step, eq. (16) by its closed form to 1e-9 (continuous mode) or the sampled condition
with its rounding slack (sampled mode), and the input bounds.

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

TRACK_TOL = 1e-3      # Fig. 3: |Φ(n·y_i) − B(x)| of every robot after the transient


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
    fig4_policy: str = "transfer"
    """Fig. 4's law: ``transfer`` (the paper's §VI, agents.TransferGoToGoal) or ``goto`` (GoToGoal, to
    compare: steers toward k_i and leaves the shield to slow it)"""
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
CHOICES = {"modes": ("continuous", "sampled"), "figures": tuple(FIG_SETTINGS),
           "fig4_policy": ("transfer", "goto")}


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


class Recorder:
    """What the checks replay, at reset and after every step (``run_episode``'s ``on_step``): poses, every
    robot's consensus value y and φ, B(x), and each step's nominal and filtered actions."""

    def __init__(self, env) -> None:
        self.env = env
        self.x, self.y, self.phi, self.b, self.u_nom, self.u = [], [], [], [], [], []

    def __call__(self, infos: dict) -> None:
        base, core, agents = self.env.unwrapped, self.env.core, self.env.possible_agents
        if self.x:                                                     # (after a step, not the reset)
            self.u_nom.append(np.array([infos[a]["shield_action_nominal"] for a in agents], dtype=float))
            self.u.append(np.array([infos[a]["shield_action_filtered"] for a in agents], dtype=float))
        self.x.append(base.poses.copy())
        self.y.append(np.array(core.y, dtype=float).reshape(len(agents), -1))
        self.phi.append(np.array(core.consensus.phi, dtype=float).reshape(len(agents), -1))
        self.b.append(float(base.barrier_value()))

    def arrays(self) -> dict:
        return {k: np.asarray(getattr(self, k)) for k in ("x", "y", "phi", "b", "u_nom", "u")}


POLICIES = {"2": "goto", "3": "goto"}   # Fig. 4: --fig4-policy (default: the §VI law, eqs. 28–32)

# where a figure of this run differs from the paper's, and why (printed with the parameters)
DIFFERENCES = {
    "all": ["time is discrete (dt = {dt} s): continuous mode enforces eq. (16) once per step, sampled "
            "mode the exact condition between steps (docs/design.md §3); the paper's figures are "
            "continuous-time",
            "start positions, r, the destination and the horizon are not in the paper: this run's are "
            "printed above"],
    "2": ["single integrators with ‖u‖ ≤ {speed} m/s and the go-to-goal law k_u(o − x_i) (the paper gives "
          "neither bound nor law for §V)"],
    "3": ["single integrators as in Fig. 2; q = {q}, p(x) = p_max·e^(−‖x − o‖²/r²) with p_max = {p_max}"],
    "4": ["the graph is the undirected union of each robot's 3 nearest (a doubly stochastic W needs "
          "symmetric links); the paper says |N_i| = 3"],
}   # Fig. 4 runs the paper's §VI law (eqs. 28–32)


def simulate(args: Args, fig: str, mode: str) -> dict:
    """One shielded episode of figure ``fig`` (its policy: :data:`POLICIES`); the trace, the recorded
    states and actions, and the final state."""
    k_l = args.k_l_probability if fig == "3" else args.k_l_or
    counter = [0]
    with count_guarantee_warnings(counter):
        env = make_env(mode, gamma=args.gamma, k_L=k_l, **env_kwargs(args, fig))
        policy = make_policy(args.fig4_policy if fig == "4" else POLICIES[fig], env)
        rec = Recorder(env)
        t0 = time.perf_counter()
        ep = run_episode(env, policy, args.seed, trace=True, on_step=rec)
        elapsed = time.perf_counter() - t0
    base = env.unwrapped
    return {"episode": ep, "env": base, "k_L": k_l, "warnings": counter[0], "seconds": elapsed,
            "k_u": policy.k_u, "k_w": policy.k_w, "policy": type(policy).__name__, "rec": rec.arrays(),
            "gain": dict(env.core.gain),
            "margin": float(env.barrier.margin), "gamma": float(env.gamma)}


# -- checks -------------------------------------------------------------------------------------------
# The formulas below are written out from the paper (eqs. 9, 16, 20; §V-B), independently of the code under
# test, so that a check replays the run rather than re-running the library.
def outer_ref(c: np.ndarray, cfg, eps: float) -> tuple[np.ndarray, np.ndarray]:
    """Φ(c) and Φ'(c): the OR constraint's ``c − ε``; the probability constraint's ``1 − q − ε − e^c``."""
    if cfg.comm_model == "disk":
        return c - eps, np.ones_like(c)
    return 1.0 - cfg.min_success - eps - np.exp(c), -np.exp(c)


def phi_grad_ref(p: np.ndarray, cfg) -> np.ndarray:
    """``∂φ_i/∂p_i`` ``(n, 2)``: ``−2(p − o)`` inside the disc (eq. 20), 0 outside; for the probability
    constraint, φ = log(1 − p_max·e^{−‖p − o‖²/r²}): ``2P(p − o)/(r²(1 − P))``."""
    d = p - np.asarray(cfg.base_station, dtype=float)
    q2 = np.einsum("ic,ic->i", d, d)
    r2 = float(cfg.comm_radius) ** 2
    if cfg.comm_model == "disk":
        return np.where((q2 <= r2)[:, None], -2.0 * d, 0.0)
    P = cfg.p_max * np.exp(-q2 / r2)
    return (2.0 * P / (r2 * (1.0 - P)))[:, None] * d


def qp_ref(x: np.ndarray, u_nom: np.ndarray, a: np.ndarray, b: np.ndarray, cfg) -> np.ndarray:
    """Eq. (16)'s QP ``min ‖u − u_nom‖² s.t. a·ṗ ≥ b`` and the input set, in closed form per robot:
    the unicycle's speed interval (``ṗ = v·(cos θ, sin θ)``; ω is not constrained), or the single
    integrator's disc ∩ half-plane. An empty set gives the fallback, zero speed."""
    if cfg.dynamics == "unicycle":
        v = np.clip(u_nom[:, 0], 0.0, cfg.v_max)
        w = np.clip(u_nom[:, 1], -cfg.w_max, cfg.w_max)
        av = np.einsum("ic,ic->i", a, np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], axis=1))
        out = np.empty_like(v)
        for i in range(len(v)):
            lo, hi = 0.0, cfg.v_max
            if av[i] > 0:
                lo = max(lo, b[i] / av[i])
            elif av[i] < 0:
                hi = min(hi, b[i] / av[i])
            feasible = lo <= hi if av[i] != 0 else b[i] <= 0
            out[i] = min(max(v[i], lo), hi) if feasible else 0.0
        return np.stack([out, w], axis=1)
    s = cfg.speed
    out = np.empty_like(u_nom)
    for i in range(len(u_nom)):
        u = u_nom[i] * min(1.0, s / max(np.linalg.norm(u_nom[i]), 1e-300))   # the disc
        ai, aa = a[i], float(a[i] @ a[i])
        if ai @ u >= b[i] or aa == 0.0:
            out[i] = u if ai @ u >= b[i] else 0.0
            continue
        line = u_nom[i] + (b[i] - ai @ u_nom[i]) / aa * ai                    # onto a·u = b
        if np.linalg.norm(line) <= s:
            out[i] = line
            continue
        foot = b[i] / aa * ai                                                 # the line meets the circle
        half2 = s * s - foot @ foot
        if half2 < 0:
            out[i] = 0.0
            continue
        t = np.array([-ai[1], ai[0]]) / np.sqrt(aa) * np.sqrt(half2)
        ends = (foot + t, foot - t)
        out[i] = min(ends, key=lambda e: np.linalg.norm(e - u_nom[i]))
    return out


def replay_checks(args: Args, fig: str, mode: str, sim: dict, tag: str) -> list[tuple[str, bool, str]]:
    """The checks at the precision the maths gives (sum, Theorems 1–2, the QP or the sampled condition,
    the input bounds), at every step, from the recorded states (module docstring)."""
    r, cfg, eps = sim["rec"], sim["env"].config, sim["margin"]
    y, phi, b, x, u_nom, u = r["y"], r["phi"], r["b"], r["x"], r["u_nom"], r["u"]
    n = y.shape[1]
    out = []
    scale = max(1.0, float(np.abs(phi).sum(axis=1).max()))
    sum_err = float(np.abs(y.sum(axis=1) - phi.sum(axis=1)).max())
    out.append((f"{tag} Σ_i y_i = Σ_i φ_i at every step", sum_err <= 1e-9 * scale,
                f"max |Σ y − Σ φ| = {sum_err:.2e} (tolerance {1e-9 * scale:.1e})"))
    est = outer_ref(n * y, cfg, eps)[0].sum(axis=2)                               # (T+1, n)
    t1 = float((est.mean(axis=1) - b - 1e-12 * np.maximum(1.0, np.abs(b))).max())
    out.append((f"{tag} mean_i Φ(n·y_i) ≤ B(x) at every step (Theorem 1)", t1 <= 0.0,
                f"max of mean_i Φ(n·y_i) − B − slack = {t1:.2e}"))
    t2 = float((est.min(axis=1) - b - 1e-12).max())
    out.append((f"{tag} min_i Φ(n·y_i) ≤ B(x) at every step (Theorem 2)", t2 <= 0.0,
                f"max of min_i Φ(n·y_i) − B − 1e-12 = {t2:.2e}"))
    if mode == "continuous":
        worst = 0.0
        for t in range(len(u)):
            grad = outer_ref(n * y[t], cfg, eps)[1]                              # (n, M·l), M·l = 1
            a = grad[:, :1] * phi_grad_ref(x[t, :, :2], cfg)
            bt = -sim["gamma"] * est[t]
            worst = max(worst, float(np.abs(qp_ref(x[t], u_nom[t], a, bt, cfg) - u[t]).max()))
        out.append((f"{tag} eq. (16) replayed by an independent closed form", worst <= 1e-9,
                    f"max |u − u_replayed| = {worst:.2e} over {len(u)} steps"))
    else:
        rho = math.exp(-n * sim["gamma"] * cfg.dt)
        w = y[1:] - phi[1:] + phi[:-1]                                            # y⁺ = w + φ⁺ − φ
        lhs = outer_ref(n * y[1:], cfg, eps)[0].sum(axis=2)
        rhs = rho * outer_ref(n * w, cfg, eps)[0].sum(axis=2)
        spread = n * (np.abs(w) + np.abs(phi[1:])).sum(axis=2)
        slack = 1e-12 * np.maximum(1.0, np.abs(lhs) + np.abs(rhs) + spread)
        gap = float((rhs - lhs - slack).max())
        out.append((f"{tag} the sampled condition Φ(n·y⁺) ≥ e^(−nγdt)·Φ(n·w) at every robot-step",
                    gap <= 0.0, f"max of ρΦ(n·w) − Φ(n·y⁺) − slack = {gap:.2e}"))
    if cfg.dynamics == "unicycle":
        ok = bool(np.isfinite(u).all() and (u[..., 0] >= 0).all() and (u[..., 0] <= cfg.v_max).all()
                  and (np.abs(u[..., 1]) <= cfg.w_max).all())
        out.append((f"{tag} u_v ∈ [0, {cfg.v_max}], u_w ∈ [−{cfg.w_max}, {cfg.w_max}] at every step", ok,
                    f"u_v in [{u[..., 0].min():.3g}, {u[..., 0].max():.3g}], "
                    f"|u_w| ≤ {np.abs(u[..., 1]).max():.3g}"))
    return out


REACH_TOL = 0.05   # the robots other than the anchor end within this of the destination's centre
ANCHOR_TOL = 1e-3  # the anchor ends within this of the boundary point nearest the destination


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
        o, g = np.asarray(base.base_station, float), np.asarray(base.goal, float)
        corner = o + base.comm_radius * (g - o) / np.linalg.norm(g - o)          # nearest the destination
        anchor = int(np.argmin(d_base))
        miss = float(np.linalg.norm(p[anchor] - corner))
        out.append((f"{tag} the robot in range ends within {ANCHOR_TOL} m of the boundary point nearest the "
                    "destination", in_range == 1 and miss <= ANCHOR_TOL,
                    f"{miss:.2e} m from {np.round(corner, 4).tolist()}"))
        others = np.delete(np.linalg.norm(np.asarray(ep.positions) - g, axis=2), anchor, axis=1).max(axis=1)
        inside = np.flatnonzero(others <= REACH_TOL)
        when = f"from t = {inside[0] * args.dt:.2f} s" if inside.size else "never"
        out.append((f"{tag} the other {n - 1} robots within {REACH_TOL} m of the destination by t = "
                    f"{ep.steps * args.dt:g} s", bool(others[-1] <= REACH_TOL),
                    f"farthest at {others[-1]:.2e} m at the end; all within {REACH_TOL} m {when}"))
    else:
        est, b = np.asarray(ep.estimates), np.asarray(ep.barrier)
        late = est[len(b) // 2:] - b[len(b) // 2:, None]                        # after the transient
        track = float(np.abs(late).max())
        out.append((f"{tag} every robot's estimate tracks B(x) after the transient (t ≥ "
                    f"{(len(b) // 2) * args.dt:g} s: max_i |Φ(n·y_i) − B| ≤ {TRACK_TOL})", track <= TRACK_TOL,
                    f"max over t ≥ {(len(b) // 2) * args.dt:g} s and i of |Φ(n·y_i) − B| = {track:.2e}"))
        cfg = base.config
        link = cfg.p_max * np.exp(-d_base ** 2 / cfg.comm_radius ** 2)           # p(x) of §V-B
        success = float(1.0 - np.prod(1.0 - link))
        # the constraint ends active: 1 − Π(1 − p_i) = q + ε (ε = 1e-6, the barrier's margin) to 1e-9
        eps = sim["margin"]
        out.append((f"{tag} the final success probability is q + ε to 1e-9 (the constraint is active)",
                    abs(success - args.q - eps) <= 1e-9,
                    f"1 − Π(1 − p_i) = {success:.10f}, q = {args.q}, ε = {eps:g}"))
    out += replay_checks(args, fig, mode, sim, tag)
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
        ax.set_title(f"{sim['policy']}, γ = {args.gamma:g}, k_L = {sim['k_L']:g}, {mode} mode, "
                     f"t = {ep.steps * args.dt:g} s", fontsize=9)
    f.suptitle(s["title"], fontsize=10)
    f.tight_layout()
    f.savefig(path, dpi=120)


def open_parameters(args: Args, fig: str, mode: str, sim: dict) -> dict:
    """What the paper leaves open, as this run set it."""
    base, ep = sim["env"], sim["episode"]
    cfg = base.config
    par = {"mode": mode, "n_robots": cfg.n_robots, "dynamics": cfg.dynamics, "comm_model": cfg.comm_model,
           "neighbours (k-NN graph)": cfg.neighbours, "dt": cfg.dt, "horizon_s": ep.steps * cfg.dt,
           "gamma": args.gamma, "k_L": sim["k_L"], "policy": sim["policy"], "k_u": sim["k_u"],
           "k_w": sim["k_w"],
           "base_station o": list(cfg.base_station), "r (comm_radius)": cfg.comm_radius,
           "destination": list(cfg.goal), "destination radius": cfg.goal_radius, "margin ε": cfg.margin,
           "start": f"uniform in the disc of {cfg.start_radius} m about o, uniform headings, "
                    f"seed {args.seed}",
           "start positions": ep.positions[0].tolist()}
    g = sim["gain"]
    if mode == "continuous" and g["edge_steps"]:
        share = g["capped"] / g["edge_steps"]
        par["k_L as run"] = (f"{sim['k_L']:g} (eq. 15's Euler weight k_L·dt) on {100 * (1 - share):.1f} % "
                             f"of link-steps; the cap 1/(1 + max(deg_i, deg_j)) on {100 * share:.1f} % "
                             f"(effective k_L ≥ {g['min_k_L']:.3g})")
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
                cfg = sim["env"].config
                print(f"Fig. {fig} — where it differs from the paper's, and why:")
                for line in DIFFERENCES["all"] + DIFFERENCES[fig]:
                    print("  - " + line.format(dt=cfg.dt, speed=cfg.speed, q=args.q, p_max=cfg.p_max))
                if "k_L as run" in params:
                    print(f"  - consensus gain: k_L as run = {params['k_L as run']}")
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
