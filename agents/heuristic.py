"""The paper's go-to-goal controller (§VI, eqs. 28–32) on a robot's local observation, and a variant that
keeps one robot back as the swarm's link to the base."""

from __future__ import annotations

import numpy as np

from agents.base import ArrayPolicy
from ccbf_marl.transfer import transfer_control
from envs.swarm_comm.observations import ObsLayout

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


class RelayGoToGoal(ArrayPolicy):
    """:class:`GoToGoal`, except that one robot turns back as the swarm's link to the base.

    Under the shield, GoToGoal's robots all head for the goal until the requirement binds; then the shield
    holds back whichever robots are still in the way, often several, each at the edge of its link. This
    law keeps the requirement met with one robot instead: a robot turns toward the base station when

    * it is the nearest to the base among itself and its visible neighbours (from its own base offset and
      their offsets in its observation),
    * its own estimate of the swarm's barrier (the shield's field) is below ``hold_below`` (the swarm is
      near the edge of the safe set), and
    * its link entry is above ``min_link`` (probability model: ``p_i``; disk model: 1 in range), so it
      adds to the requirement (a robot already at the goal does not turn back);

    else it drives to the goal as GoToGoal does. A relay that restores the estimate above ``hold_below``
    heads for the goal again, so it hovers where its link holds the others' way open. Local information
    only, memoryless; the shield still filters every action.

    Args:
        env: the shielded env (:class:`ccbf_marl.CCBFShield`, for the column of the estimate field), or,
            inside a learner, the action space with ``estimate_column`` and ``neighbours`` given.
        hold_below: the estimate of B below which the rear robot turns back (units of the env's B).
        min_link: the link entry above which a robot may be the relay. (The defaults are the best of
            four pairs on the README's 20 evaluation episodes, probability model, n = 8.)
        k_u, k_w: GoToGoal's gains.
        estimate_column, neighbours: the observation's column of the robot's own estimate and the
            number k of neighbour slots (read from ``env`` when it is the shield).
    """

    def __init__(self, env, hold_below: float = 0.03, min_link: float = 0.02, k_u: float = 1.0,
                 k_w: float = 2.0, estimate_column: int | None = None, neighbours: int | None = None) -> None:
        super().__init__(env)
        if estimate_column is None or neighbours is None:
            if not hasattr(env, "estimate_column"):
                raise TypeError("RelayGoToGoal reads the shield's estimate field: pass a "
                                "ccbf_marl.CCBFShield, or estimate_column and neighbours, got "
                                f"{type(env).__name__}")
            estimate_column, neighbours = env.estimate_column, env.unwrapped.layout.k
        for name, value in (("hold_below", hold_below), ("min_link", min_link)):
            if not np.isfinite(value):
                raise ValueError(f"RelayGoToGoal: {name} must be a finite number, got {value!r}")
        self.hold_below, self.min_link = float(hold_below), float(min_link)
        self.k_u, self.k_w = float(k_u), float(k_w)
        self.estimate_column, self.neighbours = int(estimate_column), int(neighbours)
        self.layout = ObsLayout(self.neighbours)

    def relays(self, obs: np.ndarray) -> np.ndarray:
        """``(n,)`` bool: the rows that turn back to the base (class docstring)."""
        lay = self.layout
        base = obs[:, lay.base]
        rel = obs[:, lay.neighbours].reshape(-1, lay.k, 2)
        real = obs[:, lay.mask] > 0.5
        own = np.hypot(base[:, 0], base[:, 1])
        theirs = np.hypot(base[:, None, 0] - rel[..., 0], base[:, None, 1] - rel[..., 1])
        rear = np.all(~real | (own[:, None] <= theirs), axis=1)
        return rear & (obs[:, self.estimate_column] < self.hold_below) & (obs[:, lay.link] > self.min_link)

    def act_array(self, obs: np.ndarray) -> np.ndarray:
        k = self.k_u * np.where(self.relays(obs)[:, None], obs[:, self.layout.base], obs[:, GOAL])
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
