"""# Swarm communication (``swarm_comm_v0``)

| | |
|---|---|
| Import | ``from envs import swarm_comm_v0`` |
| API | ``parallel_env(**config)`` (``ParallelEnv``), ``env(**config)`` (AEC), ``raw_env`` (the class) |
| Agents | ``robot_0 … robot_{n-1}``, ``n = n_robots`` (default 8); a fixed set |
| Action space | ``Box(control_low, control_high, (2,), float32)`` |
| Observation space | ``Box((7 + 3k,), float32)``, finite bounds, ``k = neighbours`` |
| State space | ``Box((4n + 4,), float32)`` |

A swarm of unicycle (or single-integrator) robots starts scattered about a base station and is asked
to reach a destination that lies outside the base station's range, while at least one robot (disk
model) or the swarm as a whole (probability model) must keep its link to the base station: the
setting of the paper's Figs. 2–4. The task conflicts with the safety requirement on purpose; the env
reports violations as a cost and leaves their prevention to a shield (``ccbf_marl.CCBFShield``).

## Agents and episode
Every robot is an agent. No robot terminates; all truncate together after ``max_cycles`` steps, after
which ``env.agents == []``. ``step`` before ``reset`` or after the end raises ``RuntimeError``.
``env.max_cycles`` is a plain attribute read at every step (PettingZoo's tests set it).

## Actions
Unicycle: ``[v, ω]`` with ``v ∈ [0, v_max]``, ``ω ∈ [-w_max, w_max]``. Single integrator: ``[vx, vy]`` in
the box ``[-speed, speed]²``. The float32 bounds of the Box are the model's bounds rounded inwards (so
``float32(0.1)`` becomes ``0.099999994``), so no sample of the action space is ever clipped by the box;
the single integrator then scales a velocity with ``‖u‖ > speed`` back onto the speed disc (direction
kept). An action is an array (or list) of two real numbers, integer or float of any width, converted
to float64 (``ccbf_marl.validation.as_action_array``), so a float64 action is used exactly as received.
Out-of-bounds actions are clipped (``dynamics.clip``), flagged in
``infos[a]["action_clipped"]`` and counted in ``env.unwrapped.clip_count``. The pose is integrated with
``dynamics.step`` of :mod:`ccbf_marl.dynamics` (the unicycle's exact arc), the call the shield predicts
with.

Bad actions raise ``ValueError`` naming the robot: a key that is not a live agent, a missing live
agent, a shape other than ``(2,)`` (nothing is reshaped), an entry that is not a real number (bool,
complex, a string such as ``"0.05"``, bytes, ``None``, an object array holding any of these), a NaN or
infinite entry. ``step_array`` checks the same on its ``(n, 2)`` array.

## Observations (per robot; "robot frame" = rotated by ``−θ``; positions clipped to ``±obs_clip``)
| index | content |
|---|---|
| 0, 1 | ``cos θ``, ``sin θ`` |
| 2, 3 | goal centre relative to the robot, robot frame |
| 4, 5 | base station relative to the robot, robot frame |
| 6 | link: disk 1.0 if ``‖p − o‖ ≤ comm_radius`` else 0.0; probability ``p_max·exp(−(d/comm_radius)²)`` |
| 7 … 7+2k−1 | k nearest neighbours' offsets ``(dx, dy)``, robot frame, nearest first; 0 where masked |
| 7+2k … 7+3k−1 | mask: 1.0 real neighbour, 0.0 padding (``n − 1 < k``) or beyond ``neighbour_range`` |
| 7+3k | only with a failure model (``failures`` or ``failure_rate``): 1.0 once the robot has failed |

``envs.swarm_comm.observations.ObsLayout(k)`` names these slices. ``state()``: per robot
``[x, y, cos θ, sin θ]`` (x, y clipped), then the base station (2) and the goal (2).

## Rewards (per robot; ``envs/swarm_comm/rewards.py``)
``progress_coef·(d⁻ − d)`` (d = distance to the goal centre; potential-based) ``+ arrival_bonus`` on the
first step of the episode a robot is within ``goal_radius`` ``− effort_coef·((v/v_max)² + (ω/w_max)²)``
(unicycle) or ``− effort_coef·(‖u‖/speed)²`` (single integrator), for the applied (clipped) action. No
term rewards safety.

## Safety specification and cost
``env.unwrapped.barrier`` is the ``ccbf_marl`` barrier of the requirement: ``or_constraint(base_station,
comm_radius, margin)`` (disk: at least one robot within ``comm_radius``, §V-A) or
``probability_constraint(GaussianLink(base_station, comm_radius, p_max), min_success, margin)``
(``1 − Π_i(1 − p_i) ≥ min_success``, §V-B). ``barrier_value()`` is ``barrier.value(poses)``, the true B(x).
``infos[a]["cost"]`` is 1.0 on a step (and at reset) where the *requirement itself* is broken (disk: no
robot within ``comm_radius``; probability: ``1 − Π_i(1 − p_i) < min_success``), else 0.0, the same for
all agents (Safety-Gymnasium's convention). The barrier is stricter than the requirement by its
``margin`` (1e-6 by default, docs/design.md §3), so ``B(x) ≥ 0`` implies ``cost == 0`` and ``cost == 1``
implies ``B(x) < 0``; a shield that holds B at 0 to rounding (``B ≈ −1e-16``) still meets the
requirement and is not charged. ``requirement_met()`` gives the same verdict as a bool.

## Infos (per robot, after reset and every step)
``cost`` (float, above), ``failed`` (bool: the robot has failed, see Faults), ``in_range`` (bool; disk:
``d ≤ comm_radius``; probability: ``p_i ≥ min_success``), ``link_probability`` (float; probability
model ``p_i``, disk 1.0/0.0), ``at_goal`` (bool, ``d ≤ goal_radius`` now), ``action_clipped`` (bool,
this step; False at reset).

## Protocol for the shield (``env.unwrapped``)
``poses`` ``(n, 3)`` float64 ``[x, y, θ]`` in agent order (assigning it updates the derived quantities and
``pose_epoch``, a counter of the times poses were set from outside the dynamics: ``CCBFShield`` then
re-synchronises its consensus before its next step; the array handed out is a read-only view: assign a
whole array);
``base_station``, ``goal`` ``(2,)`` float64 (immutable: no write, no flipping the flag back);
``comm_radius``, ``min_success``, ``dt``, ``n_robots``, ``neighbours``; ``dynamics``; ``barrier``
(read-only: fixed when the env is built, an assignment raises ``AttributeError``); ``config``;
``communication_edges()`` → ``(E, 2)`` intp edges
``i < j``, unique, sorted, for the current poses; ``neighbour_slots`` ``(n, k)`` intp (the observation's
neighbours, nearest first, padding = own index) and ``neighbour_mask`` ``(n, k)`` bool. With faults:
``failed`` ``(n,)`` bool, ``link_status()`` ``(E, 2)`` bool (which direction of each edge gets through
this step), ``deliver(messages)`` → ``(values (E, 2, K), ok (E, 2), age)`` (the message channel: drops,
delay, noise), ``can_fail`` and ``imperfect_channel`` (whether the shield must track flows or use
``deliver``). Failed robots' links are not in ``communication_edges()``.
Array twins (optional protocol members, for wrappers that hold all actions as one array):
``step_array(u)`` is ``step`` with ``u`` ``(n, 2)`` and the observations returned as one ``(n, D)``
float32 array (rewards, terminations, truncations and infos as dicts, as ``step``); ``observation_array``
is the last observations as that array (its rows are the observation dict's values; read-only use).

## Speed
With the numba backend (``backend=``, below; numba is part of ``[all]``) the unicycle step (clip, arc,
pose terms, rewards, observations) and the k-NN graph run as compiled loops, the mirror of the numpy code
(``envs/swarm_comm/world_kernels.py``, ``graph_kernels.py``; a cell grid above 64 robots), within 1e-10
of it (``tests/test_backends.py``); from 512 rows on they run on numba's threads, with the one-thread
result exactly (``ccbf_marl/threads.py``; ``CCBF_THREADS=0`` turns them off). ``envs.swarm_comm.batched``
steps E copies as arrays for training.

## Faults (``envs/swarm_comm/faults.py``; all off by default, all from the seeded generator)
Link drops (``link_drop`` per link per step, ``link_drop_mode``), message delay and noise act on the
channel the shield's messages go through (``deliver``); robot failures act on the physics: a failed
robot stops moving and communicating, stays in the agent list (flagged in ``infos[a]["failed"]`` and
the observation) and no longer counts for the requirement, ``barrier_value()`` or the cost.

## Arguments (``envs/swarm_comm/config.py``; unknown keywords raise ``TypeError``, bad values ``ValueError``)
Numeric arguments take Python or numpy numbers (``np.int64(8)``, ``np.float32(0.5)``, 0-d arrays); bool,
strings and complex are refused. Values whose arithmetic in the env would overflow float64 (a squared
radius, ``n_robots·comm_radius²``, the distance between base station and goal, the farthest a robot can
drive in an episode, the largest reward) are refused naming the fields and the limit, and so is an
``obs_clip`` beyond float32.

``n_robots=8``: number of robots (integer ≥ 1).

``neighbours=3``: k of the k-nearest-neighbour communication graph and the number of neighbour slots
in the observation (integer ≥ 1; the paper's experiment uses 3).

``neighbour_range=None``: if a positive float, k-NN links longer than this are cut (masked in the
observation, absent from the graph).

``graph="knn"``: the communication graph. ``"knn"`` is the k-NN union (the paper's |N_i| = 3), which
can split the swarm into closed groups: safety holds, but consensus then averages within each group
and a group can hold back forever. ``"knn_connected"`` adds the fewest shortest links that reconnect
it (within ``neighbour_range``, if set; after failures, the live robots among themselves, since a failed
robot does not relay); the observation's neighbour slots stay the k nearest.

``comm_model="disk"``: ``"disk"`` (the OR constraint, §V-A) or ``"probability"`` (the Gaussian link
model, §V-B).

``comm_radius=0.5``: radius of the base station's disk (disk model) or the length scale of the link
probability (probability model), metres, > 0.

``p_max=0.9``: link success probability at the base station (probability model), in (0, 1).

``min_success=0.1``: q, the required swarm link success probability (probability model), in (0, 1).

``margin=1e-6``: the barrier's margin ε (``Φ(c) = c − ε``), in [``barrier.min_margin(n_robots)``, 0.01):
the floor (1.1e-13 for the defaults, ``256·n·ε_mach·(r + ‖o‖_∞)²``) is the smallest margin the float
arithmetic can honour, and a smaller one (0 included) is a ``ConfigError`` naming it.

``dynamics="unicycle"``: ``"unicycle"`` or ``"single_integrator"``.

``v_max=0.1``: the unicycle's bound on its forward speed v (m/s), > 0; ``v ∈ [0, v_max]``.

``w_max=1.0``: the unicycle's bound on its turn rate (rad/s), > 0; ``ω ∈ [-w_max, w_max]``.

``speed=0.1``: the single integrator's bound on ‖u‖ (m/s), > 0.

``dt=0.05``: control period in seconds, > 0.

``max_cycles=400``: steps per episode (integer ≥ 1); all agents truncate after it.

``base_station=(0.0, 0.0)``: base-station position o.

``goal=(1.2, 0.0)``: centre of the destination; by default outside the base station's range, so the
task conflicts with the safety requirement (Fig. 4).

``goal_radius=0.15``: radius of the destination region, > 0.

``start_radius=0.3``: robots start uniformly in the disc of this radius about the base station, with
uniform headings; must be < ``comm_radius`` (every robot starts in range) and, for the probability
model, such that the swarm starts inside the safe set.

``progress_coef=10.0``: weight of the progress term ``progress_coef·(d⁻ − d)`` (≥ 0).

``arrival_bonus=1.0``: reward paid once per robot per episode, on its first step within ``goal_radius`` (≥ 0).

``effort_coef=0.001``: weight of the control-effort penalty on the normalised action (≥ 0).

``obs_clip=10.0``: positions in observations and state are clipped to ``±obs_clip`` (> 0).

``render_mode=None``: ``None``, ``"human"`` (a matplotlib window) or ``"rgb_array"`` (``(H, W, 3)``
uint8 frames).

``preset=None``: ``"paper_fig4"`` sets Fig. 4's setting (8 robots, 3 neighbours, unicycle with
v ∈ [0, 0.1] and ω ∈ [-1, 1], disk model); explicit keywords override it.

``link_drop=0.0``: probability in [0, 1) that a communication link drops on a step.

``link_drop_mode="symmetric"``: ``"symmetric"`` (both ends lose a dropped link) or ``"one_sided"`` (one
direction, chosen at random, is lost).

``message_delay=0``: steps (integer ≥ 0) a message takes to arrive.

``message_noise=0.0``: standard deviation (≥ 0) of Gaussian noise added to every received value.
``CCBFShield`` raises its filter's margin by ``noise_margin(n, σ) = 6·n·σ/√2`` for it; measured 0
requirement-broken steps for σ from 1e-5 to 1e-2 (``scripts/fault_matrix.py``). With the defaults the
shield refuses σ above ≈ 0.026 for the probability model (``ConfigError``: the barrier cannot carry the
margin) and warns at reset above ≈ 0.04 for the disk model (the start is outside the raised barrier).

``failures=None``: ``{"robot_i": step}``: robot i fails at that env step (before it moves). The shield
keeps the requirement while a live robot is in range after each failure (README, Reliability); the
last robots in range failing breaks it, and the shield warns.

``failure_rate=0.0``: probability in [0, 1) that a live robot fails on a step.

## Backend
``backend=None``: ``"numpy"`` (the readable reference), ``"numba"`` (its compiled mirror where it
applies: the unicycle's step, the k-NN graph, the observations) or ``"auto"`` (numba where it can run and
is current, else numpy, saying why); ``None`` reads ``$CCBF_BACKEND``, else ``"auto"``. The two agree to
1e-10 in the states (``tests/test_backends.py``); ``env.backend`` says which runs
(:mod:`ccbf_marl.backend`).

## Seeding and starts
Only through ``reset(seed=...)`` (``gymnasium.utils.seeding.np_random``). ``reset(options={"poses": p})``
starts the robots at ``p`` (``(n, 3)``, finite) instead of the random start (which is still drawn, so the
random stream does not depend on it); other option keys are ignored.

## Version history
* v0: initial (dynamics, rewards, spaces, the k-NN graph, and the fault model, which is off by default).
  Revised without a version bump (dynamics, rewards, spaces and fault-free graphs unchanged): margins
  below the arithmetic's floor, non-real actions and overflowing configs are refused;
  ``reset(options={"poses": p})``; ``pose_epoch``; with failures, ``graph="knn_connected"`` reconnects the
  live robots among themselves; ``backend=`` chooses the numpy reference or its compiled
  mirror (the same values within 1e-10); the compiled loops use threads from 512 rows (the same values
  exactly).
"""

from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from ccbf_marl.backend import resolve as resolve_backend
from ccbf_marl.dynamics import Unicycle
from ccbf_marl.errors import fixed
from ccbf_marl.types import Edges, States
from ccbf_marl.validation import as_action_array, immutable, read_only_view
from envs.swarm_comm import observations as obs_mod
from envs.swarm_comm import rewards as rew_mod
from envs.swarm_comm import world_kernels
from envs.swarm_comm.config import ENV_NAME, SwarmCommConfig, check_poses, make_config
from envs.swarm_comm.faults import Faults
from envs.swarm_comm.graph import Neighbours, connect_components, edges_from_slots, k_nearest
from envs.swarm_comm.world import make_barrier, make_dynamics, pose_terms, requirement_met, sample_start

_STEP_ARRAY_ACTIONS = f"{ENV_NAME}: step_array's actions"   # (the name in step_array's errors, made once)
_REBUILD = f"build another env for another value ({ENV_NAME}.parallel_env(**config_fields))"


def _float32_inside(low: np.ndarray, high: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The float32 bounds nearest to ``[low, high]`` that lie inside it (float32(0.1) > 0.1, so rounding
    to nearest would let a sample of the action space itself be clipped)."""
    lo, hi = low.astype(np.float32), high.astype(np.float32)
    lo = np.where(lo.astype(np.float64) < low, np.nextafter(lo, np.float32(np.inf)), lo)
    hi = np.where(hi.astype(np.float64) > high, np.nextafter(hi, np.float32(-np.inf)), hi)
    return lo.astype(np.float32), hi.astype(np.float32)


class SwarmCommEnv(ParallelEnv):
    """The ``swarm_comm_v0`` parallel environment (the module docstring is its card).

    Args:
        config: a ready :class:`SwarmCommConfig`; keywords, if any, override its fields.
        **kwargs: the fields of :class:`SwarmCommConfig`.
    """

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["human", "rgb_array"], "name": ENV_NAME,
                                          "is_parallelizable": True, "render_fps": 20}

    # fixed when the env is built: its compiled step, the observation spaces and a shield take them then
    n_robots, neighbours, dt = (fixed(f, _REBUILD) for f in ("n_robots", "neighbours", "dt"))
    comm_radius, min_success = (fixed(f, _REBUILD) for f in ("comm_radius", "min_success"))
    dynamics, config, backend = (fixed(f, _REBUILD) for f in ("dynamics", "config", "backend"))
    barrier = fixed("barrier", _REBUILD + "; or give the shield its own (CCBFShield(env, barrier=...))")

    def __init__(self, config: SwarmCommConfig | None = None, **kwargs: Any) -> None:
        if config is None:
            config = make_config(**kwargs)
        elif kwargs:
            config = make_config(**{**{f: getattr(config, f) for f in config.__dataclass_fields__},
                                    **kwargs})
        cfg = self._config = config
        self._n_robots, self._neighbours = cfg.n_robots, cfg.neighbours
        self._comm_radius, self._min_success, self._dt = cfg.comm_radius, cfg.min_success, cfg.dt
        self.max_cycles = cfg.max_cycles
        self.render_mode = cfg.render_mode
        # immutable (ccbf_marl.validation.immutable): the compiled step reads its own copy (advance_params)
        self.base_station = immutable(np.array(cfg.base_station, dtype=np.float64))
        self.goal = immutable(np.array(cfg.goal, dtype=np.float64))
        self._dynamics = make_dynamics(cfg)
        self._barrier = make_barrier(cfg)
        self.layout = obs_mod.ObsLayout(cfg.neighbours)
        self.possible_agents = [f"robot_{i}" for i in range(cfg.n_robots)]
        self.agents: list[str] = []
        self._agent_set = frozenset(self.possible_agents)
        low, high = _float32_inside(self._dynamics.control_low, self._dynamics.control_high)
        self.action_spaces = {a: spaces.Box(low, high, dtype=np.float32) for a in self.possible_agents}
        space = obs_mod.observation_space(cfg.neighbours, cfg.obs_clip, failed_flag=cfg.failure_model)
        self.observation_spaces = {a: space for a in self.possible_agents}
        self.faults = Faults(cfg)
        self.state_space = obs_mod.state_space(cfg.n_robots, cfg.obs_clip)
        self._effort_scale = self._dynamics.control_high.copy()
        self._box = cfg.dynamics == "unicycle"
        self._low, self._high = self._dynamics.control_low, self._dynamics.control_high
        self._no_clip = np.zeros(cfg.n_robots, dtype=bool)
        self._backend = resolve_backend(cfg.backend)     # (ccbf_marl.backend)
        # the compiled mirror for the graph, the observations and (for the Unicycle itself) the move
        self._compiled = self._backend.compiled
        self._any_faults, self._can_fail = cfg.faults, cfg.failure_model   # config is frozen: read once
        self._advance_params = world_kernels.advance_params(cfg, self.goal, self.base_station)
        if cfg.dynamics == "single_integrator":
            self._effort_scale[:] = cfg.speed
        self.np_random, self.np_random_seed = None, None
        self.clip_count = 0
        self.num_moves = 0
        self._poses: States | None = None
        self._poses_view: States | None = None
        # counts the times the poses were set from outside the dynamics (reset, the poses setter): a
        # shield that sees it change re-synchronises its consensus (protocol: optional pose_epoch)
        self.pose_epoch = 0
        self._renderer = None
        # the last observations as one (n, D) float32 array in agent order, whose rows are the values of
        # the observation dict (the shield reads it instead of re-stacking the dict; read-only use)
        self.observation_array: np.ndarray | None = None

    def __getstate__(self) -> dict:
        """Pickle without the render window (a matplotlib figure; it is made again on the next render)."""
        state = self.__dict__.copy()
        state["_renderer"], state["_poses_view"] = None, None
        return state

    def __setstate__(self, state: dict) -> None:
        """Unpickle; the goal and the base station immutable, the poses read-only again (numpy unpickles
        arrays writable)."""
        self.__dict__.update(state)
        self.goal, self.base_station = immutable(self.goal), immutable(self.base_station)
        if self._poses is not None:
            self._poses.setflags(write=False)

    # -- spaces ------------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[agent]

    # -- the protocol the shield reads --------------------------------------------------------------
    @property
    def poses(self) -> States:
        """``(n, 3)`` float64 ``[x, y, θ]`` in agent order, a read-only view of a read-only array, so its flag
        cannot be set back either (writing into it would leave the graph, the links, B and a shield's
        consensus stale); assigning it recomputes them all."""
        if self._poses is None:
            raise RuntimeError(f"{ENV_NAME}: no poses before reset(); call reset() first")
        self._poses_view = read_only_view(self._poses, self._poses_view)   # (read twice a step)
        return self._poses_view

    @poses.setter
    def poses(self, value: States) -> None:
        self._poses = check_poses(value, self._n_robots, "poses")
        self.pose_epoch += 1          # a shield re-synchronises its consensus to poses set from outside
        self._update()

    def barrier_value(self) -> float:
        """The true ``B(x) = barrier.value(poses)`` at the current poses."""
        return self._b

    def requirement_met(self) -> bool:
        """Whether the swarm requirement holds at the current poses (``cost == 0``)."""
        return self._met

    @property
    def can_fail(self) -> bool:
        """Whether robots can fail in this configuration (the shield then tracks flows to recover)."""
        return self._config.failure_model

    @property
    def imperfect_channel(self) -> bool:
        """Whether messages can be lost, delayed or noisy (the shield then exchanges via ``deliver``)."""
        return self._config.faults

    @property
    def message_noise(self) -> float:
        """The standard deviation of the noise on every received value (the shield sizes a margin for it)."""
        return self._config.message_noise

    @property
    def failed(self) -> np.ndarray:
        """``(n,)`` bool: the robots that have failed (stopped moving and communicating)."""
        return self.faults.failed.copy()

    def link_status(self) -> np.ndarray:
        """``(E, 2)`` bool for ``communication_edges()``: ``[:, 0]`` robot i hears j this step, ``[:, 1]``
        j hears i (all True without link drops)."""
        if not self._config.faults:
            return np.ones((len(self.communication_edges()), 2), dtype=bool)
        return self.faults.link_ok

    def deliver(self, messages: np.ndarray) -> tuple[np.ndarray, np.ndarray, int]:
        """Send every robot's message ``(n, K)`` over this step's links (call once per step).

        Returns ``(values, ok, age)``: ``values`` ``(E, 2, K)`` what each end of each edge received (sent
        ``age`` steps ago, ``age = message_delay`` once the episode is that old; with ``message_noise``),
        ``ok`` ``(E, 2)`` which directions got through.
        """
        values, age = self.faults.deliver(self.communication_edges(), messages)
        return values, self.link_status(), age

    def communication_edges(self) -> Edges:
        """``(E, 2)`` intp undirected edges ``i < j`` of the current k-NN graph, unique, sorted."""
        if self._edges is None:
            self._edges = self._graph_edges()
        return self._edges

    def _graph_edges(self) -> Edges:
        edges = edges_from_slots(self._nb.slots, self._nb.mask, compiled=self._compiled)
        failed = self.faults.failed
        if not (self._can_fail and failed.any()):
            if self._config.graph == "knn_connected":
                edges = connect_components(self._poses[:, :2], edges, self._config.neighbour_range)
            return edges
        edges = self.faults.live_edges(edges)            # a failed robot does not communicate
        if self._config.graph == "knn_connected":         # reconnect the live robots among themselves
            live = np.flatnonzero(~failed)
            index = np.full(self._n_robots, -1, dtype=np.intp)
            index[live] = np.arange(live.size)
            sub = connect_components(self._poses[live, :2], index[edges], self._config.neighbour_range)
            edges = live[sub]                             # (live is sorted: i < j and the order are kept)
        return edges

    @property
    def neighbour_slots(self) -> np.ndarray:
        """``(n, k)`` intp: each robot's observation neighbours, nearest first; padding = own index."""
        return self._nb.slots

    @property
    def neighbour_mask(self) -> np.ndarray:
        """``(n, k)`` bool: which neighbour slots hold a real neighbour."""
        return self._nb.mask

    # -- internals ---------------------------------------------------------------------------------
    def _update(self, terms: tuple | None = None) -> None:
        """Recompute everything that depends on the poses (once per reset/step); ``terms`` (in the order
        of :func:`~envs.swarm_comm.world.pose_terms`) when the compiled step already computed them."""
        p, cfg = self._poses, self._config
        p.setflags(write=False)   # (nothing writes poses in place; then the view `poses` cannot be flipped)
        t = pose_terms(p, self.goal, self.base_station, cfg) if terms is None else terms
        self._cos_sin, self._d_goal, self._in_range, self._link, self._sq_base = t
        self._nb: Neighbours = k_nearest(p[:, :2], cfg.neighbours, cfg.neighbour_range,
                                         compiled=self._compiled)
        self._edges = None
        if self._any_faults:
            # links of failed robots leave the graph; the rest may drop this step
            self._edges = self._graph_edges()
            self.faults.sample_links(len(self._edges), self.np_random)
        if not (self._can_fail and self.faults.failed.any()):
            self._b = self._barrier.value_from_sq(self._sq_base)   # = barrier.value(p), from terms at hand
            self._met = requirement_met(self._in_range, self._link, cfg)
        else:  # the requirement counts the live robots only
            live = ~self.faults.failed
            self._b = self._barrier.value(p[live]) if live.any() else -np.inf
            self._met = requirement_met(self._in_range[live], self._link[live], cfg)
        self._cost = 0.0 if self._met else 1.0

    def _observation_array(self) -> np.ndarray:
        o = obs_mod.observe_all(self._poses, self._cos_sin, self.goal, self.base_station, self._link,
                                self._nb, self._config.obs_clip, compiled=self._compiled)
        if self._can_fail:
            o = np.concatenate([o, self.faults.failed[:, None].astype(np.float32)], axis=1)
        self.observation_array = o
        return o

    def _observations(self) -> dict[str, np.ndarray]:
        return dict(zip(self.agents, self._observation_array(), strict=True))

    def _infos(self, clipped: list[bool]) -> dict[str, dict[str, Any]]:
        cost, goal = self._cost, self._config.goal_radius
        failed = self.faults.failed.tolist()
        # (at_goal compared per agent as the dicts are built: cheaper than a numpy comparison at these sizes)
        return {a: {"cost": cost, "failed": f, "in_range": r, "link_probability": lp,
                    "at_goal": d <= goal, "action_clipped": c}
                for a, f, r, lp, d, c in zip(self.agents, failed, self._in_range.tolist(),
                                             self._link.tolist(), self._d_goal.tolist(), clipped,
                                             strict=True)}

    def _parse_actions(self, actions: dict[str, Any]) -> np.ndarray:
        if actions.keys() != self._live:
            unknown = sorted(str(k) for k in actions if k not in self._live)
            if unknown:
                raise ValueError(f"{ENV_NAME}: actions for unknown or finished agent(s) {unknown}; "
                                 f"live agents are robot_0 … robot_{self._n_robots - 1}")
            missing = [a for a in self.agents if a not in actions]
            raise ValueError(f"{ENV_NAME}: no action for live agent(s) {missing}; every live agent must act")
        try:  # fast path: one conversion of all rows (float32 → float64 is exact), real numbers only
            u = as_action_array([actions[a] for a in self.agents], f"{ENV_NAME}: actions",
                                (self._n_robots, 2))
        except ValueError as err:
            for a in self.agents:  # name the first robot whose action is bad
                as_action_array(actions[a], f"{ENV_NAME}: action of {a}", (2,))
            raise ValueError(f"{ENV_NAME}: actions must be real numeric arrays of shape (2,): {err}"
                             ) from None
        self._require_finite(u)
        return u

    def _clip(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``dynamics.clip``; for the unicycle's box an in-bounds batch skips it (same result, faster)."""
        if self._box and (u >= self._low).all() and (u <= self._high).all():
            return u, self._no_clip
        return self._dynamics.clip(u)

    # -- PettingZoo API ----------------------------------------------------------------------------
    def reset(self, seed: int | None = None, options: dict | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        """Start an episode; ``seed`` reseeds the env's generator. ``options={"poses": (n, 3) array}``
        starts the robots there instead of at random (the start is still drawn, so the random stream
        is the same either way); other keys are ignored (PettingZoo's API test passes its own)."""
        start = None if not options or options.get("poses") is None else check_poses(
            options["poses"], self._n_robots, 'reset(options={"poses": ...})')
        if seed is not None or self.np_random is None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        self.agents = self.possible_agents[:]
        self._live = set(self.agents)
        self.num_moves = 0
        self.clip_count = 0
        self.pose_epoch += 1
        self._poses = sample_start(self.np_random, self._config)
        if start is not None:
            self._poses = start
        self.faults.reset(self.np_random)
        self._update()
        self._reached = self._d_goal <= self._config.goal_radius
        return self._observations(), self._infos([False] * self._n_robots)

    def step(self, actions: dict[str, Any]):
        """Advance all robots one period ``dt``; returns the PettingZoo 5-tuple of dicts."""
        self._check_running()
        agents = self.agents
        obs, rewards, terms, truncs, infos = self._step(self._parse_actions(actions))
        return dict(zip(agents, obs, strict=True)), rewards, terms, truncs, infos

    def step_array(self, actions: np.ndarray):
        """:meth:`step` with the actions as one ``(n, 2)`` array (row i = ``possible_agents[i]``) and the
        observations returned as one ``(n, D)`` float32 array (the same rows as :meth:`step`'s dict).

        The rest of the tuple is :meth:`step`'s. For wrappers that hold every action as an array
        already (the shield): it skips the per-agent conversions both ways, which at n = 1000 cost more
        than the physics. Same validation as :meth:`step`: real numbers
        (:func:`ccbf_marl.validation.as_action_array`), finite, shape ``(n, 2)``, else ValueError.
        """
        self._check_running()
        u = as_action_array(actions, _STEP_ARRAY_ACTIONS)
        if u.shape != (self._n_robots, 2):
            raise ValueError(f"{ENV_NAME}: step_array needs actions of shape ({self._n_robots}, 2), got "
                             f"{u.shape}")
        self._require_finite(u)
        return self._step(u)

    def _require_finite(self, u: np.ndarray) -> None:
        if np.count_nonzero(np.isfinite(u)) != u.size:   # (count_nonzero: cheaper than .all() here)
            i = int(np.flatnonzero(~np.isfinite(u).all(axis=1))[0])
            raise ValueError(f"{ENV_NAME}: action of {self.agents[i]} is not finite: {u[i].tolist()}")

    def _check_running(self) -> None:
        if not self.agents:
            raise RuntimeError(f"{ENV_NAME}: step() called before reset() or after the episode ended "
                               "(all agents truncated); call reset() first")

    def _step(self, u: np.ndarray):
        """The step on validated ``(n, 2)`` actions; observations as the ``(n, D)`` array."""
        cfg = self._config
        if self._can_fail:
            self.faults.fail(self.num_moves, self.np_random)
        if self._compiled and type(self._dynamics) is Unicycle:
            # the compiled mirror of dynamics.step + rewards.total (world_kernels), in one pass
            self._poses, terms, r, clipped = world_kernels.advance(self._poses, u, self.faults.failed, cfg,
                                                                  self._advance_params, self._d_goal,
                                                                  self._reached)
            self._update(terms)
        else:
            u, clipped = self._clip(u)
            d_prev = self._d_goal
            if self.faults.failed.any():                 # a failed robot stops moving
                u = np.where(self.faults.failed[:, None], 0.0, u)
            self._poses = self._dynamics.step(self._poses, u, self._dt)
            self._update()
            r, self._reached = rew_mod.total(d_prev, self._d_goal, self._reached, u, self._effort_scale, cfg)
        clipped = clipped.tolist()
        self.clip_count += sum(clipped)
        return (self._observation_array(), *self._finish(r, clipped))

    def _finish(self, r: np.ndarray, clipped: list[bool]):
        """Count the move and build the rest of the PettingZoo tuple: rewards, terminations, truncations,
        infos; ends the episode on its last step."""
        self.num_moves += 1
        done = self.num_moves >= self.max_cycles
        agents = self.agents
        rewards = dict(zip(agents, r.tolist(), strict=True))
        terms = dict.fromkeys(agents, False)
        truncs = dict.fromkeys(agents, done)
        infos = self._infos(clipped)
        if done:
            self.agents = []
            self._live = set()
        return rewards, terms, truncs, infos

    def state(self) -> np.ndarray:
        """The global state (``state_space``), for centralised critics."""
        return obs_mod.global_state(self.poses, self._cos_sin, self.goal, self.base_station,
                                    self._config.obs_clip)

    def render(self) -> np.ndarray | None:
        """A frame: ``(H, W, 3)`` uint8 for ``rgb_array``; draws a window and returns None for ``human``;
        None without a ``render_mode``."""
        if self.render_mode is None or self._poses is None:
            return None
        if self._renderer is None:
            from envs.swarm_comm.render import SwarmRenderer

            self._renderer = SwarmRenderer(self.render_mode, self.base_station, self._comm_radius,
                                           self.goal, self._config.goal_radius,
                                           fps=self.metadata["render_fps"])
        return self._renderer.draw(self._poses, self.communication_edges(), self._in_range,
                                   self.num_moves)

    def close(self) -> None:
        """Close the render figure, if any."""
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None


def parallel_env(**config: Any) -> SwarmCommEnv:
    """The parallel env: ``SwarmCommEnv(**config)``."""
    return SwarmCommEnv(**config)


def env(**config: Any):
    """The AEC env: ``parallel_to_aec(SwarmCommEnv(**config))`` (order-enforcing)."""
    return parallel_to_aec(SwarmCommEnv(**config))


raw_env = SwarmCommEnv
