"""The configuration of ``swarm_comm_v0``: one frozen dataclass, validated on construction.

:func:`make_config` is the keyword front door used by the env factories: it refuses unknown keywords
(``TypeError`` naming them), applies a ``preset`` and lets explicit keywords override it. Every field is
described in the env card (``envs/swarm_comm/env.py``).
"""

from __future__ import annotations

import dataclasses
import math
import sys
from dataclasses import dataclass
from typing import Any

import numpy as np

from ccbf_marl.backend import BACKENDS
from ccbf_marl.errors import (
    ConfigError,
    check_choice,
    check_int,
    check_nonnegative,
    check_open_unit,
    check_positive,
    real_number,
)
from ccbf_marl.validation import as_action_array

ENV_NAME = "swarm_comm_v0"
COMM_MODELS = ("disk", "probability")
DYNAMICS = ("unicycle", "single_integrator")
RENDER_MODES = ("human", "rgb_array")
LINK_DROP_MODES = ("symmetric", "one_sided")
GRAPHS = ("knn", "knn_connected")  # = envs.swarm_comm.graph.GRAPHS

PRESETS: dict[str, dict[str, Any]] = {
    # Fig. 4 of the paper: 8 Turtlebot3-like unicycles, 3 nearest neighbours, v ∈ [0, 0.1], ω ∈ [-1, 1],
    # the OR ("disk") constraint.
    "paper_fig4": dict(n_robots=8, neighbours=3, dynamics="unicycle", v_max=0.1, w_max=1.0,
                       comm_model="disk"),
}


INT_MAX = int(np.iinfo(np.int64).max)   # counts, steps and indices live in int64 arrays
FLOAT_MAX = sys.float_info.max
FLOAT32_MAX = float(np.finfo(np.float32).max)


def _check_int(name: str, value: Any, low: int, high: int = INT_MAX,
               why: str = " (the env keeps counts and indices in int64 arrays)") -> int:
    """An integer field: Python or numpy integer (or an integral float), ``low ≤ value ≤ high``."""
    return check_int(name, value, low, high, why)


def _check_point(name: str, value: Any) -> tuple[float, float]:
    """An (x, y) pair of finite real numbers (a tuple, list or array of two; not a string)."""
    xy = None
    if not isinstance(value, str | bytes):
        try:
            items = list(value)
        except TypeError:
            items = []
        if len(items) == 2:
            xy = [real_number(v) for v in items]
    if xy is None or None in xy or not all(math.isfinite(v) for v in xy):
        raise ConfigError(f"{name} must be a finite (x, y) pair, got {value!r}")
    return (xy[0], xy[1])


# the largest |x|, |y| of a pose set from outside: two robots' squared offset then stays finite in float64
# (Δx² + Δy² ≤ 8·POSE_LIMIT² ≈ 8e300), so the k-NN keys, φ and the link model never meet an overflow
POSE_LIMIT = 1e150


def check_poses(value: Any, rows: int, name: str) -> np.ndarray:
    """Poses set from outside the dynamics (``env.poses = …``, ``reset(options={"poses": …})``,
    ``BatchedSwarmComm.set_poses``): a fresh float64 ``(rows, 3)`` copy of real numbers, finite, with
    positions within ``±POSE_LIMIT``; else ``ValueError`` naming what is wrong."""
    p = np.array(as_action_array(value, name), dtype=np.float64)    # real numbers only, a fresh copy
    if p.shape != (rows, 3) or not np.all(np.isfinite(p)):
        bad = "" if p.shape != (rows, 3) else " with non-finite entries"
        raise ValueError(f"{name} must be a finite ({rows}, 3) array of [x, y, θ], got shape {p.shape}{bad}")
    far = np.abs(p[:, :2]).max(initial=0.0)
    if far > POSE_LIMIT:
        raise ValueError(f"{name} holds a position coordinate of {far:.3g} m: positions must be within "
                         f"±{POSE_LIMIT:g} m, where the squared distances between robots stay finite")
    return p


def _check_finite_nonneg(name: str, value: Any) -> float:
    return check_nonnegative(name, value)


def _require_finite(what: str, value: float, fields: dict[str, Any], limit: str | None = None) -> None:
    """Refuse a quantity the env computes from config values (plain float arithmetic, which overflows to
    inf) if it is not finite, naming the fields, their values and the limit."""
    if math.isfinite(value):
        return
    got = ", ".join(f"{k} = {v!r}" for k, v in fields.items())
    raise ConfigError(f"{got}: {what} overflows float64 (largest finite value "
                      f"{FLOAT_MAX:.4g}); {limit or what + f' must be <= {FLOAT_MAX:.4g}'}")


@dataclass(frozen=True)
class SwarmCommConfig:
    """Every argument of ``swarm_comm_v0`` (the env card documents each one).

    Construct it with :func:`make_config` to get keyword checking and presets; constructing it directly
    validates the values but does not apply ``preset`` (the field only records it).
    """

    n_robots: int = 8
    neighbours: int = 3
    neighbour_range: float | None = None
    graph: str = "knn"
    comm_model: str = "disk"
    comm_radius: float = 0.5
    p_max: float = 0.9
    min_success: float = 0.1
    margin: float = 1e-6
    dynamics: str = "unicycle"
    v_max: float = 0.1
    w_max: float = 1.0
    speed: float = 0.1
    dt: float = 0.05
    max_cycles: int = 400
    base_station: tuple[float, float] = (0.0, 0.0)
    goal: tuple[float, float] = (1.2, 0.0)
    goal_radius: float = 0.15
    start_radius: float = 0.3
    progress_coef: float = 10.0
    arrival_bonus: float = 1.0
    effort_coef: float = 0.001
    obs_clip: float = 10.0
    render_mode: str | None = None
    preset: str | None = None
    link_drop: float = 0.0
    link_drop_mode: str = "symmetric"
    message_delay: int = 0
    message_noise: float = 0.0
    failures: Any = None
    failure_rate: float = 0.0
    backend: str | None = None

    def __post_init__(self) -> None:
        def put(name: str, value: Any) -> None:
            object.__setattr__(self, name, value)

        put("n_robots", _check_int("n_robots", self.n_robots, 1))
        put("neighbours", _check_int("neighbours", self.neighbours, 1))
        put("max_cycles", _check_int("max_cycles", self.max_cycles, 1))
        if self.neighbour_range is not None:
            put("neighbour_range", check_positive("neighbour_range", self.neighbour_range))
        check_choice("comm_model", self.comm_model, COMM_MODELS)
        check_choice("graph", self.graph, GRAPHS)
        check_choice("dynamics", self.dynamics, DYNAMICS)
        if self.render_mode is not None:
            check_choice("render_mode", self.render_mode, RENDER_MODES)
        if self.preset is not None:
            check_choice("preset", self.preset, tuple(PRESETS))
        for name in ("comm_radius", "v_max", "w_max", "speed", "dt", "goal_radius", "start_radius",
                     "obs_clip"):
            put(name, check_positive(name, getattr(self, name)))
        put("p_max", check_open_unit("p_max", self.p_max))
        put("min_success", check_open_unit("min_success", self.min_success))
        for name in ("margin", "progress_coef", "arrival_bonus", "effort_coef"):
            put(name, _check_finite_nonneg(name, getattr(self, name)))
        if self.margin >= 1e-2:
            raise ConfigError(f"margin must lie in [0, 0.01), got {self.margin!r}")
        self._check_faults(put)
        if self.backend is not None:
            check_choice("backend", self.backend, BACKENDS)
        put("base_station", _check_point("base_station", self.base_station))
        put("goal", _check_point("goal", self.goal))
        self._check_scales()
        self._check_start_is_safe()

    def _check_faults(self, put) -> None:
        """The fault model (all off by default; envs/swarm_comm/faults.py)."""
        for name in ("link_drop", "failure_rate"):
            v = getattr(self, name)
            p = real_number(v)
            if p is None or not 0.0 <= p < 1.0:
                raise ConfigError(f"{name} must be a probability in [0, 1), got {v!r}")
            put(name, p)
        check_choice("link_drop_mode", self.link_drop_mode, LINK_DROP_MODES)
        # the channel buffers message_delay + 1 steps in a deque, whose length is a C ssize_t
        put("message_delay", _check_int("message_delay", self.message_delay, 0, sys.maxsize - 1,
                                        " (the channel buffers message_delay + 1 steps)"))
        put("message_noise", _check_finite_nonneg("message_noise", self.message_noise))
        if self.failures is not None:
            if not isinstance(self.failures, dict | tuple):
                raise ConfigError(f"failures must be a dict {{'robot_i': step}}, got {self.failures!r}")
            items = self.failures.items() if isinstance(self.failures, dict) else self.failures
            parsed = []
            for agent, step in items:
                try:
                    i = int(str(agent).removeprefix("robot_"))
                except ValueError:
                    i = -1
                if not (str(agent).startswith("robot_") and 0 <= i < self.n_robots):
                    raise ConfigError(f"failures: unknown agent {agent!r}; agents are robot_0 … "
                                      f"robot_{self.n_robots - 1}")
                parsed.append((i, _check_int(f"failures[{agent!r}]", step, 0)))
            put("failures", tuple(sorted(parsed)))

    @property
    def failure_model(self) -> bool:
        """Whether robots can fail (then observations carry a ``failed`` flag)."""
        return bool(self.failures) or self.failure_rate > 0.0

    @property
    def faults(self) -> bool:
        """Whether any fault (link drops, delay, noise, failures) is configured."""
        return self.failure_model or self.link_drop > 0.0 or self.message_delay > 0 or self.message_noise > 0

    def _check_scales(self) -> None:
        """Refuse values whose arithmetic in the env overflows (or, for comm_radius², underflows to 0).

        No cap per field: each quantity below is computed as the env computes it, with plain float
        arithmetic (``r * r`` gives inf where ``r ** 2`` would raise ``OverflowError``), and tested with
        ``math.isfinite``. Integer sizes are checked the same way against int64 (array lengths).
        """
        n, k = self.n_robots, self.neighbours
        for what, size, fields in (
                ("the state's length 4·n_robots + 4", 4 * n + 4, {"n_robots": n}),
                ("the observation's length 8 + 3·neighbours", 8 + 3 * k, {"neighbours": k})):
            if size > INT_MAX:
                got = ", ".join(f"{f} = {v!r}" for f, v in fields.items())
                raise ConfigError(f"{got}: {what} = {size} exceeds int64 (the largest array length, "
                                  f"{INT_MAX})")
        r, s, cfg_fields = self.comm_radius, self.start_radius, {"comm_radius": self.comm_radius}
        r2 = r * r
        _require_finite("comm_radius² (the link test and the barrier square the radius)", r2, cfg_fields,
                        f"comm_radius must be <= {math.sqrt(FLOAT_MAX):.4g}")
        if not r2 >= sys.float_info.min:  # a subnormal r² has lost digits, r² = 0 divides by zero
            raise ConfigError(f"comm_radius = {r!r}: comm_radius² underflows float64 (below its smallest "
                              f"normal value {sys.float_info.min:.4g}; the link test compares squared "
                              "distances with it, the probability model divides by it); comm_radius must be "
                              f">= {math.sqrt(sys.float_info.min):.4g}")
        if self.comm_model == "disk":  # B = Σ_i max(r² − d_i², 0) − margin reaches n·r²
            _require_finite("n_robots·comm_radius² (the disk barrier's largest value)", float(n) * r2,
                            {"n_robots": n, **cfg_fields})
            # the barrier's rounding floor of the margin (OrBarrier.min_margin) squares r + ‖o‖∞
            size = r + max(abs(self.base_station[0]), abs(self.base_station[1]))
            _require_finite("(comm_radius + max|base_station|)² (the disk barrier's rounding floor of the "
                            "margin)", size * size, {"base_station": self.base_station, **cfg_fields})
        if self.neighbour_range is not None:  # the k-NN cut compares squared distances
            nr = self.neighbour_range
            _require_finite("neighbour_range² (the k-NN cut squares it)", nr * nr, {"neighbour_range": nr},
                            f"neighbour_range must be <= {math.sqrt(FLOAT_MAX):.4g}")
        # float32: the observations, the state and their spaces are clipped to ±obs_clip; the action space's
        # bounds are the dynamics' control bounds
        controls = ("v_max", "w_max") if self.dynamics == "unicycle" else ("speed",)
        for name, what in (("obs_clip", "the observations and their space"),
                           *((c, "the action space's bounds") for c in controls)):
            value = getattr(self, name)
            with np.errstate(over="ignore"):
                finite32 = math.isfinite(float(np.float32(value)))
            if not finite32:
                raise ConfigError(f"{name} = {value!r}: {what} are float32, whose largest finite value is "
                                  f"{FLOAT32_MAX:.8g}; {name} must be <= that")
        # one step: the unicycle turns by w·dt (and half of it) and moves up to v·dt; the single
        # integrator moves up to speed·dt
        if self.dynamics == "unicycle":
            _require_finite("w_max·dt (the heading change of one step)", self.w_max * self.dt,
                            {"w_max": self.w_max, "dt": self.dt})
            speed, speed_fields = self.v_max, {"v_max": self.v_max}
        else:
            speed, speed_fields = self.speed, {"speed": self.speed}
        step = speed * self.dt
        _require_finite("the distance of one step at full speed", step, {**speed_fields, "dt": self.dt})
        # how far from the base station a robot can get in an episode, and what the env derives from it
        reach = s + self.max_cycles * step
        reach_fields = {"start_radius": s, **speed_fields, "dt": self.dt, "max_cycles": self.max_cycles}
        _require_finite("start_radius + max_cycles·(one step), the farthest a robot gets from the base "
                        "station", reach, reach_fields)
        _require_finite("the squared distance to the base station of a robot that far", reach * reach,
                        reach_fields)
        if self.comm_model == "probability":  # p = p_max·exp(−d²/r²)
            _require_finite("that squared distance over comm_radius² (the link probability's exponent)",
                            reach * reach / r2, {**reach_fields, **cfg_fields})
        # (a robot's coordinates, base_station ± reach, and its offsets to the others, up to 2·reach, are then
        # finite too: reach < 1.4e154 is far below half an ulp of any coordinate near the float64 limit)
        (bx, by), (gx, gy) = self.base_station, self.goal
        points = {"base_station": self.base_station, "goal": self.goal}
        _require_finite("the distance |goal − base_station|", math.hypot(gx - bx, gy - by), points)
        far = math.hypot(gx - bx, gy - by) + reach  # bound on a robot's distance to the goal (finite)
        _require_finite("the renderer's view (goal ± goal_radius)", max(abs(gx), abs(gy)) + self.goal_radius,
                        {"goal": self.goal, "goal_radius": self.goal_radius})
        # |reward| ≤ progress_coef·(a change of the distance to the goal, ≤ far) + arrival_bonus + effort
        # (effort_coef·Σ_c (u_c/s_c)² ≤ 2·effort_coef for the clipped action)
        _require_finite(f"the largest reward, progress_coef·{far:.4g} + arrival_bonus + 2·effort_coef "
                        f"({far:.4g} = a robot's largest distance to the goal)",
                        self.progress_coef * far + self.arrival_bonus + 2.0 * self.effort_coef,
                        {"progress_coef": self.progress_coef, "arrival_bonus": self.arrival_bonus,
                         "effort_coef": self.effort_coef})

    def _check_start_is_safe(self) -> None:
        """Every start position (a disc of ``start_radius`` about the base) must satisfy the requirement."""
        if self.start_radius >= self.comm_radius:
            raise ConfigError(
                f"start_radius must be < comm_radius = {self.comm_radius} so that every robot starts in "
                f"range of the base station, got {self.start_radius!r}")
        if self.comm_model == "disk":
            worst = self.n_robots * (self.comm_radius * self.comm_radius
                                     - self.start_radius * self.start_radius) - self.margin
        else:
            p_edge = self.p_max * math.exp(-((self.start_radius / self.comm_radius) ** 2))
            worst = 1.0 - (1.0 - p_edge) ** self.n_robots - self.min_success - self.margin
        if not worst > 0.0:
            raise ConfigError(
                f"start_radius = {self.start_radius} lets the swarm start outside the safe set "
                f"(worst-case B = {worst:.3g} < 0 for comm_model={self.comm_model!r}); lower start_radius "
                "or min_success, or raise comm_radius or p_max.")


FIELDS: tuple[str, ...] = tuple(f.name for f in dataclasses.fields(SwarmCommConfig))


def make_config(**kwargs: Any) -> SwarmCommConfig:
    """Build a :class:`SwarmCommConfig` from keywords; ``preset`` first, explicit keywords override it.

    Raises:
        TypeError: a keyword that is not a field of :class:`SwarmCommConfig` (all of them are named).
        ConfigError: (a ``ValueError``) a value out of its range, naming the field, range and value.
    """
    unknown = sorted(k for k in kwargs if k not in FIELDS)
    if unknown:
        raise TypeError(f"{ENV_NAME}: unknown config keyword(s) {unknown}; valid: {list(FIELDS)}")
    preset = kwargs.get("preset")
    values: dict[str, Any] = {}
    if preset is not None:
        check_choice("preset", preset, tuple(PRESETS))
        values.update(PRESETS[preset])
    values.update(kwargs)
    return SwarmCommConfig(**values)
