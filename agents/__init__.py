"""Policies that act on local observations (and, later, the SB3 training path)."""

from agents.base import ArrayPolicy, Policy
from agents.heuristic import GoToGoal
from agents.simple import AdversarialPolicy, RandomPolicy

__all__ = ["AdversarialPolicy", "ArrayPolicy", "GoToGoal", "Policy", "RandomPolicy"]
