"""agents.benchmarl: the BenchMARL task over the native TorchRL env. Run by ``bash .ci/extra benchmarl``
(BenchMARL pins torchrl < 0.12, which the default install does not take); skipped where it is absent."""

from __future__ import annotations

import pytest

pytestmark = [pytest.mark.slow, pytest.mark.benchmarl]
pytest.importorskip("benchmarl")

from torchrl.envs.utils import check_env_specs  # noqa: E402

from agents.benchmarl import SwarmCommClass, SwarmCommTask  # noqa: E402


def test_the_yaml_task_makes_a_batched_env_whose_specs_pass():
    task = SwarmCommTask.SWARM_COMM.get_from_yaml()
    assert isinstance(task, SwarmCommClass) and task.config["n_robots"] == 8
    task.config.update(n_robots=5, max_cycles=20)
    env = task.get_env_fun(num_envs=3, continuous_actions=True, seed=0, device="cpu")()
    assert env.batch_size == (3,)
    check_env_specs(env)
    assert task.group_map(env) == {"robot": [f"robot_{i}" for i in range(5)]}
    assert task.max_steps(env) == 20
    assert set(task.observation_spec(env)["robot"].keys()) == {"observation"}
    assert "shield_intervened" in task.info_spec(env)["robot", "info"].keys()
    assert task.action_spec(env)["robot", "action"].shape == (5, 2)
    assert task.supports_continuous_actions() and not task.supports_discrete_actions()
    with pytest.raises(ValueError, match="continuous"):
        task.get_env_fun(num_envs=3, continuous_actions=False, seed=0, device="cpu")


def test_log_info_reports_the_shields_record():
    task = SwarmCommTask.SWARM_COMM.get_task(config={"n_robots": 4, "max_cycles": 10})
    env = task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()
    logs = task.log_info(env.rollout(12, break_when_any_done=False))
    assert logs["collection/shield/cost"] == 0.0 and logs["collection/shield/min_barrier"] >= 0.0
    assert 0.0 <= logs["collection/shield/intervention_rate"] <= 1.0


def test_an_unknown_config_key_is_refused_by_name():
    task = SwarmCommTask.SWARM_COMM.get_task(config={"n_robots": 4, "n_robtos": 5})
    with pytest.raises(TypeError, match="n_robtos"):
        task.get_env_fun(num_envs=2, continuous_actions=True, seed=0, device="cpu")()


def test_benchmarls_command_line_runs_the_task(tmp_path):
    """``python -m agents.benchmarl.run`` is BenchMARL's own hydra entry point with the task registered."""
    import os
    import subprocess
    import sys
    from pathlib import Path

    root = Path(__file__).resolve().parents[2]
    args = ["algorithm=ippo", "task=ccbf_marl/swarm_comm", "task.max_cycles=20", "task.n_robots=4",
            "experiment.max_n_frames=400", "experiment.on_policy_collected_frames_per_batch=200",
            "experiment.on_policy_n_envs_per_worker=10", "experiment.on_policy_minibatch_size=100",
            "experiment.evaluation=false", "experiment.loggers=[]", "experiment.checkpoint_at_end=false",
            f"experiment.save_folder={tmp_path}"]
    env = {**os.environ, "PYTHONPATH": f"{root}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"}
    proc = subprocess.run([sys.executable, "-m", "agents.benchmarl.run", *args], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "Task: ccbf_marl/swarm_comm" in proc.stdout
    assert any(tmp_path.glob("ippo_swarm_comm_*")), sorted(p.name for p in tmp_path.iterdir())
