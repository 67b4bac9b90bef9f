"""CCBF for one swarm on arrays: the consensus filter (15) and the safety filter (16) in step order.

One control step (DESIGN.md §1, §3)::

    w = mix(y; messages (y_j, deg_j) from j ∈ N_i)        # each robot, from its neighbours only
    u_i = filter(x_i, w_i or y_i, nominal_i)              # each robot, its own row only
    -- the env moves: x → x⁺ --
    y_i ← w_i + φ_i(x_i⁺) − φ_i(x_i)                      # each robot, its own state only

No PettingZoo here: :class:`ccbf_marl.CCBFShield` is the thin dict layer on top.
"""

from __future__ import annotations

import warnings

import numpy as np

from ccbf_marl import consensus_kernels
from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.consensus import EXCHANGES, ConsensusFilter
from ccbf_marl.dynamics import Dynamics
from ccbf_marl.errors import GuaranteeWarning, check_choice
from ccbf_marl.safety_filter import FilterResult, SafetyFilter
from ccbf_marl.types import BoolArray, Controls, Edges, FloatArray, Locals, States

OBS_CLIP = 1e3  # bound of the appended observation fields (the built-in barriers stay far inside)


class ShieldCore:
    """Consensus + safety filter for ``n`` robots (module docstring).

    Args:
        barrier, dynamics: the swarm barrier and the robots' model.
        n_robots: n.
        dt: control period (s). gamma: γ of eq. (16). k_L: consensus gain of eq. (15).
        mode: ``"sampled"``, ``"continuous"`` or ``"off"``. solver: see :class:`SafetyFilter`.
        exchange: ``"handshake"`` or ``"naive"`` use of imperfect links
            (:meth:`ConsensusFilter.mix_received`).
        track_flows: keep each robot's net flow per neighbour so that a failed robot can be removed
            (:meth:`fail`); costs ``n²`` memory, so only for envs with a failure model.
    """

    def __init__(self, barrier: ConsensusBarrier, dynamics: Dynamics, n_robots: int, dt: float,
                 gamma: float = 5.0, k_L: float = 5.0, mode: str = "sampled", solver: str = "auto",
                 exchange: str = "handshake", track_flows: bool = False) -> None:
        self.barrier = barrier
        self.filter = SafetyFilter(barrier, dynamics, n_robots, gamma=gamma, dt=dt, mode=mode, solver=solver)
        self.consensus = ConsensusFilter(barrier, k_L=k_L, dt=dt, track_flows=track_flows)
        self.n = self._n0 = n_robots
        self.mode = mode
        self.exchange = check_choice("exchange", exchange, EXCHANGES)
        self.live: np.ndarray | None = None

    def reset(self, x: States) -> Locals:
        """Start the consensus at ``y(0) = φ(x(0))``; warns if the start voids the guarantee.

        ``x`` holds ``n`` robots, or ``E·n`` for E stacked swarms (then edges index the stacked rows).
        """
        y = self.consensus.reset(np.asarray(x, dtype=float))
        self.live = np.ones(len(y), dtype=bool)
        self.n = self._n0
        self.filter.set_swarm_size(self.n)
        self._check_start(self.estimates)
        return y

    def reset_rows(self, x: States, rows) -> None:
        """Restart the robots ``rows`` (one finished swarm of a batch) at ``y_i = φ_i(x_i)``."""
        self.consensus.reset_rows(np.asarray(x, dtype=float), rows)
        self._check_start(self.barrier.estimates(self.consensus.y[rows], self.n))

    def _check_start(self, est: FloatArray) -> None:
        if self.mode != "off" and est.min() < 0.0:
            where = np.flatnonzero(est < 0.0)
            warnings.warn(
                f"the swarm starts outside B₊: robots {where.tolist()[:10]} have estimates Φ(n·y_i(0)) < 0 "
                f"(min {est.min():.3g}). Theorem 2's hypothesis y(0) ∈ B₊ fails and the filter may find no "
                "safe action for them; start every robot where its own φ keeps Φ(n·φ_i) ≥ 0.",
                GuaranteeWarning, stacklevel=4)

    def decide(self, x: States, edges: Edges, u_nominal: Controls, edge_mask: BoolArray | None = None,
               delivery: tuple[FloatArray, BoolArray, int] | None = None) -> FilterResult:
        """Mix the neighbours' messages and filter every robot's nominal action.

        ``delivery`` is what the channel brought (``(values (E, 2, K), ok (E, 2), age)``, the env's
        ``deliver``); without it the messages are the exact current ``y`` (a perfect channel).
        """
        if delivery is None:
            w = self.consensus.mix(edges, edge_mask)
        else:
            values, ok, age = delivery
            w = self.consensus.mix_received(edges, values, ok, self.exchange, age)
        z = self.consensus.y if self.mode == "continuous" else w
        return self.filter(x, z, u_nominal, phi=self.consensus.phi)

    def fail(self, robots) -> None:
        """Robots that failed: restore the survivors' sum invariant and rescale to the live count."""
        robots = np.atleast_1d(np.asarray(robots, dtype=np.intp))
        robots = robots[self.live[robots]]
        if not robots.size:
            return
        self.consensus.remove(robots)
        self.live[robots] = False
        self.n = int(self.live.sum())
        self.filter.set_swarm_size(max(self.n, 1))

    def observe(self, x_next: States) -> Locals:
        """The innovation step after the env moved."""
        return self.consensus.update(np.asarray(x_next, dtype=float))

    def features(self, slots, mask, estimates: FloatArray | None = None, out: np.ndarray | None = None,
                 col0: int = 0) -> FloatArray:
        """``(rows, Y·(1 + k) + 1)`` the fields the shield appends to each robot's observation: own y
        (flattened), own estimate, and the neighbours' y-messages in the ``(rows, k)`` slots (indices
        into the same rows), zeros where ``mask`` is False; clipped to ``±OBS_CLIP``, float32.

        With ``out`` (float32, ``(rows, ≥ col0 + width)``) the fields are written into
        ``out[:, col0:col0 + width]`` and ``out`` is returned (the SB3 adapter's observation buffer).
        """
        y = self.consensus.y.reshape(len(slots), -1)
        est = self.estimates if estimates is None else estimates
        if consensus_kernels.HAVE_NUMBA:  # the same values, one compiled pass
            if out is None:
                out, col0 = np.empty((len(slots), y.shape[1] * (1 + slots.shape[1]) + 1), np.float32), 0
            return consensus_kernels.features(np.ascontiguousarray(y), est, slots, mask, OBS_CLIP, out, col0)
        nbr = (y[slots] * mask[..., None]).reshape(len(slots), -1)
        fields = np.clip(np.concatenate([y, est[:, None], nbr], axis=1), -OBS_CLIP, OBS_CLIP)
        fields = fields.astype(np.float32)
        if out is None:
            return fields
        out[:, col0:col0 + fields.shape[1]] = fields
        return out

    @property
    def y(self) -> Locals:
        return self.consensus.y

    @property
    def estimates(self) -> FloatArray:
        """``(n,)`` each robot's estimate ``Σ_m Φ_m(n·y_im)`` of B at the current instant."""
        return self.barrier.estimates(self.consensus.y, self.n)
