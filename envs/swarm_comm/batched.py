"""``E`` copies of ``swarm_comm_v0`` stepped as arrays: the training path (no per-agent dicts).

Row ``e·n + i`` of every array is robot i of env copy e. Physics, graph, observations, rewards and
costs are those of :class:`envs.swarm_comm.env.SwarmCommEnv` (``tests/envs/test_batched.py`` checks
row-for-row equality), computed for all ``E·n`` robots in one pass. The copies share a config and one
seeded generator; :meth:`reset_envs` restarts a subset (the SB3 adapter does that for finished copies).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding

from ccbf_marl.backend import resolve as resolve_backend
from ccbf_marl.dynamics import Unicycle
from ccbf_marl.errors import check_int, fixed
from ccbf_marl.types import Edges, FloatArray, States
from ccbf_marl.validation import as_action_array, immutable, read_only_view
from envs.swarm_comm import observations as obs_mod
from envs.swarm_comm import rewards as rew_mod
from envs.swarm_comm import world_kernels
from envs.swarm_comm.config import FIELDS, SwarmCommConfig, check_poses, make_config
from envs.swarm_comm.env import _float32_inside
from envs.swarm_comm.graph import connect_components, edges_from_slots_batched, k_nearest_batched
from envs.swarm_comm.world import make_barrier, make_dynamics, pose_terms, sample_start


class BatchedSwarmComm:
    """``n_envs`` stacked copies of the env (module docstring).

    Args:
        n_envs: E, the number of copies.
        config: a ready :class:`SwarmCommConfig`; keywords, if any, build one (same keywords as the env).
    """

    # fixed when the copies are built: the compiled step and a ShieldCore take them then
    n_envs, n_robots, neighbours, dt, dynamics, barrier, config, backend = (
        fixed(f, "build another BatchedSwarmComm for another value")
        for f in ("n_envs", "n_robots", "neighbours", "dt", "dynamics", "barrier", "config", "backend"))

    def __init__(self, n_envs: int, config: SwarmCommConfig | None = None, **kwargs: Any) -> None:
        n_envs = check_int("n_envs", n_envs, 1)   # Python or numpy integer (ConfigError, a ValueError)
        if config is not None and not isinstance(config, SwarmCommConfig):
            raise TypeError(f"config must be a SwarmCommConfig (or None), got {type(config).__name__}")
        if config is None:
            config = make_config(**kwargs)
        elif kwargs:  # keywords override the config's fields, as in the env (not silently dropped)
            config = make_config(**{**{f: getattr(config, f) for f in FIELDS}, **kwargs})
        cfg = self._config = config
        if cfg.faults:
            raise ValueError("BatchedSwarmComm simulates fault-free copies only; link drops, delays, noise "
                             "and failures are modelled by the dict env (swarm_comm_v0.parallel_env)")
        if cfg.render_mode is not None:   # (it would be accepted and then do nothing)
            raise ValueError(f"BatchedSwarmComm does not render (render_mode={cfg.render_mode!r}): render "
                             "the dict env (swarm_comm_v0.parallel_env(render_mode=...)) instead")
        self._n_envs, self._n_robots = n_envs, cfg.n_robots
        self.rows = self._n_envs * self._n_robots
        self._dt, self._neighbours, self.max_cycles = cfg.dt, cfg.neighbours, cfg.max_cycles
        self._dynamics, self._barrier = make_dynamics(cfg), make_barrier(cfg)
        # immutable (ccbf_marl.validation.immutable): the compiled step reads its own copy (advance_params)
        self.base_station = immutable(np.array(cfg.base_station, dtype=np.float64))
        self.goal = immutable(np.array(cfg.goal, dtype=np.float64))
        low, high = _float32_inside(self._dynamics.control_low, self._dynamics.control_high)
        self.action_space = spaces.Box(low, high, dtype=np.float32)
        self.observation_space = obs_mod.observation_space(cfg.neighbours, cfg.obs_clip)
        self._effort_scale = self._dynamics.control_high.copy()
        if cfg.dynamics == "single_integrator":
            self._effort_scale[:] = cfg.speed
        self.np_random, _ = seeding.np_random(None)
        self._poses: States = np.zeros((self.rows, 3))
        self._poses_view: States | None = None
        self.t = np.zeros(self._n_envs, dtype=np.int64)
        self._backend = resolve_backend(cfg.backend)     # (ccbf_marl.backend)
        # the compiled mirror for the graph, the observations and (for the Unicycle itself) the move
        self._compiled = self._backend.compiled
        self._frozen = np.zeros(self.rows, dtype=bool)   # no failures in the batch: nobody is frozen
        self._advance_params = world_kernels.advance_params(cfg, self.goal, self.base_station)
        self.render_mode = None  # SB3 asks; the batch does not render (use the dict env for that)
        self.started = False     # whether the copies have a state: reset() or set_poses() was called

    @property
    def poses(self) -> States:
        """``(E·n, 3)`` the copies' poses stacked, a read-only view (writing into it would leave the graph,
        the requirement, the observations and a ShieldCore's consensus stale): :meth:`set_poses` places the
        robots."""
        self._poses_view = read_only_view(self._poses, self._poses_view)
        return self._poses_view

    @poses.setter
    def poses(self, value: States) -> None:
        raise AttributeError("BatchedSwarmComm.poses is read-only: set_poses(poses) places the robots (and "
                             "recomputes what depends on them)")

    def __setstate__(self, state: dict) -> None:
        """Unpickle; the goal and the base station immutable again (numpy unpickles arrays writable)."""
        self.__dict__.update(state)
        self.goal, self.base_station = immutable(self.goal), immutable(self.base_station)
        self._poses.setflags(write=False)
        self._poses_view = None

    def _require_started(self, method: str) -> None:
        if not self.started:
            raise RuntimeError(f"BatchedSwarmComm.{method} called before reset(); call reset() (or "
                               "set_poses()) first")

    # -- state ---------------------------------------------------------------------------------------
    def reset(self, seed: int | None = None) -> np.ndarray:
        """Restart every copy; ``seed`` (an integer >= 0, Python or numpy) reseeds the shared generator.
        Returns ``(E·n, D)`` observations."""
        if seed is not None:
            self.np_random, _ = seeding.np_random(check_int("seed", seed, 0))
        return self.reset_envs(np.ones(self._n_envs, dtype=bool))

    def reset_envs(self, which: np.ndarray) -> np.ndarray:
        """Restart the copies where ``which`` (``(E,)`` bool) is True; returns all observations. Before the
        first :meth:`reset` (or :meth:`set_poses`) every copy must restart: the others have no state."""
        mask = np.asarray(which)
        if mask.shape != (self._n_envs,) or mask.dtype != np.bool_:
            raise ValueError(f"which must be a ({self._n_envs},) bool mask of the copies to restart, got "
                             f"{mask.dtype} of shape {mask.shape}")
        which = mask
        if not self.started and not which.all():
            raise RuntimeError("BatchedSwarmComm.reset_envs() called before reset() with copies "
                               f"{np.flatnonzero(~which).tolist()} left out, which have no state yet; call "
                               "reset() (or set_poses()) first")
        n, p = self._n_robots, self._poses.copy()   # (a new array: the one handed out stays as it was)
        for e in np.flatnonzero(which):
            p[e * n:(e + 1) * n] = sample_start(self.np_random, self._config)
        self._poses = p
        self.t[which] = 0
        self._update()
        rows = np.repeat(which, self._n_robots)
        if not hasattr(self, "_reached"):
            self._reached = np.zeros(self.rows, dtype=bool)
        self._reached[rows] = (self._d_goal <= self._config.goal_radius)[rows]
        self.started = True
        return self._observations()

    def set_poses(self, poses: States) -> np.ndarray:
        """Place every robot (``(E·n, 3)`` real numbers) and recompute what depends on the poses; returns
        observations."""
        self._poses = check_poses(poses, self.rows, "poses")   # a copy: the caller keeps its array
        self._update()
        self._reached = self._d_goal <= self._config.goal_radius
        self.started = True
        return self._observations()

    def _update(self, terms: tuple | None = None) -> None:
        """Recompute what depends on the poses; ``terms`` (in the order of :func:`pose_terms`) when the
        compiled step already has them."""
        p, cfg = self._poses, self._config
        p.setflags(write=False)   # (nothing writes poses in place; then the view `poses` cannot be flipped)
        t = pose_terms(p, self.goal, self.base_station, cfg) if terms is None else terms
        self._cos_sin, self._d_goal, self._in_range, self._link, self._sq_base = t
        self._nb = k_nearest_batched(p[:, :2].reshape(self._n_envs, self._n_robots, 2), cfg.neighbours,
                                     cfg.neighbour_range, compiled=self._compiled)
        self._edges = None

    def _observations(self, out: np.ndarray | None = None) -> np.ndarray:
        return obs_mod.observe_all(self._poses, self._cos_sin, self.goal, self.base_station, self._link,
                                   self._nb, self._config.obs_clip, out=out, compiled=self._compiled)

    def observe(self, extra: int = 0) -> np.ndarray:
        """``(E·n, D + extra)`` float32: the current observations in the first ``D`` columns, ``extra``
        columns left for the caller to fill (the SB3 adapter appends the shield's fields there)."""
        self._require_started("observe()")
        out = np.empty((self.rows, self.observation_space.shape[0] + extra), dtype=np.float32)
        return self._observations(out)

    # -- the shield protocol, on stacked rows ---------------------------------------------------------
    def communication_edges(self) -> Edges:
        """Undirected edges of all copies, indices into the stacked rows (copies never connect)."""
        self._require_started("communication_edges()")
        if self._edges is None:
            edges = edges_from_slots_batched(self._nb.slots, self._nb.mask, self._n_robots,
                                             compiled=self._compiled)
            if self._config.graph == "knn_connected":  # per copy (copies never connect)
                n = self._n_robots
                parts = []
                for e in range(self._n_envs):
                    sel = edges[(edges[:, 0] >= e * n) & (edges[:, 0] < (e + 1) * n)] - e * n
                    parts.append(connect_components(self._poses[e * n:(e + 1) * n, :2], sel,
                                                    self._config.neighbour_range) + e * n)
                edges = np.vstack(parts).astype(np.intp)
            self._edges = edges
        return self._edges

    @property
    def neighbour_slots(self) -> np.ndarray:
        self._require_started("neighbour_slots")
        return self._nb.slots

    @property
    def neighbour_mask(self) -> np.ndarray:
        self._require_started("neighbour_mask")
        return self._nb.mask

    def barrier_values(self) -> FloatArray:
        """``(E,)`` the true B of every copy."""
        self._require_started("barrier_values()")
        return self._barrier.swarm_values(self._poses, self._n_envs)

    def requirement_met(self) -> np.ndarray:
        """``(E,)`` the swarm requirement per copy (the env's cost is ``1 − met``)."""
        self._require_started("requirement_met()")
        if self._config.comm_model == "disk":
            return self._in_range.reshape(self._n_envs, -1).any(axis=1)
        log_fail = np.log1p(-self._link).reshape(self._n_envs, -1).sum(axis=1)
        return -np.expm1(log_fail) >= self._config.min_success

    # -- step ------------------------------------------------------------------------------------------
    def step(self, actions: np.ndarray, observe: bool = True
             ) -> tuple[np.ndarray | None, FloatArray, FloatArray, np.ndarray, dict]:
        """Advance all copies one period.

        Args:
            actions: ``(E·n, 2)`` finite real numbers (out-of-bounds rows are clipped and counted; bool,
                strings, complex, None refused, see :func:`ccbf_marl.validation.as_action_array`).
            observe: build the observations; ``False`` returns None in their place (a caller that
                builds them itself with :meth:`observe` saves one pass).
        Returns:
            observations ``(E·n, D)`` float32, rewards ``(E·n,)``, cost ``(E,)``, truncated ``(E,)`` bool
            and an info dict of arrays (``clipped`` ``(E·n,)``, ``at_goal`` ``(E·n,)``).
        """
        self._require_started("step()")
        u = as_action_array(actions, "actions")
        if u.shape != (self.rows, 2):
            raise ValueError(f"actions must have shape ({self.rows}, 2), got {u.shape} (one row per robot: "
                             f"row e·{self._n_robots} + i is robot i of copy e, {self._n_envs} copies)")
        if not np.isfinite(u).all():
            bad = int(np.flatnonzero(~np.isfinite(u).all(axis=1))[0])
            raise ValueError(f"action of row {bad} (env {bad // self._n_robots}, robot "
                             f"{bad % self._n_robots}) is not finite: {u[bad].tolist()}")
        cfg = self._config
        if self._compiled and type(self._dynamics) is Unicycle:
            # the compiled mirror of dynamics.step + rewards.total (world_kernels), in one pass
            self._poses, terms, r, clipped = world_kernels.advance(self._poses, u, self._frozen, cfg,
                                                                  self._advance_params, self._d_goal,
                                                                  self._reached)
            self._update(terms)
        else:
            u, clipped = self._dynamics.clip(u)
            d_prev = self._d_goal
            self._poses = self._dynamics.step(self._poses, u, self._dt)
            self._update()
            r, self._reached = rew_mod.total(d_prev, self._d_goal, self._reached, u, self._effort_scale, cfg)
        self.t += 1
        truncated = self.t >= self.max_cycles
        cost = 1.0 - self.requirement_met().astype(np.float64)
        info = {"clipped": clipped, "at_goal": self._d_goal <= cfg.goal_radius}
        return (self._observations() if observe else None), r, cost, truncated, info
