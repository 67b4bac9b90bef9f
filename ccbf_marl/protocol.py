"""What an environment must offer to be shielded by :class:`ccbf_marl.CCBFShield`.

Any PettingZoo ``ParallelEnv`` whose ``unwrapped`` has these members can be wrapped; ``swarm_comm_v0``
is the reference implementation. Agents are the env's ``possible_agents`` in robot order (row i of every
array is ``possible_agents[i]``), and the agent set is fixed for an episode.

======================== ============================================================================
member                   meaning
======================== ============================================================================
``poses``                ``(n, d)`` float64 robot states after the last reset/step
``dt``                   control period in seconds
``dynamics``             a :mod:`ccbf_marl.dynamics` model; the env integrates with ``dynamics.step``
``barrier``              the env's safety specification (a :class:`~ccbf_marl.ConsensusBarrier`)
``communication_edges()`` ``(E, 2)`` undirected edges ``i < j`` of the current communication graph
``neighbour_slots``      ``(n, k)`` int: the neighbours in the observation's neighbour slots
``neighbour_mask``       ``(n, k)`` bool: which slots hold a neighbour
``neighbours``           k, the number of neighbour slots (known before ``reset``)
======================== ============================================================================

Optional, for speed (the shield uses them only when it wraps the env directly, with no wrapper between):
``step_array(u)`` — ``step`` with the actions as one ``(n, c)`` array and the observations returned as one
``(n, D)`` array (the rest of the tuple as ``step``'s); ``observation_array`` — the last observations as
that array, whose rows are the observation dict's values. ``tests/shield/test_fast_paths.py`` holds the
shield's results with them to its results without them.

Optional, for faults and outside changes: ``deliver(messages)`` with ``imperfect_channel`` (the message
channel) and ``message_noise`` (its noise's standard deviation: the shield raises its margin by
:func:`~ccbf_marl.shield_core.noise_margin`); ``failed`` with ``can_fail``; ``requirement_met()`` (the
requirement itself, which judges violations); ``pose_epoch`` (an int that changes whenever the poses are
set from outside the dynamics: the shield then re-synchronises its consensus).

Who can talk is physics, so the graph is the env's; the shield only reads it. The message a robot
sends its neighbours is its consensus value ``y_j`` and its degree ``deg_j`` (for the mixing weights).
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

from ccbf_marl.barriers import ConsensusBarrier
from ccbf_marl.dynamics import Dynamics
from ccbf_marl.types import BoolArray, Edges, IntArray, States

REQUIRED = ("poses", "dt", "dynamics", "barrier", "communication_edges", "neighbour_slots", "neighbour_mask",
            "neighbours")


@runtime_checkable
class SwarmEnv(Protocol):
    """The members :class:`~ccbf_marl.CCBFShield` reads from ``env.unwrapped`` (module docstring)."""

    poses: States
    dt: float
    dynamics: Dynamics
    barrier: ConsensusBarrier
    neighbour_slots: IntArray
    neighbour_mask: BoolArray
    neighbours: int

    def communication_edges(self) -> Edges: ...


def missing_members(env: object) -> list[str]:
    """The protocol members ``env`` lacks (empty when it can be shielded)."""
    present = set(dir(env))  # dir() does not evaluate properties (poses may need a reset first)
    return [name for name in REQUIRED if name not in present]
