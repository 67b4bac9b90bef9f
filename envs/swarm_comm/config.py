"""The configuration of ``swarm_comm_v0``: one frozen dataclass, validated on construction.

:func:`make_config` is the keyword front door used by the env factories: it refuses unknown keywords
(``TypeError`` naming them), applies a ``preset`` and lets explicit keywords override it. Every field is
described in the env card (``envs/swarm_comm/env.py``).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

from ccbf_marl.errors import ConfigError, check_choice, check_open_unit, check_positive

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


def _check_int(name: str, value: Any, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int | float) or int(value) != value:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")
    if value < low:
        raise ConfigError(f"{name} must be an integer >= {low}, got {value!r}")
    return int(value)


def _check_point(name: str, value: Any) -> tuple[float, float]:
    try:
        x, y = (float(v) for v in value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a finite (x, y) pair, got {value!r}") from None
    if not (math.isfinite(x) and math.isfinite(y)):
        raise ConfigError(f"{name} must be a finite (x, y) pair, got {value!r}")
    return (x, y)


def _check_finite_nonneg(name: str, value: Any) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}") from None
    if not (0.0 <= v < math.inf):
        raise ConfigError(f"{name} must be a finite number >= 0, got {value!r}")
    return v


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
        put("base_station", _check_point("base_station", self.base_station))
        put("goal", _check_point("goal", self.goal))
        self._check_start_is_safe()

    def _check_faults(self, put) -> None:
        """The fault model (all off by default; envs/swarm_comm/faults.py)."""
        for name in ("link_drop", "failure_rate"):
            v = getattr(self, name)
            try:
                ok = 0.0 <= float(v) < 1.0
            except (TypeError, ValueError):
                ok = False
            if not ok:
                raise ConfigError(f"{name} must be a probability in [0, 1), got {v!r}")
            put(name, float(v))
        check_choice("link_drop_mode", self.link_drop_mode, LINK_DROP_MODES)
        put("message_delay", _check_int("message_delay", self.message_delay, 0))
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

    def _check_start_is_safe(self) -> None:
        """Every start position (a disc of ``start_radius`` about the base) must satisfy the requirement."""
        if self.start_radius >= self.comm_radius:
            raise ConfigError(
                f"start_radius must be < comm_radius = {self.comm_radius} so that every robot starts in "
                f"range of the base station, got {self.start_radius!r}")
        if self.comm_model == "disk":
            worst = self.n_robots * (self.comm_radius**2 - self.start_radius**2) - self.margin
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
