"""Plain-Python helpers for the wrappers of the compiled modules (``ccbf_marl.kernels`` and the others that
numba compiles), kept out of them: they are not compiled code and not part of the mirrored method."""

from __future__ import annotations

import numpy as np


def writable(x) -> np.ndarray:
    """``x`` as a C-ordered float64 array that a compiled function takes as it is. An env's poses come as a
    read-only view, a type of its own to numba (it would compile again): those are copied, which costs a
    tenth of ``np.require`` at the sizes of one swarm."""
    return np.ascontiguousarray(x if x.flags.writeable else x.copy(), dtype=np.float64)
