"""Imperfect communication and robot failures, all drawn from the env's seeded generator.

Off by default (then nothing here draws a random number, so fault-free runs are unchanged).

* **Link drops.** Each step every link of the k-NN graph drops with probability ``link_drop``:
  ``"symmetric"`` — both ends lose it; ``"one_sided"`` — one direction, chosen at random, is lost.
* **Message delay.** A message sent at step t arrives at step ``t + message_delay``.
* **Message noise.** Gaussian noise of standard deviation ``message_noise`` is added to every value
  received (from a generator seeded off the env's at reset, so the physics' random stream is the same
  with or without a shield listening).
* **Robot failures.** ``failures={"robot_3": 50}`` fails robot_3 at env step 50 (before it moves);
  ``failure_rate`` fails each live robot with that probability per step. A failed robot stops moving and
  communicating (its links leave the graph) but stays in the agent list.

The channel (:meth:`Faults.deliver`) is the physics of messages; the shield decides what to do with
what arrives (``ccbf_marl.CCBFShield(exchange=...)``).
"""

from __future__ import annotations

from collections import deque

import numpy as np

from ccbf_marl.types import BoolArray, Edges, FloatArray
from envs.swarm_comm.config import SwarmCommConfig


class Faults:
    """Fault state of one env (module docstring)."""

    def __init__(self, cfg: SwarmCommConfig) -> None:
        self.cfg = cfg
        self.n = cfg.n_robots
        self.failed = np.zeros(self.n, dtype=bool)
        self._buffer: deque = deque(maxlen=cfg.message_delay + 1)
        self._msg_rng: np.random.Generator | None = None
        self.link_ok: BoolArray = np.ones((0, 2), dtype=bool)

    def reset(self, rng: np.random.Generator) -> None:
        self.failed = np.zeros(self.n, dtype=bool)
        self._buffer.clear()
        self._msg_rng = np.random.default_rng(rng.integers(2**63)) if self.cfg.message_noise > 0 else None

    def fail(self, step: int, rng: np.random.Generator) -> BoolArray:
        """Apply the failures due at env ``step``; returns the robots that fail now."""
        new = np.zeros(self.n, dtype=bool)
        for i, at in self.cfg.failures or ():
            if at == step:
                new[i] = True
        if self.cfg.failure_rate > 0.0:
            new |= rng.random(self.n) < self.cfg.failure_rate
        new &= ~self.failed
        self.failed |= new
        return new

    def live_edges(self, edges: Edges) -> Edges:
        """The links whose two ends are alive (a failed robot does not communicate)."""
        if not self.failed.any():
            return edges
        keep = ~(self.failed[edges[:, 0]] | self.failed[edges[:, 1]])
        return edges[keep]

    def sample_links(self, n_edges: int, rng: np.random.Generator) -> BoolArray:
        """``(E, 2)``: ``[:, 0]`` robot i hears j on edge (i, j) this step, ``[:, 1]`` j hears i."""
        ok = np.ones((n_edges, 2), dtype=bool)
        p = self.cfg.link_drop
        if p > 0.0 and n_edges:
            drop = rng.random(n_edges) < p
            if self.cfg.link_drop_mode == "symmetric":
                ok[drop] = False
            else:
                side = rng.random(n_edges) < 0.5
                ok[drop & side, 0] = False
                ok[drop & ~side, 1] = False
        self.link_ok = ok
        return ok

    def deliver(self, edges: Edges, messages: FloatArray) -> tuple[FloatArray, int]:
        """What each end of each edge receives, and how old it is.

        Returns ``values`` ``(E, 2, K)`` — ``[:, 0]`` the value i received from j, ``[:, 1]`` the value j
        received from i (noisy; meaningful only where ``link_ok``) — and ``age``, the steps since those
        messages were sent (``message_delay``, less during an episode's first steps): the timestamp
        every real message carries.
        """
        self._buffer.append(np.array(messages, dtype=np.float64, copy=True))
        old = self._buffer[0]                      # sent message_delay steps ago (or the oldest one kept)
        values = np.stack([old[edges[:, 1]], old[edges[:, 0]]], axis=1)
        if self._msg_rng is not None:
            values = values + self._msg_rng.normal(0.0, self.cfg.message_noise, values.shape)
        return values, len(self._buffer) - 1
