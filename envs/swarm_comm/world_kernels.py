"""Compiled per-robot passes of the ``swarm_comm_v0`` step (numba, optional: ``pip install ccbf-marl[fast]``):
the numpy step's forty-odd small array calls, each with its overhead at n = 8 and its own pass over memory
at E·n = 8192, as two loops:

* :func:`advance` — clip the action, move on the exact arc, then the pose terms (``cos θ``, ``sin θ``, the
  distance to the goal, the base-station link) and the three reward terms;
* :func:`observe` — the observation rows of :mod:`envs.swarm_comm.observations`, written into a caller's
  buffer (the SB3 adapter appends the shield's fields in the same buffer).

They are the numba backend's mirror (docs/design.md §4) of :meth:`ccbf_marl.dynamics.Unicycle.clip` and
``step``, :func:`envs.swarm_comm.world.pose_terms`, :func:`envs.swarm_comm.rewards.total` and
:func:`envs.swarm_comm.observations.observe_all`; ``tests/envs/test_world_kernels.py`` and
``tests/test_backends.py`` hold them to those (within 1e-10). The arc is the one the compiled filter
predicts with. Unicycle only: the single integrator keeps the numpy path.
"""

from __future__ import annotations

import math

import numpy as np

from ccbf_marl import threads
from ccbf_marl.kernels import arc, wrap_angle  # the reference's formulas (ccbf_marl.dynamics), compiled
from envs.swarm_comm import rewards, world
from envs.swarm_comm.world import link_status

# the reference's formulas, compiled below
to_robot_frame, progress, arrival, effort2 = world.to_robot_frame, rewards.progress, rewards.arrival, \
    rewards.effort2

try:
    import numba
except ImportError:  # pragma: no cover - exercised where numba is absent
    numba = None

HAVE_NUMBA = numba is not None


def score(x, y, v, w, d_prev, reached, P):
    """One robot at its new position ``(x, y)`` after moving with ``(v, w)``: ``(distance to the goal, q²
    to the base station, first arrival, reward)``; ``P`` = :func:`advance_params`."""
    p = P[0]
    d = np.hypot(x - p["goal_x"], y - p["goal_y"])
    rx, ry = x - p["base_x"], y - p["base_y"]
    paid, now_reached = arrival(d, p["goal_radius"], reached, p["arrival_bonus"])   # (rewards.total's order)
    reward = (progress(d_prev, d, p["progress_coef"]) + paid
              + effort2(v / p["v_max"], w / p["w_max"], p["effort_coef"]))
    return d, rx * rx + ry * ry, now_reached, reward


def _advance(poses, u, frozen, d_prev, reached, P, out_poses, out_f, out_b):
    """One period for every row (module docstring); ``reached`` is updated in place.

    ``P`` = :func:`advance_params`; ``out_f`` rows: cos θ⁺, sin θ⁺, distance to the goal, link (disk;
    probability: filled by the caller), reward, q² (squared distance to the base station); ``out_b`` rows:
    in range (disk), clipped.
    """
    p = P[0]
    dt, vmax, wmax, disk, r2 = p["dt"], p["v_max"], p["w_max"], p["disk"], p["comm_r2"]
    for i in range(poses.shape[0]):
        v_raw, w_raw = u[i, 0], u[i, 1]
        v = min(max(v_raw, 0.0), vmax)
        w = min(max(w_raw, -wmax), wmax)
        out_b[1, i] = v != v_raw or w != w_raw
        if frozen[i]:                       # a failed robot stops (after the clip is counted)
            v, w = 0.0, 0.0
        th = poses[i, 2]
        dx, dy = arc(w, th, dt)
        x, y = poses[i, 0] + v * dx, poses[i, 1] + v * dy
        th = wrap_angle(th + w * dt)
        out_poses[i, 0], out_poses[i, 1], out_poses[i, 2] = x, y, th
        out_f[0, i], out_f[1, i] = math.cos(th), math.sin(th)
        d, q2, now_reached, reward = score(x, y, v, w, d_prev[i], reached[i], P)
        out_f[2, i], out_f[4, i], out_f[5, i] = d, reward, q2
        reached[i] = now_reached
        if disk:   # (probability: the caller turns q² into p = p_max·exp(−q²/R²) with numpy's exp)
            inside = q2 <= r2
            out_b[0, i], out_f[3, i] = inside, 1.0 if inside else 0.0


def obs_row(out, i, x, y, c, s, goal, base, link, rel, mask, clip):
    """Row ``i`` of the observations into ``out[i, :7 + 3k]`` (layout of :mod:`envs.swarm_comm.observations`):
    the robot at ``(x, y)`` with heading ``(c, s) = (cos θ, sin θ)``, its neighbours' offsets ``rel[i]``
    and ``mask[i]``."""
    k = mask.shape[1]
    out[i, 0], out[i, 1] = c, s
    out[i, 2], out[i, 3] = to_robot_frame(goal[0] - x, goal[1] - y, c, s, clip)
    out[i, 4], out[i, 5] = to_robot_frame(base[0] - x, base[1] - y, c, s, clip)
    out[i, 6] = link
    for j in range(k):
        out[i, 7 + 2 * j], out[i, 8 + 2 * j] = to_robot_frame(rel[i, j, 0], rel[i, j, 1], c, s, clip)
        out[i, 7 + 2 * k + j] = 1.0 if mask[i, j] else 0.0


def _observe(poses, cos, sin, goal, base, link, rel, mask, clip, out):
    """Observation rows into ``out[:, :7 + 3k]`` (layout of :mod:`envs.swarm_comm.observations`)."""
    for i in range(mask.shape[0]):
        obs_row(out, i, poses[i, 0], poses[i, 1], cos[i], sin[i], goal, base, link[i], rel, mask, clip)


def _advance_blocks(blocks, poses, u, frozen, d_prev, reached, P, out_poses, out_f, out_b):
    """:func:`_advance` on ``blocks`` contiguous blocks of rows, one per thread (:mod:`ccbf_marl.threads`)."""
    size = -(-poses.shape[0] // blocks)
    for b in numba.prange(blocks):
        r = slice(b * size, (b + 1) * size)
        _advance(poses[r], u[r], frozen[r], d_prev[r], reached[r], P, out_poses[r], out_f[:, r], out_b[:, r])


def _observe_blocks(blocks, poses, cos, sin, goal, base, link, rel, mask, clip, out):
    """:func:`_observe` on ``blocks`` contiguous blocks of rows, one per thread."""
    size = -(-poses.shape[0] // blocks)
    for b in numba.prange(blocks):
        r = slice(b * size, (b + 1) * size)
        _observe(poses[r], cos[r], sin[r], goal, base, link[r], rel[r], mask[r], clip, out[r])


if HAVE_NUMBA:
    inline = numba.njit(cache=True, inline="always")   # (why inlined: ccbf_marl.kernels)
    to_robot_frame, progress = inline(world.to_robot_frame), inline(rewards.progress)
    arrival, effort2 = inline(rewards.arrival), inline(rewards.effort2)
    score, obs_row = inline(score), inline(obs_row)
    _advance, _observe = numba.njit(cache=True)(_advance), numba.njit(cache=True)(_observe)
    _advance_blocks = numba.njit(cache=True, parallel=True)(_advance_blocks)
    _observe_blocks = numba.njit(cache=True, parallel=True)(_observe_blocks)


ADVANCE_PARAMS = np.dtype([(name, np.bool_ if name == "disk" else np.float64) for name in (
    "dt", "v_max", "w_max", "disk", "comm_r2", "goal_radius", "progress_coef", "arrival_bonus", "effort_coef",
    "goal_x", "goal_y", "base_x", "base_y")])


def advance_params(cfg, goal, base) -> np.ndarray:
    """The constants :func:`advance` needs, one record of :data:`ADVANCE_PARAMS` made once per env (one
    argument to dispatch, read by field name)."""
    rec = np.zeros(1, dtype=ADVANCE_PARAMS)
    rec[0] = (cfg.dt, cfg.v_max, cfg.w_max, cfg.comm_model == "disk", float(cfg.comm_radius) ** 2,
              cfg.goal_radius, cfg.progress_coef, cfg.arrival_bonus, cfg.effort_coef, *goal[:2], *base[:2])
    return rec


def advance(poses, u, frozen, cfg, params, d_prev, reached) -> tuple:
    """Clip, move and score every row in one pass (unicycle; module docstring). Returns ``(poses⁺, the
    terms of :func:`envs.swarm_comm.world.pose_terms` in its order, reward, clipped)``, arrays ``(N,)``
    but the poses ``(N, 3)``.

    Args:
        poses: ``(N, 3)`` poses; u: ``(N, 2)`` finite actions (clipped here); frozen: ``(N,)`` bool, rows
            that stand still whatever their action (failed robots).
        cfg: the env's :class:`~envs.swarm_comm.config.SwarmCommConfig`; params: its
            :func:`advance_params`.
        d_prev: ``(N,)`` distances to the goal before the move. reached: ``(N,)`` bool, robots already
            paid the arrival bonus; updated in place.
    """
    N = poses.shape[0]
    out_poses, f, b = np.empty((N, 3)), np.empty((6, N)), np.empty((2, N), dtype=np.bool_)
    threads.run(_advance, _advance_blocks, N, (poses, u, frozen, d_prev, reached, params, out_poses, f, b))
    # (probability model: numpy's vectorised exp may differ from libm's by an ulp; taking numpy's keeps the
    # link bit-identical to the numpy path, world.link_status, which the requirement and the cost read)
    in_range, link = (b[0], f[3]) if cfg.comm_model == "disk" else link_status(f[5], cfg)
    return out_poses, ((f[0], f[1]), f[2], in_range, link, f[5]), f[4], b[1]


def observe(poses, cos_sin, goal, base, link, nb, obs_clip, out) -> np.ndarray:
    """Fill ``out[:, :7 + 3k]`` (float32, possibly wider) with the observations; returns ``out``."""
    threads.run(_observe, _observe_blocks, poses.shape[0],
                (poses, cos_sin[0], cos_sin[1], goal, base, link, nb.rel, nb.mask, float(obs_clip), out))
    return out
