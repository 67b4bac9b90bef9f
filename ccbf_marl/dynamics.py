"""Robot models shared by the environment and the shield.

The environment integrates with :meth:`step`; the sampled-time shield predicts the next state with the
same :meth:`step`, so the shield's prediction is exactly what the env does (docs/design.md §3). The continuous
mode uses the control-affine form ``ẋ = f(x) + g(x) u`` of eq. (6) with ``f = 0``.

Both models keep the state ``[x, y, θ]`` so that the env, the renderer and the barriers (which depend on
the position only) see one layout.

Unicycle, exact arc. With ``v, ω`` held over one period ``dt`` the robot moves on a circular arc:

    θ⁺ = θ + ω·dt
    p⁺ = p + v·dt·sinc(ω·dt/2)·[cos(θ + ω·dt/2), sin(θ + ω·dt/2)]

with ``sinc(a) = sin(a)/a`` (``sinc(0) = 1``: the straight line). This is the closed-form solution of
``ẋ = v cos θ, ẏ = v sin θ, θ̇ = ω``, written so that ``ω → 0`` needs no special case. For a fixed ω the
next position is *linear in v*, ``p⁺ = p + v·d(θ, ω)``, which the sampled-mode filter uses.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ccbf_marl.errors import check_positive
from ccbf_marl.types import BoolArray, Controls, FloatArray, States

STATE_DIM = 3


# The unicycle's formulas are functions of numpy ufuncs that work on arrays and on scalars alike: the
# numpy path calls them on arrays, and the compiled mirror (ccbf_marl.kernels, the env's world_kernels)
# calls their numba twins on scalars, so each formula is written once and the shield predicts exactly the
# move the env makes on either backend.
def wrap_angle(theta: FloatArray) -> FloatArray:
    """Wrap angles to ``[-π, π)``."""
    return (theta + np.pi) % (2.0 * np.pi) - np.pi


def arc(w: FloatArray, theta: FloatArray, dt: float) -> tuple[FloatArray, FloatArray]:
    """``(dx, dy)``: the position change per unit v over ``dt`` along the exact arc at turn rate ``w`` from
    heading ``theta``, ``dt·sinc(h)·(cos, sin)(θ + h)`` with ``h = ω·dt/2`` (the chord of the arc)."""
    half = 0.5 * w * dt
    s = dt * np.sinc(half / np.pi)
    return s * np.cos(theta + half), s * np.sin(theta + half)


@dataclass(frozen=True)
class Unicycle:
    """Turtlebot3-like unicycle, controls ``[v, ω]`` with ``v ∈ [0, v_max]``, ``ω ∈ [-w_max, w_max]`` (§VI).

    Args:
        v_max: forward speed bound in m/s (Turtlebot3 Burger: 0.1 in the paper's experiment).
        w_max: turn-rate bound in rad/s.
    """

    v_max: float = 0.1
    w_max: float = 1.0

    name = "unicycle"
    state_dim = STATE_DIM
    control_dim = 2

    def __post_init__(self) -> None:
        check_positive("v_max", self.v_max)
        check_positive("w_max", self.w_max)

    @property
    def control_low(self) -> FloatArray:
        return np.array([0.0, -self.w_max])

    @property
    def control_high(self) -> FloatArray:
        return np.array([self.v_max, self.w_max])

    def clip(self, u: Controls) -> tuple[Controls, BoolArray]:
        """Clip to the box; returns the clipped controls and a ``(n,)`` mask of the rows that changed."""
        c = np.clip(u, self.control_low, self.control_high)
        return c, np.any(c != u, axis=-1)

    def step(self, x: States, u: Controls, dt: float) -> States:
        """The exact one-step map ``x⁺ = F(x, u, dt)`` (module docstring)."""
        v, w = u[..., 0], u[..., 1]
        dx, dy = arc(w, x[..., 2], dt)
        out = np.empty_like(x)
        out[..., 0] = x[..., 0] + v * dx
        out[..., 1] = x[..., 1] + v * dy
        out[..., 2] = wrap_angle(x[..., 2] + w * dt)
        return out

    def displacement(self, x: States, w: FloatArray, dt: float) -> FloatArray:
        """``(…, 2)`` the position change per unit v over one step at turn rate ``w``: ``p⁺ = p + v·d``."""
        return np.stack(arc(w, x[..., 2], dt), axis=-1)

    def f(self, x: States) -> FloatArray:
        """``(…, 3)`` drift of ``ẋ = f(x) + g(x) u``: zero (a unicycle stands still at ``u = 0``)."""
        return np.zeros(x.shape)

    def g(self, x: States) -> FloatArray:
        """``(…, 3, 2)`` input matrix of ``ẋ = g(x) u``."""
        th = x[..., 2]
        out = np.zeros((*th.shape, 3, 2))
        out[..., 0, 0] = np.cos(th)
        out[..., 1, 0] = np.sin(th)
        out[..., 2, 1] = 1.0
        return out

    def fallback(self, u_nominal: Controls) -> Controls:
        """The least-violating admissible action: stop (``v = 0`` keeps the position, hence every
        position-based φ) and keep turning with the nominal ω clipped to its bound (0 if not finite)."""
        w = np.where(np.isfinite(u_nominal[..., 1]), u_nominal[..., 1], 0.0)
        return np.stack([np.zeros_like(w), np.clip(w, -self.w_max, self.w_max)], axis=-1)


@dataclass(frozen=True)
class SingleIntegrator:
    """Velocity-controlled point robot, ``ṗ = u`` with ``‖u‖ ≤ speed`` (the simulations of §V).

    The heading θ follows the direction of motion (kept when the robot stands still) so that the
    renderer can draw it; no barrier depends on it.

    Args:
        speed: bound on ``‖u‖`` in m/s.
    """

    speed: float = 0.1

    name = "single_integrator"
    state_dim = STATE_DIM
    control_dim = 2

    def __post_init__(self) -> None:
        check_positive("speed", self.speed)

    @property
    def control_low(self) -> FloatArray:
        return np.array([-self.speed, -self.speed])

    @property
    def control_high(self) -> FloatArray:
        return np.array([self.speed, self.speed])

    def clip(self, u: Controls) -> tuple[Controls, BoolArray]:
        """Scale rows with ``‖u‖ > speed`` back onto the speed disc (direction kept)."""
        # Rows within 1e-12 (relative) of the disc are left alone: rescaling them would only move the
        # rounding, and clip must be idempotent so that a filtered action passes the env unchanged.
        norm = np.linalg.norm(u, axis=-1, keepdims=True)
        limit = self.speed * (1.0 + 1e-12)
        over = norm[..., 0] > limit
        scale = np.where(norm > limit, self.speed / np.where(norm > 0, norm, 1.0), 1.0)
        return u * scale, over

    def step(self, x: States, u: Controls, dt: float) -> States:
        """``p⁺ = p + u·dt``; θ⁺ the direction of u, or θ when ``u = 0``."""
        out = np.empty_like(x)
        out[..., :2] = x[..., :2] + dt * u
        moving = np.any(u != 0.0, axis=-1)
        out[..., 2] = np.where(moving, np.arctan2(u[..., 1], u[..., 0]), x[..., 2])
        return out

    def f(self, x: States) -> FloatArray:
        """``(…, 3)`` drift: zero."""
        return np.zeros(x.shape)

    def g(self, x: States) -> FloatArray:
        """``(…, 3, 2)`` input matrix: the position rows are the identity."""
        out = np.zeros((*x.shape[:-1], 3, 2))
        out[..., 0, 0] = 1.0
        out[..., 1, 1] = 1.0
        return out

    def fallback(self, u_nominal: Controls) -> Controls:
        """Stand still: ``u = 0`` keeps every position-based φ."""
        return np.zeros_like(u_nominal)


Dynamics = Unicycle | SingleIntegrator
