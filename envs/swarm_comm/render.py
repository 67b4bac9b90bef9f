"""Rendering of ``swarm_comm_v0`` in the look of the paper's Figs. 2 and 4.

The base station is a red cross with its ``comm_radius`` circle in red, the destination a black circle
of ``goal_radius`` with a black square at its centre, robots small circles with a heading tick, filled
red when in range of the base station (hollow otherwise), and green lines for the communication links.

``rgb_array`` draws on a :class:`matplotlib.figure.Figure` with its own Agg canvas, so it never touches
pyplot or the global backend and runs headless; ``human`` opens a pyplot window and shows each frame with
``plt.pause``. One figure is reused across frames.
"""

from __future__ import annotations

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle

from ccbf_marl.types import BoolArray, Edges, FloatArray, States


class SwarmRenderer:
    """Draws frames of the swarm; one figure per renderer, closed by :meth:`close`.

    Args:
        mode: ``"rgb_array"`` or ``"human"``.
        base_station: ``(2,)`` base-station position.
        comm_radius: radius of the red circle.
        goal: ``(2,)`` destination centre.
        goal_radius: radius of the destination.
        size_px: edge length of the square frame in pixels.
        fps: frames per second of ``human`` mode.
    """

    def __init__(self, mode: str, base_station: FloatArray, comm_radius: float, goal: FloatArray,
                 goal_radius: float, size_px: int = 480, fps: int = 20) -> None:
        self.mode = mode
        self.base_station, self.comm_radius = np.asarray(base_station), float(comm_radius)
        self.goal, self.goal_radius = np.asarray(goal), float(goal_radius)
        self.fps = fps
        dpi = 80
        if mode == "human":
            import matplotlib.pyplot as plt

            self._plt = plt
            self.fig = plt.figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
        else:
            self._plt = None
            self.fig = Figure(figsize=(size_px / dpi, size_px / dpi), dpi=dpi)
            FigureCanvasAgg(self.fig)
        self.ax = self.fig.add_axes((0.06, 0.06, 0.9, 0.9))

    def _limits(self, poses: States) -> tuple[float, float, float, float]:
        pts = np.vstack([poses[:, :2], self.base_station + self.comm_radius, self.base_station
                         - self.comm_radius, self.goal + self.goal_radius, self.goal - self.goal_radius])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        centre, half = 0.5 * (lo + hi), 0.5 * float(np.max(hi - lo)) * 1.1 + 0.05
        return centre[0] - half, centre[0] + half, centre[1] - half, centre[1] + half

    def draw(self, poses: States, edges: Edges, in_range: BoolArray, step: int) -> np.ndarray | None:
        """Draw one frame; returns ``(H, W, 3)`` uint8 in ``rgb_array`` mode, ``None`` in ``human``."""
        ax = self.ax
        ax.clear()
        x0, x1, y0, y1 = self._limits(poses)
        ax.set_xlim(x0, x1)
        ax.set_ylim(y0, y1)
        ax.set_aspect("equal")
        ax.set_title(f"swarm_comm_v0  step {step}", fontsize=9)
        ax.add_patch(Circle(tuple(self.base_station), self.comm_radius, fill=False, color="red", lw=1.5))
        ax.plot(*self.base_station, marker="x", color="red", ms=8, mew=2)
        ax.add_patch(Circle(tuple(self.goal), self.goal_radius, fill=False, color="black", lw=1.5))
        ax.plot(*self.goal, marker="s", color="black", ms=6)
        p = poses[:, :2]
        if len(edges):
            ax.add_collection(LineCollection(p[edges], colors="green", linewidths=1.0, zorder=2))
        span = x1 - x0
        tick = 0.04 * span
        heads = p + tick * np.column_stack([np.cos(poses[:, 2]), np.sin(poses[:, 2])])
        ax.add_collection(LineCollection(np.stack([p, heads], axis=1), colors="black", linewidths=1.2,
                                         zorder=4))
        ms = max(2.0, min(7.0, 200.0 / np.sqrt(len(p) + 1)))
        ax.plot(p[~in_range, 0], p[~in_range, 1], "o", mfc="white", mec="black", ms=ms, zorder=3)
        ax.plot(p[in_range, 0], p[in_range, 1], "o", mfc="red", mec="black", ms=ms, zorder=3)
        if self.mode == "human":
            self.fig.canvas.draw_idle()
            self._plt.pause(1.0 / self.fps)
            return None
        self.fig.canvas.draw()
        return np.asarray(self.fig.canvas.buffer_rgba())[..., :3].copy()

    def close(self) -> None:
        """Close the figure (and its window in ``human`` mode)."""
        if self._plt is not None:
            self._plt.close(self.fig)
        self.fig = None
