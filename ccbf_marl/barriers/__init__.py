"""Barrier functions in the consensus form of eq. (9), and the paper's built-in ones."""

from ccbf_marl.barriers.builtin import (
    OrBarrier,
    ProbabilityBarrier,
    RadialProbabilityBarrier,
    or_constraint,
    probability_constraint,
    task_success,
)
from ccbf_marl.barriers.core import ConsensusBarrier, Term
from ccbf_marl.barriers.links import GaussianLink, ProbabilityModel

__all__ = [
    "ConsensusBarrier",
    "GaussianLink",
    "OrBarrier",
    "ProbabilityBarrier",
    "ProbabilityModel",
    "RadialProbabilityBarrier",
    "Term",
    "or_constraint",
    "probability_constraint",
    "task_success",
]
