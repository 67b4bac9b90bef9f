"""A BenchMARL task for the shielded swarm, over the native TorchRL env (:class:`agents.SwarmTorchRLEnv`).

From BenchMARL's Python API::

    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment, ExperimentConfig
    from benchmarl.models.mlp import MlpConfig
    from agents.benchmarl import SwarmCommTask

    task = SwarmCommTask.SWARM_COMM.get_from_yaml()       # conf/task/ccbf_marl/swarm_comm.yaml
    Experiment(task=task, algorithm_config=MappoConfig.get_from_yaml(),
               model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(),
               seed=0, config=ExperimentConfig.get_from_yaml()).run()

``get_task(config={...})`` takes the config as a dict instead. BenchMARL's command line has no plugin
hook for outside tasks; :mod:`agents.benchmarl.run` is its ``benchmarl/run.py`` with this task registered
(``python -m agents.benchmarl.run algorithm=mappo task=ccbf_marl/swarm_comm``).

The env is already batched: BenchMARL's ``n_envs_per_worker`` copies of the swarm run as one
``SwarmTorchRLEnv`` (as VMAS's tasks do), not as serial copies. ``log_info`` adds the shield's record of
each collected batch to BenchMARL's logs: ``collection/shield/intervention_rate``, ``…/cost``,
``…/min_barrier`` and ``…/fallback_rate``.
MAPPO's critic sees the robots' observations (the task has no global state: the method is local).

Install (README, "Use it with …"): BenchMARL 1.5.2 pins ``torchrl<0.12`` and an unpinned torchvision
that replaces the CPU torch with a CUDA build; ``bash .ci/extra benchmarl`` installs it beside
``torch==2.13.0``.
"""

from __future__ import annotations

import copy
from collections.abc import Callable
from pathlib import Path

import torch
from benchmarl.environments.common import Task, TaskClass
from tensordict import TensorDictBase
from torchrl.envs import EnvBase

from agents.torchrl_env import GROUP, SwarmTorchRLEnv

CONF = Path(__file__).with_name("conf")                  # a hydra search path (agents.benchmarl.run)
CONFIG = CONF / "task" / "ccbf_marl" / "swarm_comm.yaml"
TASK_NAME = "ccbf_marl/swarm_comm"                       # the task's name on BenchMARL's command line


class SwarmCommClass(TaskClass):
    """What BenchMARL asks of a task, answered from :class:`agents.SwarmTorchRLEnv`."""

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("the swarm's actions (v, ω) are continuous; BenchMARL asked for discrete ones "
                             "(use an algorithm config with continuous actions)")
        config = copy.deepcopy(self.config)
        return lambda: SwarmTorchRLEnv(num_envs, device=device, seed=seed, **config)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        return int(env.vec.world.max_cycles)

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: [f"robot_{i}" for i in range(env.n_robots)]}

    def observation_spec(self, env: EnvBase):
        spec = env.full_observation_spec_unbatched.clone()
        del spec[GROUP, "info"]
        return spec

    def info_spec(self, env: EnvBase):
        spec = env.full_observation_spec_unbatched.clone()
        del spec[GROUP, "observation"]
        return spec

    def state_spec(self, env: EnvBase):
        return None

    def action_spec(self, env: EnvBase):
        return env.full_action_spec_unbatched

    def action_mask_spec(self, env: EnvBase):
        return None

    @staticmethod
    def log_info(batch: TensorDictBase) -> dict[str, float]:
        info = batch.get(("next", GROUP, "info"))
        rate = {k: info[f"shield_{k}"].to(torch.float).mean().item() for k in ("intervened", "fallback")}
        return {"collection/shield/intervention_rate": rate["intervened"],
                "collection/shield/cost": info["cost"].mean().item(),
                "collection/shield/min_barrier": info["shield_barrier_true"].min().item(),
                "collection/shield/fallback_rate": rate["fallback"]}

    @staticmethod
    def env_name() -> str:
        return "ccbf_marl"


class SwarmCommTask(Task):
    """The task enum BenchMARL's ``Experiment`` takes; one task, the swarm of ``swarm_comm_v0``."""

    SWARM_COMM = None

    @staticmethod
    def associated_class():
        return SwarmCommClass

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        """This package's ``swarm_comm.yaml`` by default (BenchMARL's own lookup only searches its
        package), or the YAML at ``path``. The keys are checked when the env is made (an unknown one is a
        ``TypeError`` naming it); BenchMARL's type check, which looks for a dataclass inside its package,
        is skipped."""
        import yaml

        with open(CONFIG if path is None else path) as f:
            config = yaml.safe_load(f) or {}
        config.pop("defaults", None)                      # (a hydra schema line, as BenchMARL drops it)
        return self.get_task(config=config)
