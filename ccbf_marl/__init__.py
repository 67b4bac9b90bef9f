"""ccbf_marl: consensus-based control barrier functions (CCBF) for robot swarms.

Public names only; see docs/design.md §2 and the README.
"""

from ccbf_marl import barriers
from ccbf_marl.barriers import ConsensusBarrier, or_constraint, probability_constraint, task_success
from ccbf_marl.dynamics import SingleIntegrator, Unicycle
from ccbf_marl.errors import BarrierError, CCBFError, CCBFWarning, ConfigError, GainWarning, GuaranteeWarning
from ccbf_marl.shield import SHIELD_INFO_KEYS, CCBFShield
from ccbf_marl.solvers import STATUS_NAMES

__all__ = [
    "SHIELD_INFO_KEYS",
    "STATUS_NAMES",
    "BarrierError",
    "CCBFError",
    "CCBFShield",
    "CCBFWarning",
    "ConfigError",
    "ConsensusBarrier",
    "GainWarning",
    "GuaranteeWarning",
    "SingleIntegrator",
    "Unicycle",
    "barriers",
    "or_constraint",
    "probability_constraint",
    "task_success",
]
__version__ = "0.1.0"
