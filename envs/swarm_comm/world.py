"""The physics of ``swarm_comm_v0``: robot model, base-station link, safety barrier, start positions.

The env integrates only with ``dynamics.step`` from :mod:`ccbf_marl.dynamics`, the same call the shield
predicts with, and owns the safety specification as a :mod:`ccbf_marl.barriers` barrier.
"""

from __future__ import annotations

import math

import numpy as np

from ccbf_marl.barriers import ConsensusBarrier, GaussianLink, or_constraint, probability_constraint
from ccbf_marl.dynamics import Dynamics, SingleIntegrator, Unicycle
from ccbf_marl.types import BoolArray, FloatArray, States
from envs.swarm_comm.config import SwarmCommConfig


def make_dynamics(cfg: SwarmCommConfig) -> Dynamics:
    """``Unicycle(v_max, w_max)`` or ``SingleIntegrator(speed)``, as ``cfg.dynamics`` says."""
    if cfg.dynamics == "unicycle":
        return Unicycle(cfg.v_max, cfg.w_max)
    return SingleIntegrator(cfg.speed)


def make_barrier(cfg: SwarmCommConfig) -> ConsensusBarrier:
    """The swarm requirement as a barrier ``B(x)``, ``B ≥ 0`` ⟺ the requirement holds (up to ``margin``).

    ``disk``: ``B = Σ_i max(r² − ‖p_i − o‖², 0) − margin`` (at least one robot within ``comm_radius``,
    §V-A). ``probability``: ``B = 1 − Π_i(1 − p_i) − min_success − margin`` with the Gaussian link
    ``p_i = p_max·exp(−‖p_i − o‖²/comm_radius²)`` (§V-B).

    The margin must be one the float arithmetic of ``n_robots`` robots can honour
    (:meth:`~ccbf_marl.barriers.ConsensusBarrier.check_margin` raises a ``ConfigError`` naming the smallest).
    """
    if cfg.comm_model == "disk":
        barrier = or_constraint(cfg.base_station, cfg.comm_radius, cfg.margin)
    else:
        link = GaussianLink(cfg.base_station, cfg.comm_radius, cfg.p_max)
        barrier = probability_constraint(link, cfg.min_success, cfg.margin)
    barrier.check_margin(cfg.n_robots)
    return barrier


def sample_start(rng: np.random.Generator, cfg: SwarmCommConfig) -> States:
    """``(n, 3)`` poses uniform in the disc of ``start_radius`` about the base station, headings uniform
    in ``[-π, π)``."""
    n = cfg.n_robots
    r = cfg.start_radius * np.sqrt(rng.random(n))
    a = rng.uniform(-np.pi, np.pi, n)
    poses = np.empty((n, 3))
    poses[:, 0] = cfg.base_station[0] + r * np.cos(a)
    poses[:, 1] = cfg.base_station[1] + r * np.sin(a)
    poses[:, 2] = rng.uniform(-np.pi, np.pi, n)
    return poses


def link_status(sq_dist_base: FloatArray, cfg: SwarmCommConfig) -> tuple[BoolArray, FloatArray]:
    """Per-robot link to the base station from the squared distances ``(n,)``.

    Returns:
        ``in_range`` ``(n,)`` bool (disk: ``d ≤ comm_radius``; probability: ``p_i ≥ min_success``) and
        ``link`` ``(n,)`` float64 (disk: 1.0/0.0; probability: ``p_i = p_max·exp(−d²/comm_radius²)``).
    """
    if cfg.comm_model == "disk":
        in_range = sq_dist_base <= cfg.comm_radius**2
        return in_range, in_range.astype(np.float64)
    p = cfg.p_max * np.exp(-sq_dist_base / cfg.comm_radius**2)
    return p >= cfg.min_success, p


def requirement_met(in_range: BoolArray, link: FloatArray, cfg: SwarmCommConfig) -> bool:
    """The swarm requirement, computed directly (not through the barrier and its margin).

    Disk: at least one robot within ``comm_radius``. Probability: ``1 − Π_i(1 − p_i) ≥ min_success``,
    with the product as ``exp(Σ log1p(−p_i))`` so that many small ``p_i`` lose no precision.
    """
    if cfg.comm_model == "disk":
        return np.count_nonzero(in_range) > 0
    # (Python's sum over a list: numpy's reduction machinery costs more than this, once per env step)
    return -math.expm1(sum(np.log1p(-link).tolist())) >= cfg.min_success


def to_robot_frame(dx: FloatArray, dy: FloatArray, c: FloatArray, s: FloatArray, clip: float):
    """A world-frame offset ``(dx, dy)`` in the frame of a robot with heading ``(c, s) = (cos θ, sin θ)``
    (rotated by ``−θ``), each component clipped to ``±clip``. Arrays or scalars: the observations call it
    on arrays, the compiled mirror (``world_kernels``) its numba twin on scalars."""
    return (np.minimum(np.maximum(c * dx + s * dy, -clip), clip),
            np.minimum(np.maximum(c * dy - s * dx, -clip), clip))


def pose_terms(poses: States, goal: FloatArray, base: FloatArray, cfg: SwarmCommConfig):
    """What the env and its batched twin derive from the poses before the graph: ``(cos θ, sin θ)``,
    the distance to the goal, the base-station link (:func:`link_status`) and the squared distance to
    the base station, all ``(n,)``."""
    cos_sin = (np.cos(poses[:, 2]), np.sin(poses[:, 2]))
    d_goal = np.hypot(poses[:, 0] - goal[0], poses[:, 1] - goal[1])
    rb = poses[:, :2] - base
    sq_base = np.einsum("ij,ij->i", rb, rb)
    in_range, link = link_status(sq_base, cfg)
    return cos_sin, d_goal, in_range, link, sq_base
