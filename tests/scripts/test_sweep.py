"""scripts/sweep.py on a local Ray Tune: one trial trains, is evaluated under the sampled shield twice
(with a checkpoint each time), and the table is written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_a_small_sweep_trains_reports_checkpoints_and_writes_the_table(tmp_path):
    pytest.importorskip("ray.tune")
    out = tmp_path / "sweep"
    proc = subprocess.run([sys.executable, "scripts/sweep.py", "--quick", "--algos", "ppo-lagrangian",
                           "--shields", "off", "--seeds", "1", "--policies", "residual",
                           "--local-ratios", "0", "--eval-shields", "sampled", "off",
                           "--reference", "goto", "--eval-seed", "1003", "--out", str(out)], cwd=ROOT,
                          env=dict(os.environ), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    shielded, unshielded, ref, ref_off = data["rows"]
    for row, mode in ((shielded, "sampled"), (unshielded, "off")):
        assert (row["algo"], row["shield"], row["eval_shield"]) == ("ppo-lagrangian", "off", mode)
        assert (row["policy"], row["local_ratio"], row["seeds"]) == ("residual", 0.0, 1)
    assert shielded["violation_steps"]["mean"] == 0.0          # evaluated under the sampled shield
    # what the (unshielded) training cost is the same in both rows: one training, two evaluations
    for m in ("train_violation_steps", "train_violations_per_1k", "wall_time_s"):
        assert shielded[m] == unshielded[m] and np.isfinite(shielded[m]["mean"])
        assert shielded[m]["mean"] >= 0
    assert shielded["wall_time_s"]["mean"] > 0
    assert (ref["algo"], ref["policy"], ref["comm_model"]) == ("goto", "heuristic", "disk")
    assert ref["eval_shield"] == "sampled"
    assert ref_off["eval_shield"] == "off"
    checkpoints = sorted(p.name for p in (out / "tune").rglob("checkpoint_*") if p.is_dir())
    assert len(checkpoints) == 2, checkpoints               # 4,096 timesteps, every 2,048
    text = (out / "sweep.md").read_text()
    assert "| ppo-lagrangian | residual | 0 | off | sampled | disk | 1 |" in text
    assert "| ppo-lagrangian | residual | 0 | off | off | disk | 1 |" in text
    assert "| goto | heuristic | - | - | sampled | disk |" in text
    assert (out / "curves.png").stat().st_size > 10_000     # the learning curves
    # every evaluation, summarised like the final rows: two reports per mode, the last one the final row's
    along = data["curve_rows"]
    assert [(r["eval_shield"], r["timesteps"]) for r in along] == [
        ("sampled", 2048), ("sampled", 4096), ("off", 2048), ("off", 4096)]
    for row, last in ((shielded, along[1]), (unshielded, along[3])):
        for m in ("success_rate", "mean_return", "train_violations_per_1k"):
            assert last[m] == row[m]
    assert "| ppo-lagrangian | residual | 0 | off | sampled | disk | 2,048 |" in text
    # the reference rows are the heuristic on the same episodes (seeds 1003, 1004) as scripts/evaluate.py's
    sys.path.insert(0, str(ROOT / "scripts"))
    from _common import make_env, make_policy, run_episode

    for row, mode in ((ref, "sampled"), (ref_off, "off")):
        env = make_env(mode, n_robots=4, comm_model="disk", max_cycles=60)
        goto = make_policy("goto", env)
        expected = np.mean([run_episode(env, goto, s).mean_return for s in (1003, 1004)])
        assert row["mean_return"]["mean"] == pytest.approx(expected, rel=1e-12)
