"""Per-robot success-probability models ``p(x_i)`` used by the probability and task barriers.

A model is any object with ``__call__(x) -> (n,)`` probabilities in ``[0, 1)`` and
``gradient(x) -> (n, d)``; :class:`GaussianLink` is the env's base-station link of §V-B.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from ccbf_marl.errors import check_open_unit, check_positive
from ccbf_marl.types import FloatArray, States


class ProbabilityModel(Protocol):
    """A vectorised success probability ``p(x_i)`` with its gradient."""

    def __call__(self, x: States) -> FloatArray: ...

    def gradient(self, x: States) -> FloatArray: ...


@dataclass(frozen=True)
class GaussianLink:
    """``p(x_i) = p_max·exp(−‖p_i − o‖² / radius²)``: link success to a base station at ``o``.

    Args:
        center: base-station position ``o`` (2,).
        radius: length scale in metres (p falls to ``p_max/e`` at this distance).
        p_max: success probability at the base station, in (0, 1).
    """

    center: tuple[float, float]
    radius: float
    p_max: float = 0.9

    def __post_init__(self) -> None:
        c = np.asarray(self.center, dtype=float)
        if c.shape != (2,) or not np.all(np.isfinite(c)):
            raise ValueError(f"center must be a finite (x, y) pair, got {self.center!r}")
        object.__setattr__(self, "center", (float(c[0]), float(c[1])))
        check_positive("radius", self.radius)
        check_open_unit("p_max", self.p_max)

    def sq_distance(self, x: States) -> FloatArray:
        return np.sum((x[..., :2] - np.asarray(self.center)) ** 2, axis=-1)

    def __call__(self, x: States) -> FloatArray:
        return self.p_max * np.exp(-self.sq_distance(x) / self.radius**2)

    def gradient(self, x: States) -> FloatArray:
        g = np.zeros(x.shape)
        g[..., :2] = (-2.0 / self.radius**2) * self(x)[..., None] * (x[..., :2] - np.asarray(self.center))
        return g
