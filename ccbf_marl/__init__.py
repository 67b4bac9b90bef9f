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
    "ENV_ID",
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

# The env in the registries, after ``import ccbf_marl`` (entry points as strings: nothing is imported until
# made): ``pettingzoo.make("parallel" | "aec", ENV_ID, n_robots=8, ...)`` (swarm_comm_v0), and
# ``gymnasium.make(ENV_ID, shield="sampled", ...)``, the single-agent centralised view
# (envs/swarm_comm/gym_env.py).
ENV_ID = "ccbf_marl/SwarmComm-v0"
GYM_ENV_ID = ENV_ID


def _register() -> None:
    import gymnasium
    import pettingzoo

    if ENV_ID not in gymnasium.registry:
        gymnasium.register(ENV_ID, entry_point="envs.swarm_comm.gym_env:SwarmCommGymEnv")
    for kind, entry in (("parallel", "parallel_env"), ("aec", "env")):
        if ENV_ID not in getattr(pettingzoo, f"{kind}_registry"):
            pettingzoo.register(kind, ENV_ID, entry_point=f"envs.swarm_comm_v0:{entry}")


_register()
