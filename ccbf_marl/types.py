"""Array aliases with their shapes and units.

The core works on float64 arrays for all robots at once (``n`` robots, state dimension ``d``,
control dimension ``c``, ``M`` barrier terms of width ``l``); only the PettingZoo layer builds
per-agent dicts. The aliases are documentation: numpy does not check shapes statically.
"""

from __future__ import annotations

from typing import TypeAlias

import numpy as np
import numpy.typing as npt

FloatArray: TypeAlias = npt.NDArray[np.float64]
IntArray: TypeAlias = npt.NDArray[np.intp]
BoolArray: TypeAlias = npt.NDArray[np.bool_]

States: TypeAlias = FloatArray
"""``(n, d)`` robot states; for both built-in models ``[x, y, θ]`` in metres and radians."""

Positions: TypeAlias = FloatArray
"""``(n, 2)`` robot positions in metres."""

Controls: TypeAlias = FloatArray
"""``(n, c)`` controls; unicycle ``[v (m/s), ω (rad/s)]``, single integrator ``[vx, vy]`` (m/s)."""

Locals: TypeAlias = FloatArray
"""``(n, M, l)`` the local terms ``φ_im(x_i)`` of eq. (9), or consensus states ``y_im`` (eq. 15)."""

Edges: TypeAlias = IntArray
"""``(E, 2)`` undirected communication edges ``(i, j)`` with ``i < j``, each listed once."""
