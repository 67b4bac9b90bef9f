"""Per-robot rewards of ``swarm_comm_v0``: three terms, none for safety (the ``cost`` info carries it).

With ``d_i`` the distance from robot i to the goal centre and ``u_i`` the applied (clipped) action,

    r_i = progress_coef·(d_i⁻ − d_i)                               potential-based progress
        + arrival_bonus·[first step of the episode with d_i ≤ goal_radius]
        − effort_coef·Σ_c (u_ic / s_c)²                            control effort

where ``s = (v_max, w_max)`` for the unicycle (``(v/v_max)² + (ω/w_max)²``) and ``s = (speed, speed)`` for
the single integrator (``(‖u‖/speed)²``). The progress term is ``F = Φ(s') − Φ(s)`` with the potential
``Φ = −progress_coef·d``, so it does not change which policies are optimal (Ng et al., 1999).
"""

from __future__ import annotations

import numpy as np

from ccbf_marl.types import BoolArray, Controls, FloatArray


# Each term is a function of numpy ufuncs that works on arrays (the numpy step) and on scalars (the
# compiled step of world_kernels calls its numba twin), so the reward is written once.
def progress(d_prev: FloatArray, d_now: FloatArray, coef: float) -> FloatArray:
    """``coef·(d_prev − d_now)``."""
    return coef * (d_prev - d_now)


def arrival(d_now: FloatArray, goal_radius: float, reached: BoolArray, bonus: float
            ) -> tuple[FloatArray, BoolArray]:
    """The once-per-episode arrival bonus: the bonus paid this step and the updated ``reached`` (the
    robots paid so far)."""
    first = np.logical_and(d_now <= goal_radius, np.logical_not(reached))
    return bonus * first, np.logical_or(reached, first)


def effort2(zv: FloatArray, zw: FloatArray, coef: float) -> FloatArray:
    """``−coef·(zv² + zw²)`` for the two scaled controls ``z_c = u_c / scale_c``."""
    return -coef * (zv * zv + zw * zw)


def effort(u: Controls, scale: FloatArray, coef: float) -> FloatArray:
    """``−coef·Σ_c (u_c / scale_c)²``, ``(n,)`` (both models have two controls)."""
    return effort2(u[:, 0] / scale[0], u[:, 1] / scale[1], coef)


def total(d_prev: FloatArray, d_now: FloatArray, reached: BoolArray, u: Controls, scale: FloatArray,
          cfg) -> tuple[FloatArray, BoolArray]:
    """The reward of the module docstring for every robot (``cfg``: the env's config), and the updated
    ``reached`` mask: progress + arrival bonus + effort, in that order (the compiled step's too)."""
    bonus, reached = arrival(d_now, cfg.goal_radius, reached, cfg.arrival_bonus)
    return progress(d_prev, d_now, cfg.progress_coef) + bonus + effort(u, scale, cfg.effort_coef), reached
