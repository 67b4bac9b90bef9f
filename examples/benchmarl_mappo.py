"""BenchMARL MAPPO (or IPPO) on the shielded swarm: ``python examples/benchmarl_mappo.py [--algorithm ippo]``.

The task is ``agents.benchmarl.SwarmCommTask`` over the native batched TorchRL env; install BenchMARL as
``.ci/benchmarl`` does (README, "Use it with …"). A callback keeps the shield's record of every batch.
"""
import argparse
import tempfile

import torch
from benchmarl.algorithms import IppoConfig, MappoConfig
from benchmarl.experiment import Callback, Experiment, ExperimentConfig
from benchmarl.models.mlp import MlpConfig

from agents.benchmarl import SwarmCommClass, SwarmCommTask


class ShieldRecord(Callback):
    def __init__(self):
        super().__init__()
        self.batches = []

    def on_batch_collected(self, batch):
        self.batches.append(SwarmCommClass.log_info(batch))


def main(algorithm="mappo", frames=60_000, batch=6_000, n_envs=15, max_cycles=200, seed=0) -> dict:
    torch.set_num_threads(1)             # small MLPs: one thread is faster than several (README)
    task = SwarmCommTask.SWARM_COMM.get_from_yaml()
    task.config["max_cycles"] = max_cycles
    cfg = ExperimentConfig.get_from_yaml()
    cfg.max_n_frames, cfg.on_policy_collected_frames_per_batch = frames, batch
    cfg.on_policy_n_envs_per_worker, cfg.on_policy_minibatch_size = n_envs, batch // 4
    cfg.evaluation, cfg.render, cfg.loggers, cfg.checkpoint_at_end = False, False, [], False
    cfg.save_folder = tempfile.mkdtemp(prefix="benchmarl_")
    algo = {"mappo": MappoConfig, "ippo": IppoConfig}[algorithm].get_from_yaml()
    record = ShieldRecord()
    exp = Experiment(task=task, algorithm_config=algo, model_config=MlpConfig.get_from_yaml(),
                     critic_model_config=MlpConfig.get_from_yaml(), seed=seed, config=cfg, callbacks=[record])
    exp.run()
    out = {"frames": exp.total_frames, "mean_return": exp.mean_return, "shield": record.batches}
    print({k: v for k, v in out.items() if k != "shield"}, "last batch:", record.batches[-1])
    return out


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--algorithm", choices=["mappo", "ippo"], default="mappo")
    p.add_argument("--frames", type=int, default=60_000)
    main(**vars(p.parse_args()))
