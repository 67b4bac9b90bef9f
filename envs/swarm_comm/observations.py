"""Local observations and the global state of ``swarm_comm_v0``, for all robots at once.

Per robot, float32, ``7 + 3k`` entries (``k = neighbours``; "robot frame" = rotated by ``−θ``):

====================  ===========================================================================
index                 content
====================  ===========================================================================
0, 1                  ``cos θ``, ``sin θ``
2, 3                  goal centre relative to the robot, robot frame, clipped to ``±obs_clip``
4, 5                  base station relative to the robot, robot frame, clipped to ``±obs_clip``
6                     link: disk 1.0/0.0 (in range or not); probability ``p_i``
7 … 7+2k−1            k nearest neighbours' offsets ``(dx, dy)``, robot frame, nearest first, clipped,
                      zeros in masked slots
7+2k … 7+3k−1         neighbour mask, 1.0 real neighbour / 0.0 padding or out of ``neighbour_range``
====================  ===========================================================================

:class:`ObsLayout` names these slices, so wrappers (the shield appends its own fields) need no magic
numbers. The global state is per robot ``[x, y, cos θ, sin θ]`` (x, y clipped), then the base station
(2) and the goal (2), all clipped to ``±obs_clip``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from gymnasium import spaces

from ccbf_marl.types import FloatArray, States
from envs.swarm_comm import world_kernels
from envs.swarm_comm.graph import Neighbours
from envs.swarm_comm.world import to_robot_frame

HEAD = 7  # entries before the neighbour slots


@dataclass(frozen=True)
class ObsLayout:
    """Where each field of the observation sits, for ``k`` neighbour slots."""

    k: int

    heading = slice(0, 2)
    goal = slice(2, 4)
    base = slice(4, 6)
    link = 6

    @property
    def neighbours(self) -> slice:
        """The ``2k`` neighbour offsets, ``(dx_1, dy_1, dx_2, dy_2, …)``."""
        return slice(HEAD, HEAD + 2 * self.k)

    @property
    def mask(self) -> slice:
        """The ``k`` neighbour-mask entries."""
        return slice(HEAD + 2 * self.k, HEAD + 3 * self.k)

    @property
    def dim(self) -> int:
        return HEAD + 3 * self.k


def observation_space(k: int, obs_clip: float, failed_flag: bool = False) -> spaces.Box:
    """The float32 Box of one robot's observation (finite bounds); ``failed_flag`` appends entry
    ``7 + 3k``, 1.0 once the robot has failed (only with a failure model)."""
    lay = ObsLayout(k)
    dim = lay.dim + int(failed_flag)
    low = np.full(dim, -obs_clip, dtype=np.float32)
    high = np.full(dim, obs_clip, dtype=np.float32)
    low[lay.heading], high[lay.heading] = -1.0, 1.0
    low[lay.link], high[lay.link] = 0.0, 1.0
    low[lay.mask], high[lay.mask] = 0.0, 1.0
    if failed_flag:
        low[-1], high[-1] = 0.0, 1.0
    return spaces.Box(low, high, dtype=np.float32)


def state_space(n: int, obs_clip: float) -> spaces.Box:
    """The float32 Box of the global state, ``4n + 4`` entries."""
    per = np.tile(np.array([obs_clip, obs_clip, 1.0, 1.0], dtype=np.float32), n)
    high = np.concatenate([per, np.full(4, obs_clip, dtype=np.float32)])
    return spaces.Box(-high, high, dtype=np.float32)


def observe_all(poses: States, cos_sin: tuple[FloatArray, FloatArray], goal: FloatArray,
                base: FloatArray, link: FloatArray, nb: Neighbours, obs_clip: float,
                out: np.ndarray | None = None, compiled: bool = False) -> np.ndarray:
    """``(n, 7 + 3k)`` float32 observations of all robots (layout in the module docstring).

    ``compiled=True`` (the env's numba backend) runs the compiled mirror
    :func:`envs.swarm_comm.world_kernels.observe` instead of the array code below.

    Args:
        poses: ``(n, 3)`` robot poses.
        cos_sin: ``cos θ``, ``sin θ`` of the headings, each ``(n,)``.
        goal: ``(2,)`` goal centre.
        base: ``(2,)`` base station.
        link: ``(n,)`` the link entry (index 6).
        nb: the neighbour slots, with their world-frame offsets.
        obs_clip: the clipping bound of positions.
        out: a float32 ``(n, ≥ 7 + 3k)`` buffer to fill (its first ``7 + 3k`` columns; a wrapper may
            append its own fields after them) and return; a fresh one if None.
    """
    n, k = nb.slots.shape
    if out is None:
        out = np.empty((n, HEAD + 3 * k), dtype=np.float32)
    if compiled:
        return world_kernels.observe(poses, cos_sin, goal, base, link, nb, obs_clip, out)
    c, s = cos_sin
    # the world-frame offsets of goal, base and the k neighbours, in the robot's frame, clipped
    rel = np.empty((n, 2 + k, 2))
    rel[:, 0] = goal - poses[:, :2]
    rel[:, 1] = base - poses[:, :2]
    rel[:, 2:] = nb.rel
    fx, fy = to_robot_frame(rel[..., 0], rel[..., 1], c[:, None], s[:, None], obs_clip)
    out[:, 0] = c
    out[:, 1] = s
    out[:, 2:6:2], out[:, 3:6:2] = fx[:, :2], fy[:, :2]
    out[:, 6] = link
    out[:, HEAD:HEAD + 2 * k:2], out[:, HEAD + 1:HEAD + 2 * k:2] = fx[:, 2:], fy[:, 2:]
    out[:, HEAD + 2 * k:HEAD + 3 * k] = nb.mask
    return out


def global_state(poses: States, cos_sin: tuple[FloatArray, FloatArray], goal: FloatArray,
                 base: FloatArray, obs_clip: float) -> np.ndarray:
    """``(4n + 4,)`` float32 global state (module docstring)."""
    per = np.column_stack([np.clip(poses[:, :2], -obs_clip, obs_clip), cos_sin[0], cos_sin[1]])
    tail = np.clip(np.concatenate([base, goal]), -obs_clip, obs_clip)
    return np.concatenate([per.ravel(), tail]).astype(np.float32)
