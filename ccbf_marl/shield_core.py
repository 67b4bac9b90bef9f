"""CCBF for one swarm on arrays: the consensus filter (15) and the safety filter (16) in step order.

One control step (docs/design.md §1, §3)::

    w = mix(y; messages (y_j, deg_j) from j ∈ N_i)        # each robot, from its neighbours only
    u_i = filter(x_i, w_i or y_i, nominal_i)              # each robot, its own row only
    -- the env moves: x → x⁺ --
    y_i ← w_i + φ_i(x_i⁺) − φ_i(x_i)                      # each robot, its own state only

No PettingZoo here: :class:`ccbf_marl.CCBFShield` is the thin dict layer on top.

Faults (all optional, set by the shield when its env can have them):

* **Hold** (``hold_steps=H``). Theorem 2's argument needs every estimate ``≥ 0`` (y ∈ B₊); a repair after
  a robot failure, a delayed or a noisy message can leave some robot's estimate negative while another
  robot's overstates B, and that robot would then lower its φ on a budget the swarm does not have. So a
  robot whose mixed estimate is negative, or that has just handed back a failed neighbour's flows,
  *holds* until step ``t + H·(1 + a)`` (``a`` the age of this step's messages): it keeps its own
  contribution (its condition with ``ρ = 1``, which the fallback always meets, so it is never
  infeasible). The expiry step travels in every message (a small integer field beside ``y``, over the
  same links and with the same delay), and a robot holds while any expiry it heard is in the future: the
  hold spreads one hop per ``1 + a`` steps, in the same messages that carry the distorted values, so a
  robot whose mixed value a fault touched has heard of it. While everyone holds, ``Σ_m Φ_m`` of every
  robot never decreases, so B(x) never decreases (monotone Φ); once every estimate is ``≥ 0`` again, it
  stays so, and the holds expire. The shield takes ``H = 2n`` hops: a connected graph's diameter is
  below n, and the factor 2 leaves room for dropped links (measured: README, Reliability). Up to
  ``ALL_CLEAR_MAX`` robots, a hold also lasts until the all-clear: messages carry, for every robot, the
  last step it reported a non-negative estimate, and a robot holds until every live robot has reported
  after the latest fault event it heard of. So a group that a failure cut off from a robot still
  carrying a deficit keeps holding until the graph joins them again and the deficit has mixed away.
* **Noise margin** (``noise_margin=μ``). The filter enforces the barrier with its margin raised by μ
  (:meth:`~ccbf_marl.barriers.ConsensusBarrier.with_margin`), so that the spread that noisy messages
  leave between the robots' values (``n·|y_i − ȳ|``) cannot carry the last robot in range out:
  :func:`noise_margin` sizes it from the noise's standard deviation.
"""

from __future__ import annotations

import warnings
from collections import deque
from collections.abc import Callable
from typing import Any

import numpy as np
from gymnasium import spaces

from ccbf_marl import consensus_kernels
from ccbf_marl.backend import Backend
from ccbf_marl.backend import resolve as resolve_backend
from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.consensus import EXCHANGES, MAX_AGE, ConsensusFilter, grow, mixing_weights
from ccbf_marl.dynamics import Dynamics
from ccbf_marl.errors import BarrierError, ConfigError, GuaranteeWarning, check_choice, fixed
from ccbf_marl.safety_filter import FilterResult, SafetyFilter
from ccbf_marl.solvers import ROBOT_FAILED
from ccbf_marl.types import BoolArray, Controls, Edges, FloatArray, IntArray, Locals, States

# what ShieldCore.step's ``move`` returns: the states after the step, who has failed (or None), a payload
Moved = tuple[States, BoolArray | None, Any]

OBS_CLIP = 1e3  # bound of the appended observation fields where the barrier gives none (field_bounds)
NOISE_SIGMAS = 6.0  # noise_margin covers this many standard deviations of the values' spread
_NO_ROBOTS = np.empty(0, dtype=np.intp)   # ShieldCore.step's newly failed robots without failures
_NO_ROBOTS.flags.writeable = False
ALL_CLEAR_MAX = 256  # largest swarm whose robots keep the (n, n) all-clear reports (their cost grows as E·n)


def noise_margin(n: int, sigma: float) -> float:
    """The margin μ that absorbs Gaussian message noise of standard deviation ``sigma`` in a swarm of
    ``n`` (module docstring): ``NOISE_SIGMAS·n·σ/√2``.

    Why: with the handshake each link's flow carries the receiver's noise ``ε_ij·η`` into both ends with
    opposite signs, so the values keep their sum and spread about their mean. The spread's steady state
    under the mixing ``W = I − L_ε`` that injects it is ``σ²·Σ_k ε·λ_k/(1 − (1 − λ_k)²)`` per robot,
    ``≤ σ²·ε_max/(2 − λ_max) ≤ σ²/2`` for these weights (``ε_max ≤ 1/(1 + deg)``,
    ``λ_max ≤ 2·deg/(1 + deg)``),
    and a robot's estimate ``Φ(n·y_i)`` moves with ``n·y_i`` at a rate ``|Φ'| ≤ 1`` for both built-ins.
    """
    return NOISE_SIGMAS * max(int(n), 1) * float(sigma) / np.sqrt(2.0)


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
        hold_steps: H of the hold after a fault (module docstring); ``None``: no hold (a perfect channel
            and no failures keep every estimate ``≥ 0`` on their own).
        noise_margin: μ ≥ 0 added to the barrier's margin for the filter (module docstring); needs a
            barrier with :meth:`~ccbf_marl.barriers.ConsensusBarrier.with_margin`.
        backend: ``"numpy"``, ``"numba"``, ``"auto"`` or ``None`` (:mod:`ccbf_marl.backend`), for the
            filter, the mixing and the observation fields.
    """

    # fixed when the core is built: its filter and consensus take them then
    barrier, mode, noise_margin, backend = (fixed(f, "build another ShieldCore for another value")
                                            for f in ("barrier", "mode", "noise_margin", "backend"))

    def __init__(self, barrier: ConsensusBarrier, dynamics: Dynamics, n_robots: int, dt: float,
                 gamma: float = 5.0, k_L: float = 5.0, mode: str = "sampled", solver: str = "auto",
                 exchange: str = "handshake", track_flows: bool = False, hold_steps: int | None = None,
                 noise_margin: float = 0.0, backend: str | Backend | None = None) -> None:
        self._backend = resolve_backend(backend)
        self._compiled = self._backend.compiled   # (read per step)
        if not (noise_margin >= 0.0 and np.isfinite(noise_margin)):
            raise ConfigError(f"noise_margin (the margin for the message noise, shield_core.noise_margin) "
                              f"must be a finite number >= 0, got {noise_margin!r}: lower message_noise")
        if noise_margin > 0.0:
            margin = getattr(barrier, "margin", None)
            try:
                robust = None if margin is None else barrier.with_margin(margin + noise_margin)
            except (ConfigError, BarrierError) as err:
                raise ConfigError(f"the noise margin μ = {noise_margin:.3g} (shield_core.noise_margin of the "
                                  f"message noise) cannot be carried by {barrier!r}: {err}. The noise is too "
                                  "large for this barrier; lower message_noise.") from None
            if robust is None:
                warnings.warn(f"noisy messages spread the robots' values, and {barrier!r} has no margin to "
                              "raise for it (no with_margin of its own class): the requirement may break on "
                              "noise.", GuaranteeWarning, stacklevel=3)
                noise_margin = 0.0
            else:
                barrier = robust
        if hold_steps is not None and (int(hold_steps) != hold_steps or hold_steps < 1):
            raise ConfigError(f"hold_steps must be an integer >= 1 or None, got {hold_steps!r}")
        self._barrier = barrier
        self._noise_margin = float(noise_margin)
        self.hold_steps = None if hold_steps is None else int(hold_steps)
        self.filter = SafetyFilter(barrier, dynamics, n_robots, gamma=gamma, dt=dt, mode=mode, solver=solver,
                                   backend=self._backend)
        self.consensus = ConsensusFilter(barrier, k_L=k_L, dt=dt, track_flows=track_flows,
                                         backend=self._backend)
        self.n = self._n0 = n_robots
        self._mode = mode
        # bounds of the observation fields (features, field_bounds): the barrier's box for y (or ±OBS_CLIP);
        # ±OBS_CLIP for the estimate, whose range grows with n (B is a sum over robots), so that the spaces
        # do not depend on the swarm size and one policy serves every n
        K = self._K = barrier.n_terms * barrier.width
        box = barrier.consensus_box()
        self._y_box = ((np.full(K, -OBS_CLIP), np.full(K, OBS_CLIP)) if box is None else
                       (np.maximum(box[0].ravel(), -OBS_CLIP), np.minimum(box[1].ravel(), OBS_CLIP)))
        self._est_box = (-OBS_CLIP, OBS_CLIP)
        self.exchange = check_choice("exchange", exchange, EXCHANGES)
        self.live: np.ndarray | None = None
        self.all_live = True                             # live.all(), kept by reset and fail (read per step)
        self.t = 0                                       # decisions since the reset
        # continuous mode (eq. 16 as written): how often eq. (15)'s k_L·dt met the weight cap (_weight_cap)
        self.gain = {"edge_steps": 0, "capped": 0, "capped_now": 0, "min_k_L": float(k_L)}
        self.hold_until: np.ndarray | None = None        # (n,) int: the latest hold expiry each robot heard
        self.held: np.ndarray | None = None              # (n,) bool: who held at the last decision
        self._sent_holds: deque = deque(maxlen=MAX_AGE + 1)   # past hold_until, for delayed messages
        #                                                    (grows with the messages' age, see _hold)

    def reset(self, x: States) -> Locals:
        """Start the consensus at ``y(0) = φ(x(0))``; warns if the start voids the guarantee.

        ``x`` holds ``n`` robots, or ``E·n`` for E stacked swarms (then edges index the stacked rows).
        """
        y = self.consensus.reset(np.asarray(x, dtype=float))
        self.live = np.ones(len(y), dtype=bool)
        self.all_live = True
        self.t = 0
        self.gain.update(edge_steps=0, capped=0, capped_now=0, min_k_L=self.consensus.k_L)
        self.hold_until = np.zeros(len(y), dtype=np.int64)
        self.held = np.zeros(len(y), dtype=bool)
        # the all-clear reports, (n, n): only where faults can occur, and up to ALL_CLEAR_MAX robots
        m = len(y) if self.hold_steps is not None and len(y) <= ALL_CLEAR_MAX else 0
        self.event = np.full(m, -1, dtype=np.int64)                 # latest fault event each robot heard of
        self.reported = np.full((m, m), -1, dtype=np.int32)         # [i, k]: k's latest all-clear, as i knows
        self._sent_holds.clear()
        self._age = 0
        self.n = self._n0
        self.filter.set_swarm_size(self.n)
        self._check_start(self.estimates)
        return y

    def resync(self, x: States) -> FloatArray:
        """The states were set from outside the dynamics: re-synchronise the consensus
        (:meth:`ConsensusFilter.resync`: the live robots' average of φ, so every estimate is ``B(x)``);
        returns the estimates."""
        self.consensus.resync(np.asarray(x, dtype=float), self.live)
        return self.estimates

    def reset_rows(self, x: States, rows) -> None:
        """Restart the robots ``rows`` (one finished swarm of a batch) at ``y_i = φ_i(x_i)``."""
        self.consensus.reset_rows(np.asarray(x, dtype=float), rows)
        self._check_start(self._barrier.estimates(self.consensus.y[rows], self.n))

    def _check_start(self, est: FloatArray) -> None:
        if self._mode != "off" and est.min() < 0.0:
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
        self.t += 1
        if self._mode == "continuous":
            self._weight_cap(edges, edge_mask)
        z = self.consensus.y if self._mode == "continuous" else w
        hold = None
        if self.hold_steps is not None:
            hold = self._hold(edges, edge_mask, delivery, z)
        return self.filter(x, z, u_nominal, phi=self.consensus.phi, hold=hold)

    def _weight_cap(self, edges: Edges, edge_mask) -> None:
        """Count the links whose weight is the cap ``1/(1 + max(deg_i, deg_j))`` rather than eq. (15)'s
        Euler weight ``k_L·dt`` (:func:`ccbf_marl.consensus.edge_weight`), and the smallest effective gain
        ``ε_ij/dt``: continuous mode runs eq. (16) as the paper writes it, and this is where the run's
        consensus gain departs from the stated k_L (:class:`ccbf_marl.GainWarning`)."""
        e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
        if edge_mask is not None:
            e = e[np.asarray(edge_mask, dtype=bool)]
        c = self.consensus
        eps = mixing_weights(e, len(c.y), c.k_L, c.dt)
        capped = eps < c.k_L * c.dt
        g = self.gain
        g["edge_steps"] += len(e)
        g["capped_now"] = int(np.count_nonzero(capped))
        g["capped"] += g["capped_now"]
        if g["capped_now"]:
            g["min_k_L"] = min(g["min_k_L"], float(eps.min()) / c.dt)

    def _hold(self, edges: Edges, edge_mask, delivery, z: Locals) -> BoolArray:
        """This step's holds (module docstring): each robot takes the latest expiry, fault event and
        all-clear reports it heard, sent with the messages (same links, same age); a robot whose own
        estimate is negative sets ``t + H`` and records the event, one whose estimate is ``≥ 0`` reports
        it."""
        clear = len(self.event) > 0
        sent_now = (self.hold_until.copy(), self.event.copy(), self.reported.copy())
        e = np.asarray(edges, dtype=np.intp).reshape(-1, 2)
        if delivery is None:
            ok = np.ones((len(e), 2), dtype=bool) if edge_mask is None else np.repeat(
                np.asarray(edge_mask, dtype=bool)[:, None], 2, axis=1)
            age = 0
        else:
            ok, age = np.asarray(delivery[1], dtype=bool).reshape(len(e), 2), int(delivery[2])
        self._sent_holds = grow(self._sent_holds, age)
        self._sent_holds.append(sent_now)
        sent_until, sent_event, sent_reported = self._sent_holds[-1 - min(age, len(self._sent_holds) - 1)]
        into = np.concatenate([e[ok[:, 0], 0], e[ok[:, 1], 1]])           # i heard j, and j heard i
        src = np.concatenate([e[ok[:, 0], 1], e[ok[:, 1], 0]])
        heard = self.hold_until.copy()            # (not sent_now's: that one stays as it was sent)
        np.maximum.at(heard, into, sent_until[src])
        negative = self.live & (self._barrier.estimates(z, self.n) < 0.0)
        heard[negative] = np.maximum(heard[negative], self.t + self.hold_steps * (1 + age))
        self._age = age
        self.hold_until = heard
        self.held = self.live & (heard >= self.t)
        if clear and len(into):
            # each receiver's row-wise maximum over its senders, by one sort and reduceat (np.maximum.at
            # over (2E, n) rows goes element by element, far slower at n in the thousands)
            order = np.argsort(into, kind="stable")
            rec, snd = into[order], src[order]
            starts = np.flatnonzero(np.r_[True, rec[1:] != rec[:-1]])
            who = rec[starts]
            self.event[who] = np.maximum(self.event[who], np.maximum.reduceat(sent_event[snd], starts))
            self.reported[who] = np.maximum(self.reported[who],
                                            np.maximum.reduceat(sent_reported[snd], starts, axis=0))
        if clear:
            self.event[negative] = self.t
            fine = np.flatnonzero(self.live & ~negative)
            self.reported[fine, fine] = self.t                             # "my estimate is ≥ 0 now"
            # all clear for robot i: after the latest fault event it heard of, every live robot has reported
            # a non-negative estimate (a group cut off from the rest therefore keeps holding)
            cleared = (self.event < 0) | np.all(self.reported[:, self.live] > self.event[:, None], axis=1)
            self.held |= self.live & ~cleared
        return self.held

    def fail(self, robots) -> None:
        """Robots that failed: restore the survivors' sum invariant and rescale to the live count."""
        robots = np.atleast_1d(np.asarray(robots, dtype=np.intp))
        robots = robots[self.live[robots]]
        if not robots.size:
            return
        if self.hold_steps is not None and self.consensus.flows is not None:
            # the robots that hand back a failed neighbour's flows hold (module docstring)
            touched = np.any(self.consensus.flows[:, robots] != 0.0, axis=(1, 2))
            until = self.t + self.hold_steps * (1 + self._age)
            self.hold_until[touched] = np.maximum(self.hold_until[touched], until)
            if len(self.event):
                self.event[touched] = self.t
        self.consensus.remove(robots)
        self.live[robots] = False
        self.all_live = False
        self.n = int(self.live.sum())
        self.filter.set_swarm_size(max(self.n, 1))

    def step(self, x: States, edges: Edges, u_nominal: Controls, move: Callable[[Controls], Moved],
             delivery: tuple[FloatArray, BoolArray, int] | None = None) -> tuple[FilterResult, IntArray, Any]:
        """One shielded step, in the order of docs/design.md §1: the one place that order is written.

        Mix the messages and filter (:meth:`decide`); failed robots' rows get status ``robot_failed``;
        the env moves (``move(u)``, the caller's env step, returns ``(x_next, failed, payload)``: the
        states after the step, ``(n,)`` bool of the robots that have failed or ``None`` for an env without
        failures, and whatever the caller wants back); innovate (:meth:`observe`); take the newly failed
        robots out of the consensus (:meth:`fail`).

        Returns ``(filter result, the robots that failed on this step, payload)``.
        """
        res = self.decide(x, edges, u_nominal, delivery=delivery)
        if not self.all_live:  # failed robots: their actions do not matter, mark them
            dead = ~self.live
            res.status[dead] = ROBOT_FAILED
            res.intervened[dead] = False
        x_next, failed, payload = move(res.u)
        self.observe(x_next)
        newly = np.flatnonzero(failed & self.live) if failed is not None else _NO_ROBOTS
        if newly.size:
            self.fail(newly)
        return res, newly, payload

    def observe(self, x_next: States) -> Locals:
        """The innovation step after the env moved, with φ(x⁺) as the filter computes it
        (:meth:`SafetyFilter.phi`)."""
        x_next = np.asarray(x_next, dtype=float)
        return self.consensus.update(x_next, self.filter.phi(x_next))

    def field_bounds(self, k: int) -> tuple[FloatArray, FloatArray]:
        """``(low, high)``, float64 ``(Y·(1 + k) + 1,)``: the bounds :meth:`features` clips to, in its column
        order. Own y and the k neighbours' messages: the barrier's
        :meth:`~ccbf_marl.barriers.ConsensusBarrier.consensus_box` (``±OBS_CLIP`` if it has none); the
        estimate: ``±OBS_CLIP``, since its natural range grows with n (the OR barrier's B is a sum over
        robots) and the spaces must not depend on the swarm size, so that one policy serves every n. The
        wrappers' observation spaces are these bounds in float32."""
        (ylo, yhi), (elo, ehi) = self._y_box, self._est_box
        return (np.concatenate([ylo, [elo], np.tile(ylo, k)]), np.concatenate([yhi, [ehi], np.tile(yhi, k)]))

    def estimate_column(self, inner_dim: int) -> int:
        """The column of a robot's own estimate in a wrapper's observation row, the env's ``inner_dim``
        columns followed by :meth:`features` (own y, ``n_terms·width`` columns, then the estimate)."""
        return int(inner_dim) + self._K

    def observation_space(self, inner: spaces.Box, k: int) -> spaces.Box:
        """A wrapper's observation space: ``inner`` (the env's flat Box) with the fields' bounds appended."""
        low, high = self.field_bounds(k)
        return spaces.Box(np.concatenate([inner.low, low.astype(np.float32)]),
                          np.concatenate([inner.high, high.astype(np.float32)]), dtype=np.float32)

    def features(self, slots, mask, estimates: FloatArray | None = None, out: np.ndarray | None = None,
                 col0: int = 0) -> FloatArray:
        """``(rows, Y·(1 + k) + 1)`` the fields the shield appends to each robot's observation: own y
        (flattened), own estimate, and the neighbours' y-messages in the ``(rows, k)`` slots (indices
        into the same rows), zeros where ``mask`` is False; clipped to :meth:`field_bounds`, float32.

        With ``out`` (float32, ``(rows, ≥ col0 + width)``) the fields are written into
        ``out[:, col0:col0 + width]`` and ``out`` is returned (the SB3 adapter's observation buffer).
        """
        y = self.consensus.y.reshape(len(slots), -1)
        est = self.estimates if estimates is None else estimates
        if self._compiled:  # the compiled mirror of the numpy lines below
            if out is None:
                out, col0 = np.empty((len(slots), y.shape[1] * (1 + slots.shape[1]) + 1), np.float32), 0
            (ylo, yhi), (elo, ehi) = self._y_box, self._est_box
            return consensus_kernels.features(np.ascontiguousarray(y), est, slots, mask, ylo, yhi, elo, ehi,
                                              out, col0)
        nbr = (y[slots] * mask[..., None]).reshape(len(slots), -1)
        fields = np.clip(np.concatenate([y, est[:, None], nbr], axis=1), *self.field_bounds(slots.shape[1]))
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
        return self._barrier.estimates(self.consensus.y, self.n)
