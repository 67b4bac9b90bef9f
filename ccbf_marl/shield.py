"""``CCBFShield``: CCBF as a per-robot safety shield around a PettingZoo ``ParallelEnv``.

The wrapper only overrides ``reset``/``step`` (and the observation spaces); the maths is in
:class:`~ccbf_marl.shield_core.ShieldCore`. Each step it takes the policies' nominal actions, lets every
robot mix its neighbours' y-messages and filter its own action (eqs. 15–16, or docs/design.md §3), passes
the filtered actions to the env, and updates the consensus with the robots' new states.

Observations. Policies see the env's local observation with the shield's fields appended
(``Y`` = ``M·l`` consensus entries, ``k`` = the env's neighbour slots):

======================  ===========================================================================
index (after env's D)   content
======================  ===========================================================================
0 … Y−1                 own consensus value ``y_i`` (flattened ``(M, l)``)
Y                       own estimate ``Σ_m Φ_m(n·y_im)`` of B
Y+1 … Y+kY              neighbours' messages ``y_j`` in the env's neighbour slots, zeros where masked
======================  ===========================================================================

each clipped to the bounds of its column in ``observation_space`` (``ShieldCore.field_bounds``): y and the
messages to the barrier's ``consensus_box`` (φ's range widened by its width on each side: y ∈ [−0.25, 0.5]
for the disk model, r = 0.5 m, and [−4.6, 2.3] for the probability model), bounds that SuperSuit's
``normalize_obs_v0`` and the like can use; the estimate, and y for a barrier that declares no
``phi_range``, to ``±OBS_CLIP`` (1e3). The estimate's range grows with n (the disk model's B is a sum over
robots), and the spaces do not depend on n, so one policy serves every swarm size. No global quantity
reaches a policy:
``barrier_true`` is only in ``info``, for logging.

Infos. Flat and numeric, the same keys and types from ``reset`` on (:data:`SHIELD_INFO_KEYS`), so that
TorchRL, Tianshou and the like can stack them: ``infos[a]["cost"]`` (and the env's other entries), and
``shield_barrier_true`` (B(x) after the step, computed centrally, for logging only),
``shield_barrier_estimate`` (the robot's estimate after the step's consensus update: the same instant),
``shield_intervened``, ``shield_action_nominal`` (as received; zeros at reset), ``shield_action_filtered``
(what the env received; zeros at reset), ``shield_delta_u`` (‖filtered − clipped nominal‖),
``shield_status`` (an int: ``ccbf_marl.STATUS_NAMES[status]`` is ``ok``, ``clipped``, ``infeasible``,
``solver_failed``, ``invalid_nominal`` or ``robot_failed``), ``shield_fallback``, ``shield_links_lost``
(graph links this robot could not use this step: dropped, one-sided, or a failed neighbour's) and
``shield_message_age`` (steps since the mixed messages were sent). When an episode ends, its summary
(:class:`~ccbf_marl.log.EpisodeStats`) is ``shield.last_episode`` and is appended to
``shield.log.episodes``.

Bad input. A NaN/inf nominal → ``invalid_nominal``, the model's fallback, counted, the episode goes
on. Out of bounds → clipped, then filtered, counted (``clipped``). Wrong shape, a non-numeric action,
an unknown agent or a missing live agent → ``ValueError`` naming it. The env never receives a NaN,
infinite or out-of-bounds action from the shield (``SafetyFilter`` re-checks every row).

Speed. When the wrapper sits right on the env it steps it through the env's optional array twins
(:mod:`ccbf_marl.protocol`), which give what the dict API gives. The step itself, in its one order, is
:meth:`~ccbf_marl.shield_core.ShieldCore.step`.
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo.utils.env import ParallelEnv
from pettingzoo.utils.wrappers import BaseParallelWrapper

from ccbf_marl.backend import Backend
from ccbf_marl.backend import resolve as resolve_backend
from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.errors import GainWarning, GuaranteeWarning, fixed
from ccbf_marl.log import EpisodeStats, ViolationLog
from ccbf_marl.protocol import missing_members
from ccbf_marl.shield_core import ShieldCore, noise_margin
from ccbf_marl.solvers import OK, STATUS_NAMES, is_fallback
from ccbf_marl.validation import as_action_array

# the shield's entries of every agent's info, from reset on (module docstring), with their types
SHIELD_INFO_KEYS = {"shield_barrier_true": float, "shield_barrier_estimate": float, "shield_intervened": bool,
                    "shield_delta_u": float, "shield_status": int, "shield_fallback": bool,
                    "shield_links_lost": int, "shield_message_age": int, "shield_action_nominal": np.ndarray,
                    "shield_action_filtered": np.ndarray}


class CCBFShield(BaseParallelWrapper):
    """Shield every robot of a swarm env with CCBF (module docstring).

    Args:
        env: a ParallelEnv whose ``unwrapped`` offers :mod:`ccbf_marl.protocol`.
        barrier: the barrier to enforce; ``None`` takes ``env.unwrapped.barrier``.
        gamma: γ of eq. (16), ``> 0``.
        k_L: consensus gain of eq. (15), ``> 0``.
        mode: ``"sampled"`` (exact in discrete time, default), ``"continuous"`` (eq. 16 as written) or
            ``"off"`` (no filtering; same consensus, estimates and logging, nominal only sanitised).
        solver: ``"auto"``, ``"closed_form"`` or ``"osqp"`` (continuous mode).
        log_all: keep every robot-step in :attr:`log`, not only notable ones.
        exchange: how robots use imperfect links, ``"handshake"`` (default: a link counts only when both
            ends heard each other, and both apply the same flow, so ``Σ y = Σ φ`` survives any loss,
            delay or noise) or ``"naive"`` (each robot mixes whatever it received; for comparison).
        backend: ``"numpy"``, ``"numba"`` or ``"auto"`` (:mod:`ccbf_marl.backend`); ``None`` takes the
            env's (``env.unwrapped.backend``), else ``$CCBF_BACKEND``, else auto. ``str(shield)`` names
            the one running.

    Faults. If ``env.unwrapped`` offers ``deliver(messages)`` and ``imperfect_channel`` is true, the
    robots' y-messages go through it (link drops, delays, noise of the env). If it offers ``failed`` and
    ``can_fail``, a robot that fails is taken out of the consensus and the survivors' sum invariant is
    restored (:meth:`ShieldCore.fail`); its rows get status ``robot_failed``. The episode summary counts
    ``links_lost`` (robot-steps of graph links not used), ``failures`` and ``recovery_steps`` (steps from
    the last failure until every live estimate is ≥ 0 again; ``None`` if it did not recover). With any
    fault the robots *hold* (keep their own contribution) while an estimate is negative or after a
    repair, the hold spreading in the messages (:mod:`ccbf_marl.shield_core`; ``holds`` counts the
    robot-steps); with ``message_noise`` σ the filter's margin is raised by
    :func:`~ccbf_marl.shield_core.noise_margin` (:attr:`noise_margin`).

    Poses set from outside the dynamics (the env's ``pose_epoch`` changed: ``env.unwrapped.poses = …``)
    re-synchronise the consensus before the next decision (every estimate becomes B(x); ``resyncs`` counts
    them), with a :class:`GuaranteeWarning` if they are outside the safe set. Whenever the requirement is
    broken under the shield (the env's ``requirement_met()``), it warns once per episode; every such step
    is in the summary, the log and ``infos[a]["cost"]``.
    """

    # fixed when the shield is built: its ShieldCore (the filter, the consensus) takes them then
    mode, gamma, k_L, barrier, noise_margin, backend = (
        fixed(f, "build another CCBFShield around the env for another value")
        for f in ("mode", "gamma", "k_L", "barrier", "noise_margin", "backend"))

    def __init__(self, env: ParallelEnv, barrier: ConsensusBarrier | None = None, gamma: float = 5.0,
                 k_L: float = 5.0, mode: str = "sampled", solver: str = "auto",
                 log_all: bool = False, exchange: str = "handshake",
                 backend: str | Backend | None = None) -> None:
        super().__init__(env)
        base = self._base = env.unwrapped   # (the env the protocol is read from, every step)
        missing = missing_members(base)
        if missing:
            raise TypeError(f"CCBFShield: {type(base).__name__} lacks the protocol member(s) {missing} "
                            "(see ccbf_marl.protocol)")
        self._barrier = base.barrier if barrier is None else barrier
        self._agents = list(env.possible_agents)
        self._row = {a: i for i, a in enumerate(self._agents)}
        self._agent_set = frozenset(self._agents)
        n = len(self._agents)
        # the fallback and links-lost columns of a step where nothing happened
        self._none_n, self._zero_n = [False] * n, [0] * n
        self._channel = bool(getattr(base, "imperfect_channel", False)) and hasattr(base, "deliver")
        self._can_fail = bool(getattr(base, "can_fail", False)) and hasattr(base, "failed")
        # faults can leave estimates negative (a repair, stale or noisy messages): hold then (ShieldCore);
        # noisy messages spread the values: the filter's margin absorbs it (shield_core.noise_margin)
        sigma = float(getattr(base, "message_noise", 0.0)) if self._channel else 0.0
        mu = noise_margin(n, sigma) if sigma > 0.0 and mode != "off" else 0.0
        hold = 2 * n if (self._channel or self._can_fail) and mode != "off" else None
        self._backend = resolve_backend(getattr(base, "backend", None) if backend is None else backend)
        self.core = ShieldCore(self._barrier, base.dynamics, n, base.dt, gamma=gamma, k_L=k_L, mode=mode,
                               solver=solver, exchange=exchange, track_flows=self._can_fail, hold_steps=hold,
                               noise_margin=mu, backend=self._backend)
        self._noise_margin = self.core.noise_margin   # 0 where the barrier has no margin to raise (warned)
        self._mode, self._gamma, self._k_L = mode, gamma, k_L
        self.log = ViolationLog(log_all=log_all)
        self._warned_gain = False   # GainWarning: once per shield
        self.last_episode: dict | None = None   # the summary of the last episode that ended (EpisodeStats)
        self.stats = EpisodeStats()
        self.episode = -1
        self._t = 0
        self._pose_epoch = None
        self._K = self._barrier.n_terms * self._barrier.width
        self._k = int(base.neighbours)
        extra = self._K * (1 + self._k) + 1
        self._extra = extra
        # what the env offers (protocol: optional members), read once: its own B when it is the same barrier,
        # and its own verdict on the requirement (step)
        self._env_barrier_value = self._barrier is base.barrier and hasattr(base, "barrier_value")
        self._env_judges = callable(getattr(base, "requirement_met", None))
        # step the env through its array twin when this wrapper sits right on it (_move)
        self._array_step = env is base and callable(getattr(base, "step_array", None))
        self._obs_spaces = {}
        for a in self._agents:
            inner = env.observation_space(a)
            if not isinstance(inner, spaces.Box) or len(inner.shape) != 1:
                raise TypeError(f"CCBFShield needs flat Box observations, got {inner} for {a}")
            self._obs_spaces[a] = self.core.observation_space(inner, self._k)
        # where each agent's own estimate of B sits in its observation (agents.RelayGoToGoal reads it)
        self.estimate_column = self.core.estimate_column(env.observation_space(self._agents[0]).shape[0])

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs_spaces[agent]

    @property
    def observation_spaces(self) -> dict[str, spaces.Box]:
        """Every agent's :meth:`observation_space` (the env's, widened by the shield's fields): the dict
        that PettingZoo's wrappers and their users read, consistent with the method."""
        return dict(self._obs_spaces)

    @property
    def action_spaces(self) -> dict[str, spaces.Space]:
        """Every agent's :meth:`action_space` (the env's: the shield filters, it does not change the box)."""
        return {a: self.env.action_space(a) for a in self._agents}

    # -- observations and infos ----------------------------------------------------------------------
    def _observe(self, obs: dict[str, np.ndarray] | np.ndarray, est=None) -> dict[str, np.ndarray]:
        """The policies' observations: ``obs`` (the env's dict, or its ``(n, D)`` array from
        ``step_array``) with the shield's fields appended."""
        base = self._base
        mask = base.neighbour_mask
        if not self.core.all_live:  # a failed neighbour sends no message
            mask = mask & self.core.live[base.neighbour_slots]
        if isinstance(obs, np.ndarray):   # (step_array's rows: every agent, in agent order)
            names, arr, ours = self._agents, obs, True
        else:
            names = list(obs)
            arr = getattr(base, "observation_array", None) if self.env is base else None
            ours = arr is not None and names == self._agents and arr.shape[0] == len(names)
        if ours:
            # the env's own (n, D) array of these rows (protocol attribute): one copy into the wide
            # buffer, the shield's fields written next to it, then row views (no per-agent call)
            d = arr.shape[1]
            full = np.empty((len(names), d + self._extra), dtype=np.float32)
            full[:, :d] = arr
            self.core.features(base.neighbour_slots, mask, est, out=full, col0=d)
            return dict(zip(names, full, strict=True))
        extra = self.core.features(base.neighbour_slots, mask, est)
        rows = [self._row[a] for a in names]
        # one concatenation for all robots, then row views (not one concatenate call per agent)
        full = np.concatenate([np.stack([obs[a] for a in names]), extra[rows]], axis=1)
        return dict(zip(names, full, strict=True))

    def _parse(self, actions: dict[str, Any]) -> np.ndarray:
        live = self.env.agents
        if not live:
            raise RuntimeError("CCBFShield.step called before reset() or after the episode ended; "
                               "call reset() first")
        # the usual case, every agent acting, is one set comparison; else name what is wrong
        if not (live == self._agents and actions.keys() == self._agent_set):
            unknown = [a for a in actions if a not in self._row]
            if unknown:
                raise ValueError(f"CCBFShield: actions for unknown agent(s) {unknown}; agents are "
                                 f"{self._agents[0]} … {self._agents[-1]}")
            missing = [a for a in live if a not in actions]
            if missing:
                raise ValueError(f"CCBFShield: no action for live agent(s) {missing}; every live agent must "
                                 "act")
        c = self.core.filter.dynamics.control_dim
        try:  # fast path: every action converts at once (real numbers only); the loop names a bad one
            stacked = as_action_array([actions[a] for a in live], "CCBFShield: actions", (len(live), c))
        except ValueError:
            stacked = None
        if stacked is not None and live == self._agents:   # every agent acts, in agent order: as they are
            return stacked
        u = np.zeros((len(self._agents), c))
        if stacked is not None:
            u[[self._row[a] for a in live]] = stacked
            return u
        for a in live:                               # the first bad action raises, naming its agent
            u[self._row[a]] = as_action_array(actions[a], f"CCBFShield: action of {a}", (c,))
        return u

    # -- PettingZoo API ------------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None):
        obs, infos = self.env.reset(seed=seed, options=options)
        self.core.reset(self.env.unwrapped.poses)
        self.stats = EpisodeStats()
        self._warned = False
        self._warned_violation = False
        self._last_failure: int | None = None
        self._recovered_at: int | None = None
        self.episode += 1
        self._t = 0
        self._pose_epoch = getattr(self.env.unwrapped, "pose_epoch", None)
        b = float(self._barrier.value(self.env.unwrapped.poses))
        est = self.core.estimates
        c = self.core.filter.dynamics.control_dim
        for a, info in infos.items():   # the keys and types of every step's infos (SHIELD_INFO_KEYS)
            info.update(shield_barrier_true=b, shield_barrier_estimate=float(est[self._row[a]]),
                        shield_intervened=False, shield_delta_u=0.0, shield_status=OK, shield_fallback=False,
                        shield_links_lost=0, shield_message_age=0, shield_action_nominal=np.zeros(c),
                        shield_action_filtered=np.zeros(c))
        return self._observe(obs), infos

    def step(self, actions: dict[str, Any]):
        u_nom = self._parse(actions)
        base = self._base
        if getattr(base, "pose_epoch", None) != self._pose_epoch:
            self._resync(base)
        res, obs, rewards, terms, truncs, infos, lost, age = self._step_composed(u_nom, base)
        est = self.core.estimates
        # B after the step, computed centrally for logging; the env's own value when it is the same barrier
        b = float(base.barrier_value() if self._env_barrier_value else self._barrier.value(base.poses))
        live = self.core.live
        if (self._last_failure is not None and self._recovered_at is None and live.any()
                and est[live].min() >= 0.0):
            self._recovered_at = self._t
            self.stats.recovery_steps = self._t - self._last_failure
        # the env's cost judges the requirement itself (its requirement_met() is the same verdict, in
        # O(1)); an env without either is judged by B < 0
        if self._env_judges:
            violated = not base.requirement_met()
        else:
            costs = [info["cost"] for info in infos.values() if "cost" in info]
            violated = any(c > 0.0 for c in costs) if costs else b < 0.0
        # per-robot columns as Python lists, once: the infos take them, and on them the episode totals are
        # builtins (cheaper than numpy's reductions at the sizes the dict API runs); the action rows are
        # views of arrays made fresh this step, so nothing aliases later state
        est_l, status_l, delta_l = est.tolist(), res.status.tolist(), res.delta.tolist()
        intervened_l = res.intervened.tolist()
        not_ok = any(status_l)      # (the usual step is all ``ok``: nobody got the fallback)
        if not_ok:
            fallback = is_fallback(res.status)
            fallback_l = fallback.tolist()
        else:
            fallback, fallback_l = None, self._none_n
        if self.core.gain["capped_now"] and not self._warned_gain:
            self._warned_gain = True
            g, kdt = self.core.gain, self._k_L * base.dt
            warnings.warn(f"CCBFShield step {self._t}: continuous mode runs eq. (16) with eq. (15)'s Euler "
                          f"weights k_L·dt = {kdt:.3g}, but on {g['capped_now']} links that exceeds the cap "
                          "1/(1 + max(deg_i, deg_j)) that keeps the mixing a convex combination; those links "
                          f"mix at the cap (effective k_L down to {g['min_k_L']:.3g} of the stated "
                          f"{self._k_L:g}). "
                          "shield.core.gain counts every step; lower k_L or dt to run the paper's gain "
                          "exactly.", GainWarning, stacklevel=2)
        live_est = est_l if self.core.all_live else est[live].tolist()
        self.stats.add(b, violated, live_est, status_l, intervened_l, delta_l, res.clipped.tolist())
        self.log.record(self.episode, self._t, b, est, res.status, res.intervened, res.delta, violated,
                        notable=not_ok or any(intervened_l))
        if self.core.hold_steps is not None:
            self.stats.holds += int(np.count_nonzero(self.core.held))
        if self._mode != "off" and violated and not self._warned_violation:
            self._warned_violation = True  # once per episode; every violation step is counted and logged
            dead = not self.core.all_live
            cause = ("robots have failed: if the last ones in range failed, no action restores the "
                     "requirement at once" if dead else "an assumption of the guarantee broke")
            warnings.warn(f"CCBFShield step {self._t}: the requirement is broken under the shield "
                          f"(B(x) = {b:.3g}); {cause} (README, Reliability; the log and the episode summary "
                          "count every step).", GuaranteeWarning, stacklevel=2)
        if not self._warned and self._mode != "off" and not_ok and fallback.any():
            self._warned = True  # once per episode; every event is counted in the summary and the log
            names = [self._agents[i] for i in np.flatnonzero(fallback)[:10]]
            warnings.warn(f"CCBFShield step {self._t}: no admissible action for {names} "
                          f"({STATUS_NAMES[int(res.status[fallback][0])]}); they got the fallback. An "
                          "assumption of the guarantee broke (see the log and the episode summary).",
                          GuaranteeWarning, stacklevel=2)
        if not self.env.agents:           # the episode ended: its summary, kept and logged
            self.last_episode = self.stats.summary()
            self.log.episodes.append({"episode": self.episode, **self.last_episode})
        columns = (est_l, intervened_l, list(u_nom), list(res.u), delta_l, status_l, fallback_l,
                   self._zero_n if lost is None else lost.tolist())
        if list(infos) == self._agents:   # every agent, in row order: walk the columns side by side
            per_agent = zip(infos.values(), *columns, strict=True)
        else:
            per_agent = ((info, *(col[self._row[a]] for col in columns)) for a, info in infos.items())
        for info, e, itv, un, uf, d, st, fb, lo in per_agent:   # (item assignments: a third of the time
            info["shield_barrier_true"] = b                     # of one update(**kwargs) per agent)
            info["shield_barrier_estimate"] = e
            info["shield_intervened"] = itv
            info["shield_delta_u"] = d
            info["shield_status"] = st
            info["shield_fallback"] = fb
            info["shield_links_lost"] = lo
            info["shield_message_age"] = age
            info["shield_action_nominal"] = un
            info["shield_action_filtered"] = uf
        return self._observe(obs, est), rewards, terms, truncs, infos

    def _resync(self, base) -> None:
        """Poses were assigned from outside the dynamics since the last step (the env's ``pose_epoch``
        changed): re-synchronise the consensus before deciding, so the sum invariant holds and every
        estimate is ``B(x)`` at once; warn now if the assigned poses are outside the safe set."""
        self._pose_epoch = getattr(base, "pose_epoch", None)
        est = self.core.resync(base.poses)
        self.stats.resyncs += 1
        live = self.core.live
        met = getattr(base, "requirement_met", None)
        outside = (not met()) if callable(met) else bool(live.any() and est[live].min() < 0.0)
        if self._mode != "off" and outside:
            warnings.warn(f"CCBFShield step {self._t + 1}: the poses assigned from outside the dynamics are "
                          "outside the safe set (the requirement is broken); the consensus was "
                          "re-synchronised but no action can undo a teleport. Assign safe poses, or start "
                          'there with reset(options={"poses": ...}).', GuaranteeWarning, stacklevel=3)

    def _step_composed(self, u_nom: np.ndarray, base):
        """The shield's step: :meth:`ShieldCore.step` (decide, the env's step, innovate, failures) around
        this env, plus the link telemetry."""
        n = len(self._agents)
        edges = base.communication_edges()
        delivery = base.deliver(self.core.y.reshape(n, -1)) if self._channel else None
        lost, age = None, 0              # (None: no link could be lost)
        if delivery is not None:  # graph links an end did not use this step (lost, or one-sided)
            ok, age = delivery[1], int(delivery[2])
            if self.core.exchange == "handshake":
                ok = np.repeat(ok.all(axis=1, keepdims=True), 2, axis=1)
            lost = np.bincount(edges[:, 0], ~ok[:, 0], n) + np.bincount(edges[:, 1], ~ok[:, 1], n)
            lost = lost.astype(np.int64)
            self.stats.links_lost += int(lost.sum())
        res, newly, out = self.core.step(base.poses, edges, u_nom, self._move, delivery=delivery)
        self._t += 1
        if newly.size:
            self.stats.failures += int(newly.size)
            self._last_failure, self._recovered_at = self._t, None
        return (res, *out, lost, age)

    def _move(self, u: np.ndarray):
        """The env's step on the filtered actions (``ShieldCore.step``'s ``move``): the env's array twin
        when this wrapper sits right on it and every agent acts (protocol: optional ``step_array``; no
        per-agent dicts of actions in, one observation array out), else its dict ``step``."""
        base, live = self._base, self.env.agents
        if self._array_step and live == self._agents:
            out = base.step_array(u)
        elif live == self._agents:
            out = self.env.step(dict(zip(live, u, strict=True)))
        else:
            out = self.env.step({a: u[self._row[a]] for a in live})
        return base.poses, (base.failed if self._can_fail else None), out

    def __str__(self) -> str:
        return f"CCBFShield<{self.mode}, γ={self.gamma}, k_L={self.k_L}, backend={self.backend}>({self.env})"
