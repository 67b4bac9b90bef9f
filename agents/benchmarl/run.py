"""BenchMARL's command line with the swarm task registered:

    python -m agents.benchmarl.run algorithm=mappo task=ccbf_marl/swarm_comm [experiment.max_n_frames=…]

BenchMARL's ``run.py`` takes tasks from a list fixed in its package (``task_config_registry``) and its
configs from its own ``conf`` folder. This adds the task to the registry and this package's ``conf``
(``task/ccbf_marl/swarm_comm.yaml``) to hydra's search path, then runs BenchMARL's own entry point, so
every other option (algorithms, models, ``experiment.*``, multirun ``-m``) is BenchMARL's.
"""

from __future__ import annotations

import sys

from benchmarl.environments import task_config_registry
from benchmarl.run import hydra_experiment

from agents.benchmarl import CONF, TASK_NAME, SwarmCommTask


def main(argv: list[str] | None = None) -> None:
    task_config_registry[TASK_NAME] = SwarmCommTask.SWARM_COMM
    args = sys.argv[1:] if argv is None else list(argv)
    sys.argv = [sys.argv[0], *args, f"hydra.searchpath=[file://{CONF}]"]
    hydra_experiment()


if __name__ == "__main__":
    main()
