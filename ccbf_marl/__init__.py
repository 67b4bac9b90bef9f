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
    "GYM_ENV_ID",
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

# the single-agent, centralised Gymnasium view (envs/swarm_comm/gym_env.py), made on first use:
# gymnasium.make("ccbf_marl/SwarmComm-v0", shield="sampled", n_robots=8, ...) after ``import ccbf_marl``
GYM_ENV_ID = "ccbf_marl/SwarmComm-v0"


def _register_gymnasium() -> None:
    import gymnasium

    if GYM_ENV_ID not in gymnasium.registry:
        gymnasium.register(GYM_ENV_ID, entry_point="envs.swarm_comm.gym_env:SwarmCommGymEnv")


_register_gymnasium()
