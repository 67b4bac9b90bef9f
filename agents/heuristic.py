"""The paper's go-to-goal controller (§VI, eqs. 28–32) on a robot's local observation."""

from __future__ import annotations

import numpy as np

from agents.base import ArrayPolicy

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
