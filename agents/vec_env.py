"""An SB3 ``VecEnv`` over the batched swarm: one slot per robot, parameter sharing, shield on or off.

``E`` env copies × ``n`` robots = ``E·n`` SB3 slots, stepped as one batch of arrays
(:class:`envs.swarm_comm.batched.BatchedSwarmComm` and :class:`ccbf_marl.shield_core.ShieldCore`); the
training loop never goes through per-agent dicts. No SuperSuit: it is semi-maintained and breaks on
agent death, and a fixed agent set needs no padding.

What a slot sees is exactly what :class:`ccbf_marl.CCBFShield` gives a policy: the env's local
observation with the shield's fields appended (own y, own estimate, neighbours' y-messages). The fields
are appended with ``shield="off"`` too, so one policy can be trained with the shield and evaluated
without it (and the reverse).

SB3's VecEnv contract: ``reset()`` returns observations and fills ``reset_infos``; ``step_wait()``
returns ``(obs, rewards, dones, infos)`` with ``dones`` True on the step a copy ends, and for those
slots ``infos[i]["terminal_observation"]`` (the last observation) and ``infos[i]["TimeLimit.truncated"]``
(always True: the task only ends by time), while ``obs`` already holds the next episode's first
observation (automatic reset). Every slot's info carries ``cost`` (the copy's; Safety-Gymnasium's key); the
shield's per-robot decisions of the last step are in ``last`` (a ``FilterResult``: ``intervened``,
``delta``, ``status``, …) and running totals in ``shield_totals``, which
:class:`agents.training.ShieldMetricsCallback` logs — arrays, not one dict entry per slot and field.

The learner stores the action the policy sampled (the *nominal* one): the filter is part of the
environment it learns. ``intervention_penalty`` λ subtracts ``λ·‖Δu‖`` from a robot's reward.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices

from ccbf_marl.errors import ConfigError, check_int, fixed, real_number
from ccbf_marl.shield_core import ShieldCore
from ccbf_marl.solvers import is_fallback
from ccbf_marl.validation import as_action_array
from envs.swarm_comm.batched import BatchedSwarmComm


class _SharedInfo(dict):
    """A read-only info dict that several slots share (see ``SwarmVecEnv.step_wait``); copy it to edit."""

    def _refuse(self, *args, **kwargs):
        raise TypeError("SwarmVecEnv shares this info dict between slots; it is read-only. Copy it first: "
                        "info = dict(info)")

    __setitem__ = __delitem__ = update = pop = popitem = clear = setdefault = __ior__ = _refuse

    def __reduce__(self):  # pickles (e.g. into a replay buffer) as the plain dict it reads as
        return dict, (dict(self),)


_COST_INFOS = np.array([_SharedInfo(cost=0.0), _SharedInfo(cost=1.0)], dtype=object)


class SwarmVecEnv(VecEnv):
    """``E·n`` robot slots of ``E`` swarm copies as one SB3 VecEnv (module docstring).

    Args:
        n_envs: E, env copies stepped together.
        shield: ``"sampled"``, ``"continuous"`` or ``"off"`` (the shield's mode).
        gamma, k_L: the shield's γ and consensus gain.
        intervention_penalty: λ ≥ 0 of the reward term ``−λ·‖Δu‖``.
        seed: seeds the copies' shared generator at the first reset.
        backend: ``"numpy"``, ``"numba"``, ``"auto"`` or ``None`` (``$CCBF_BACKEND``, else auto;
            :mod:`ccbf_marl.backend`); ``str(venv)`` names the one running.
        **env_config: keywords of ``swarm_comm_v0`` (``n_robots``, ``comm_model``, …).
    """

    # fixed when the vec env is built: its copies and its ShieldCore take them then
    n_robots, n_copies, shield_mode, backend = (fixed(f, "build another SwarmVecEnv for another value")
                                                for f in ("n_robots", "n_copies", "shield_mode", "backend"))

    def __init__(self, n_envs: int = 8, shield: str = "sampled", gamma: float = 5.0, k_L: float = 5.0,
                 intervention_penalty: float = 0.0, seed: int | None = None, backend: str | None = None,
                 **env_config: Any) -> None:
        penalty = real_number(intervention_penalty)
        if penalty is None or not penalty < np.inf:   # (an infinite λ makes λ·0 = NaN rewards)
            raise ConfigError("intervention_penalty must be a finite number >= 0, got "
                              f"{intervention_penalty!r}")
        if not penalty >= 0.0:
            raise ConfigError(f"intervention_penalty must be >= 0, got {intervention_penalty!r}")
        seed = None if seed is None else check_int("seed", seed, 0)   # numpy integers too
        self.world = BatchedSwarmComm(n_envs, backend=backend, **env_config)
        w = self.world
        self._backend = w.backend
        self._n_robots, self._n_copies = w.n_robots, w.n_envs
        self._shield_mode, self.penalty = shield, penalty
        self.core = ShieldCore(w.barrier, w.dynamics, w.n_robots, w.dt, gamma=gamma, k_L=k_L, mode=shield,
                               backend=self._backend)
        extra = w.barrier.n_terms * w.barrier.width * (1 + w.neighbours) + 1
        inner = w.observation_space
        self._extra, self._inner_dim = extra, inner.shape[0]
        self.estimate_column = self.core.estimate_column(inner.shape[0])
        """the column of each slot's own estimate of B in its observation (``RelayGoToGoal`` reads it)"""
        obs_space = self.core.observation_space(inner, w.neighbours)
        super().__init__(w.rows, obs_space, w.action_space)
        self._seed = seed
        self._actions: np.ndarray | None = None
        self._actions_shape = (self.num_envs, *self.action_space.shape)
        self._actions_name = (f"SwarmVecEnv actions (one row per slot: {self.num_envs} slots = {w.n_envs} "
                              f"copies × {w.n_robots} robots)")
        self.last = None  # the last step's FilterResult, for callbacks and tests
        self.shield_totals = dict.fromkeys(("slot_steps", "intervened", "cost", "fallback", "delta_u"), 0.0)

    def __str__(self) -> str:
        return (f"SwarmVecEnv<{self._n_copies} × {self._n_robots} robots, shield={self._shield_mode}, "
                f"backend={self._backend}>")

    # -- SB3 API -----------------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        given = [o for o in self._options if o]
        if given:   # (SB3's set_options: a per-slot dict, which one batched world cannot honour; not ignored)
            self._reset_options()
            raise ValueError(f"SwarmVecEnv.reset takes no options, got the keys {sorted(given[0])} "
                             "(set_options); place the robots with set_poses(poses) instead")
        seed = self._seeds[0] if self._seeds[0] is not None else self._seed
        self._seed = None
        self.world.reset(seed=seed)
        self._reset_seeds()
        self.core.reset(self.world.poses)
        self.reset_infos = [{} for _ in range(self.num_envs)]
        return self._full()

    def _require_started(self, method: str) -> None:
        if not self.world.started:
            raise RuntimeError(f"SwarmVecEnv.{method} called before reset(); call reset() (or set_poses()) "
                               "first")

    def step_async(self, actions: np.ndarray) -> None:
        """Take the slots' actions, ``(num_envs, 2)`` real numbers (row = slot, ``num_envs`` = copies ×
        robots); any other shape raises ``ValueError`` (nothing is reshaped), as do bool, strings, complex
        and None (:func:`ccbf_marl.validation.as_action_array`)."""
        self._require_started("step()")
        self._actions = as_action_array(actions, self._actions_name, self._actions_shape)

    def step_wait(self):
        self._require_started("step_wait()")
        if self._actions is None:
            raise RuntimeError("SwarmVecEnv.step_wait() called without step_async(actions) first; call "
                               "step(actions)")
        full, reward, cost, truncated, _ = self._advance(self._actions)
        n = self._n_robots
        dones = np.repeat(truncated, n)
        cost_rows = np.repeat(cost, n)
        # One dict per slot is SB3's contract. Building E·n fresh dicts cost more than the whole physics
        # at 1024 × 8, so a slot gets one of two shared read-only dicts, {"cost": 0.0} or {"cost": 1.0}
        # (SB3 and its wrappers only write to the infos of finished slots, or copy first); a finished
        # slot gets its own plain dict.
        if cost.any():
            infos = _COST_INFOS[(cost_rows > 0.0).view(np.int8)].tolist()
        else:                                   # the usual step: one list repetition, no fancy indexing
            infos = [_COST_INFOS[0]] * self.num_envs
        if truncated.any():
            rows = np.flatnonzero(dones)
            for r in rows:
                infos[r] = {"cost": float(cost_rows[r]), "terminal_observation": full[r].copy(),
                            "TimeLimit.truncated": True}
            full[rows] = self.reset_copies(truncated)[rows]
        return full, reward.astype(np.float32), dones, infos

    def step_copies(self, actions: np.ndarray):
        """One shielded step of every copy, with no automatic reset (the TorchRL adapter's step; SB3's
        ``step_wait`` adds its infos and resets the copies that ended).

        Args:
            actions: ``(num_envs, 2)`` the slots' nominal actions (checked as in :meth:`step_async`).
        Returns:
            ``(obs, reward, cost, truncated, res)``: the slots' observations ``(E·n, D)`` float32, their
            rewards ``(E·n,)`` (with the intervention penalty), the copies' cost ``(E,)`` and truncation
            ``(E,)``, and the filter's :class:`ccbf_marl.safety_filter.FilterResult` (row per slot).
        """
        self._require_started("step_copies()")
        return self._advance(as_action_array(actions, self._actions_name, self._actions_shape))

    def _advance(self, u: np.ndarray):
        w = self.world
        res, _, (reward, cost, truncated) = self.core.step(w.poses, w.communication_edges(), u, self._move)
        if self.penalty:
            reward = reward - self.penalty * res.delta
        self.last = res
        # running totals as arrays: a callback reads them in O(1) instead of summing E·n info dicts
        t = self.shield_totals
        t["slot_steps"] += self.num_envs
        t["intervened"] += int(np.count_nonzero(res.intervened))
        t["cost"] += float(cost.sum()) * self._n_robots
        t["fallback"] += int(np.count_nonzero(is_fallback(res.status)))
        t["delta_u"] += float(res.delta.sum())
        return self._full(), reward, cost, truncated, res

    def reset_copies(self, which: np.ndarray) -> np.ndarray:
        """Start a new episode in the copies where ``which`` (``(E,)`` bool) is True, from the shared
        generator; the others keep their state. Returns every slot's observation."""
        self._require_started("reset_copies()")
        self.world.reset_envs(which)     # checks the mask
        self.core.reset_rows(self.world.poses, np.flatnonzero(np.repeat(which, self._n_robots)))
        return self._full()

    def _move(self, u: np.ndarray):
        """The batched world's step on the filtered actions (``ShieldCore.step``'s ``move``; the copies
        have no failures)."""
        _, reward, cost, truncated, _ = self.world.step(u, observe=False)
        return self.world.poses, None, (reward, cost, truncated)

    def set_poses(self, poses: np.ndarray) -> np.ndarray:
        """Place every robot (``(E·n, 3)`` rows ``[x, y, θ]``, copy-major) as if an episode started there:
        the consensus restarts at ``y = φ(x)`` and the step counters at 0. Returns the observations.

        For tests and for comparing with the dict env from the same start (``env.unwrapped.poses``).
        """
        self.world.set_poses(poses)
        self.world.t[:] = 0
        self.core.reset(self.world.poses)
        return self._full()

    def _full(self) -> np.ndarray:
        """The slots' observations: the env's columns, then the shield's, filled in one buffer."""
        w = self.world
        out = w.observe(extra=self._extra)
        return self.core.features(w.neighbour_slots, w.neighbour_mask, out=out, col0=self._inner_dim)

    def close(self) -> None:
        pass

    # -- attribute plumbing (one world serves every slot) --------------------------------------------
    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(self.world, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        raise AttributeError("SwarmVecEnv slots share one batched world; configure it at construction")

    def env_method(self, method_name: str, *method_args, indices: VecEnvIndices = None, **method_kwargs):
        return [getattr(self.world, method_name)(*method_args, **method_kwargs)
                for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class, indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
