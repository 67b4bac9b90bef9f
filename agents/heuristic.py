"""The paper's go-to-goal controller (§VI, eqs. 28–32) on a robot's local observation."""

from __future__ import annotations

import numpy as np

from agents.base import ArrayPolicy
from ccbf_marl.transfer import transfer_control

GOAL = slice(2, 4)  # the goal, robot frame (envs.swarm_comm.observations)


class GoToGoal(ArrayPolicy):
    """``k_i = k_u(o − x_i)`` (eq. 28) turned into unicycle commands (eqs. 30–31).

    In the robot frame the heading is ``(1, 0)``, so ``u_v* = [cos θ, sin θ]·k_i`` is ``k_u·g_x`` and
    ``u_w = k_w·∠(heading, k_i)`` is ``k_w·atan2(g_y, g_x)``, with ``g`` the goal in the robot frame
    (observation entries 2–3). With ``W = R²`` (no shield) eqs. (29) and (32) reduce to clipping ``u_v*`` to
    ``[0, v_max]``; the shield then restricts v exactly as eq. (32) would. It ignores the base station.

    Args:
        env: the (possibly shielded) env. k_u: speed gain (1/s). k_w: turn gain.
    """

    def __init__(self, env, k_u: float = 1.0, k_w: float = 2.0) -> None:
        super().__init__(env)
        self.k_u, self.k_w = float(k_u), float(k_w)

    def act_array(self, obs: np.ndarray) -> np.ndarray:
        k = self.k_u * obs[:, GOAL]
        return self._steer(k, obs, self.k_w, k[:, 0])


class TransferGoToGoal(ArrayPolicy):
    """The paper's closed loop of §VI for unicycles (eqs. 28–32), the law of its Fig. 4.

    Each robot takes ``k_i = k_u(o − p_i)`` (eq. 28), the point ``z_i`` of the half-plane ``W_i`` of
    eq. (26) nearest ``k_i`` (the safety transfer vector, eq. 29), turns toward it
    (``u_w = k_w·∠(heading, z_i)``, eq. 31) and drives with ``u_v* = heading·z_i`` (eq. 30) projected onto
    the admissible speeds (eq. 32): :func:`ccbf_marl.transfer.transfer_control`. ``W_i`` is eq. (16)'s
    constraint on the position, ``a_i·ṗ ≥ b_i`` with ``a_i = Σ_m ∇Φ_m(n·y_im)ᵀ ∂φ_im/∂p_i`` and
    ``b_i = −γ Σ_m Φ_m(n·y_im)`` (``ConsensusBarrier.continuous_rows``).

    Unlike :class:`GoToGoal`, which steers toward ``k_i`` and leaves the shield to slow it down, a robot
    whose ``W_i`` is active turns along the boundary of the safe set: the robot that stays in range slides
    to the boundary point nearest the destination instead of stopping where it first meets the circle.

    Local information only: robot i reads its own pose, its own consensus value ``y_i`` (float64, from the
    shield's consensus, as the robot holds it) and the shield's γ and swarm size. So ``env`` must be a
    :class:`ccbf_marl.CCBFShield` (any mode; with ``mode="continuous"`` the shield's QP then leaves the
    action as it is, up to rounding, since it already meets eq. 16).

    Args:
        env: the shielded env (unicycles). k_u: speed gain (1/s). k_w: turn gain.
    """

    def __init__(self, env, k_u: float = 1.0, k_w: float = 2.0) -> None:
        super().__init__(env)
        if not self.unicycle:
            raise TypeError("TransferGoToGoal is the unicycle law of §VI; use GoToGoal for single "
                            "integrators")
        core = getattr(env, "core", None)
        if core is None or not hasattr(env, "barrier"):
            raise TypeError("TransferGoToGoal needs the shield's consensus: pass a ccbf_marl.CCBFShield, got "
                            f"{type(env).__name__}")
        self.env, self.k_u, self.k_w = env, float(k_u), float(k_w)
        self._row = {a: i for i, a in enumerate(env.possible_agents)}

    def act(self, observations: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if not observations:
            return {}
        names = list(observations)
        u = self._control(np.array([self._row[a] for a in names]))
        return {a: u[i] for i, a in enumerate(names)}

    def act_array(self, obs: np.ndarray) -> np.ndarray:
        """Rows in agent order (the observations themselves are not needed: pose and y are the robot's)."""
        return self._control(np.arange(len(obs)))

    def _control(self, rows: np.ndarray) -> np.ndarray:
        env, base = self.env, self.env.unwrapped
        x = base.poses[rows]
        y = env.core.y[rows]
        a, b = env.barrier.continuous_rows(x, y, env.gamma, env.core.n)
        k = self.k_u * (np.asarray(base.goal, dtype=float) - x[:, :2])                  # eq. (28)
        u, _ = transfer_control(x, k, a[:, :2], b, self.k_w, self.high[0], self.high[1])
        return u
