"""Violation logging: structured per-step records and the episode summary.

Records are kept as column arrays per step (vectorised over robots) and turned into dicts only when
written, so logging a 1000-robot swarm costs no per-robot Python. By default a robot's row is kept on
a step where something happened: the swarm barrier is violated, the filter intervened, or its status
is not ``ok``; ``log_all=True`` keeps every row.
"""

from __future__ import annotations

import csv
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ccbf_marl.errors import ConfigError, check_int
from ccbf_marl.solvers import FALLBACK_STATUSES, INVALID_NOMINAL, STATUS_NAMES

FIELDS = ("episode", "step", "robot", "barrier_true", "barrier_estimate", "status", "intervened", "delta_u",
          "violation")


@dataclass
class EpisodeStats:
    """Running totals for one episode (robot-steps unless named otherwise)."""

    steps: int = 0
    robot_steps: int = 0
    violation_steps: int = 0
    min_barrier: float = float("inf")
    min_estimate: float = float("inf")
    interventions: int = 0
    delta_u_sum: float = 0.0
    fallbacks: int = 0
    invalid_nominals: int = 0
    clipped: int = 0
    links_lost: int = 0
    failures: int = 0
    recovery_steps: int | None = None
    resyncs: int = 0
    holds: int = 0

    def add(self, barrier_true: float, violated: bool, estimate: list[float], status: list[int],
            intervened: list[bool], delta: list[float], clipped: list[bool]) -> None:
        """One step's decisions, one entry per robot, as the Python lists the shield builds for its infos
        anyway (on lists of ten robots the builtins ``min``/``sum``/``any`` cost less than numpy's
        reductions, and the step already converts the lists)."""
        self.steps += 1
        self.robot_steps += len(status)
        self.violation_steps += int(violated)
        self.min_barrier = min(self.min_barrier, barrier_true)
        if estimate:                            # (every robot may have failed)
            self.min_estimate = min(self.min_estimate, min(estimate))
        self.interventions += sum(intervened)
        self.delta_u_sum += sum(delta)
        if any(status):                         # (the usual step is all ``ok``: no counts to take)
            self.fallbacks += sum(status.count(s) for s in FALLBACK_STATUSES)
            self.invalid_nominals += status.count(INVALID_NOMINAL)
        self.clipped += sum(clipped)

    def summary(self) -> dict:
        """The episode summary that the last step's info carries (plain floats and ints)."""
        rs = max(self.robot_steps, 1)
        return {
            "steps": self.steps,
            "violation_steps": self.violation_steps,
            "violation_rate": self.violation_steps / max(self.steps, 1),
            "min_barrier": self.min_barrier,
            "min_estimate": self.min_estimate,
            "intervention_rate": self.interventions / rs,
            "mean_delta_u": self.delta_u_sum / rs,
            "fallbacks": self.fallbacks,
            "invalid_nominals": self.invalid_nominals,
            "clipped": self.clipped,
            "links_lost": self.links_lost,
            "failures": self.failures,
            "recovery_steps": self.recovery_steps,
            "resyncs": self.resyncs,
            "holds": self.holds,
        }


_COLUMNS = (("episode", np.int32), ("step", np.int64), ("robot", np.int32), ("barrier_true", np.float64),
            ("barrier_estimate", np.float64), ("status", np.int8), ("intervened", np.bool_),
            ("delta_u", np.float64), ("violation", np.bool_))


@dataclass
class ViolationLog:
    """Per-step records ``(episode, step, robot, B, estimate, status, intervened, ‖Δu‖, violation)``.

    Rows live in typed column arrays that grow by doubling (~40 bytes a row), not in Python objects.

    Args:
        log_all: keep every robot's row on every step, not only the notable ones.
        max_rows: stop recording after this many rows (``None``: unbounded), so a long run's memory
            stays flat; ``dropped`` counts what was not kept.
    """

    log_all: bool = False
    max_rows: int | None = 1_000_000
    rows: int = 0
    dropped: int = 0
    episodes: list = field(default_factory=list)
    """the summary of every episode that ended (``{"episode": k, **EpisodeStats.summary()}``)"""
    _cols: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not isinstance(self.log_all, bool | np.bool_):
            raise ConfigError(f"log_all must be True or False, got {self.log_all!r}")
        if self.max_rows is not None:
            self.max_rows = check_int("max_rows (or None: unbounded)", self.max_rows, 0)

    def _reserve(self, extra: int) -> None:
        need = self.rows + extra
        cap = len(self._cols["step"]) if self._cols else 0
        if need <= cap:
            return
        new_cap = max(need, 2 * cap, 1024)
        if self.max_rows is not None:
            new_cap = min(new_cap, self.max_rows)
        for name, dtype in _COLUMNS:
            col = np.empty(new_cap, dtype=dtype)
            if cap:
                col[: self.rows] = self._cols[name][: self.rows]
            self._cols[name] = col

    def record(self, episode: int, step: int, barrier_true: float, estimate: np.ndarray, status: np.ndarray,
               intervened: np.ndarray, delta: np.ndarray, violated: bool,
               notable: bool | None = None) -> None:
        """One step's rows (the class docstring says which are kept). ``notable``: whether some robot
        intervened or has a status other than ``ok``, if the caller knows it already (the shield does)."""
        if notable is None:
            notable = bool(np.count_nonzero(intervened) or np.count_nonzero(status))
        if not (self.log_all or violated or notable):
            return                          # nothing happened on this step (the usual case: one cheap test)
        keep = np.ones(status.size, bool) if (self.log_all or violated) else (intervened | (status != 0))
        idx = keep.nonzero()[0]
        if not idx.size:
            return
        if self.max_rows is not None and self.rows + idx.size > self.max_rows:
            room = max(self.max_rows - self.rows, 0)
            self.dropped += idx.size - room
            idx = idx[:room]
            if not idx.size:
                return
        self._reserve(idx.size)
        sl = slice(self.rows, self.rows + idx.size)
        c = self._cols
        c["episode"][sl], c["step"][sl], c["robot"][sl] = episode, step, idx
        c["barrier_true"][sl], c["barrier_estimate"][sl] = barrier_true, estimate[idx]
        c["status"][sl], c["intervened"][sl], c["delta_u"][sl] = status[idx], intervened[idx], delta[idx]
        c["violation"][sl] = violated
        self.rows += idx.size

    def records(self) -> list[dict]:
        """All kept rows as dicts with the keys :data:`FIELDS`."""
        if not self.rows:
            return []
        cols = {name: self._cols[name][: self.rows].tolist() for name, _ in _COLUMNS}
        cols["status"] = [STATUS_NAMES[s] for s in cols["status"]]
        return [dict(zip(FIELDS, row, strict=True)) for row in zip(*(cols[f] for f in FIELDS), strict=True)]

    def write(self, path: str | Path) -> Path:
        """Write the records as CSV (``.csv``) or JSON lines (``.jsonl``), chosen by the suffix."""
        path = Path(path)
        if path.suffix not in (".csv", ".jsonl"):
            raise ValueError(f"log path must end in .csv or .jsonl, got {str(path)!r}")
        rows = self.records()
        with path.open("w", newline="") as fh:
            if path.suffix == ".csv":
                writer = csv.DictWriter(fh, fieldnames=FIELDS)
                writer.writeheader()
                writer.writerows(rows)
            else:
                for row in rows:
                    fh.write(json.dumps(row) + "\n")
        return path

    def clear(self) -> None:
        self._cols.clear()
        self.episodes.clear()
        self.rows = self.dropped = 0
