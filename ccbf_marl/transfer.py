"""The unicycle control law of the paper's experiment (§VI, eqs. 26–32).

A heuristic controller proposes a planar velocity ``k_i`` (eq. 28: ``k_u(o − x_i)``). The robot takes
the *safety transfer vector* ``z_i``, the point of the half-plane ``W`` of eq. (26) nearest ``k_i``
(eq. 29), turns toward it (eq. 31) and drives with the speed ``u_v*`` = heading·z (eq. 30) projected
onto the admissible speeds ``W_v ∩ [0, v_max]`` of eq. (27) (eq. 32).

The constraint ``a·ż ≥ b`` is the position part of eq. (16): ``a_i = Σ_m ∇Φ_m(n y_im)ᵀ ∂φ_im/∂p_i`` and
``b_i = −γ Σ_m Φ_m(n y_im)`` (:meth:`ConsensusBarrier.continuous_rows`). With ``a = 0, b = 0`` (no
constraint, ``W = R²``) this is the plain go-to-goal law that :class:`agents.GoToGoal` uses.
"""

from __future__ import annotations

import numpy as np

from ccbf_marl.types import BoolArray, Controls, FloatArray, States


def transfer_control(x: States, k: FloatArray, a: FloatArray, b: FloatArray, k_w: float, v_max: float,
                     w_max: float) -> tuple[Controls, BoolArray]:
    """Eqs. (29)–(32) for all robots.

    Args:
        x: ``(n, 3)`` poses. k: ``(n, 2)`` desired planar velocities (eq. 28).
        a: ``(n, 2)`` position gradient of the constraint; b: ``(n,)`` its right-hand side.
        k_w: turn gain of eq. (31). v_max, w_max: the unicycle's bounds.
    Returns:
        ``u (n, 2)`` = ``[u_v, u_w]`` and ``ok (n,)``: False where ``W_v ∩ [0, v_max]`` is empty (then
        ``u_v = 0``).
    """
    aa = np.einsum("ic,ic->i", a, a)
    gap = b - np.einsum("ic,ic->i", a, k)
    with np.errstate(divide="ignore", invalid="ignore"):
        z = k + np.where((aa > 0) & (gap > 0), gap / aa, 0.0)[:, None] * a        # eq. (29)
    h = np.stack([np.cos(x[:, 2]), np.sin(x[:, 2])], axis=1)
    v_star = np.einsum("ic,ic->i", h, z)                                           # eq. (30)
    angle = np.arctan2(h[:, 0] * z[:, 1] - h[:, 1] * z[:, 0], v_star)             # ∠ heading→z
    w = np.clip(k_w * angle, -w_max, w_max)                                        # eq. (31)
    ah = np.einsum("ic,ic->i", a, h)                                               # eq. (27): ah·v ≥ b
    with np.errstate(divide="ignore", invalid="ignore"):
        bound = b / ah
    lo = np.where(ah > 0, np.maximum(bound, 0.0), 0.0)
    hi = np.where(ah < 0, np.minimum(bound, v_max), v_max)
    ok = np.where(ah == 0, b <= 0, lo <= hi)
    v = np.where(ok, np.clip(v_star, lo, np.maximum(lo, hi)), 0.0)                # eq. (32)
    return np.stack([v, w], axis=1), ok
