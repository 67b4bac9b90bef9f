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
                           "--local-ratios", "0",
                           "--reference", "goto", "--eval-seed", "1003", "--out", str(out)], cwd=ROOT,
                          env=dict(os.environ), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    row, ref = data["rows"]
    assert (row["algo"], row["shield"], row["seeds"]) == ("ppo-lagrangian", "off", 1)
    assert (row["policy"], row["local_ratio"]) == ("residual", 0.0)
    assert (ref["algo"], ref["policy"], ref["comm_model"]) == ("goto", "heuristic", "disk")
    assert row["violation_steps"]["mean"] == 0.0          # evaluated under the sampled shield
    checkpoints = sorted(p.name for p in (out / "tune").rglob("checkpoint_*") if p.is_dir())
    assert len(checkpoints) == 2, checkpoints               # 4,096 timesteps, every 2,048
    text = (out / "sweep.md").read_text()
    assert "| ppo-lagrangian | residual | 0 | off | disk | 1 |" in text
    assert "| goto | heuristic | - | - | disk |" in text
    # the reference row is the heuristic on the same episodes (seeds 1003, 1004) as scripts/evaluate.py's
    sys.path.insert(0, str(ROOT / "scripts"))
    from _common import make_env, make_policy, run_episode

    env = make_env("sampled", n_robots=4, comm_model="disk", max_cycles=60)
    goto = make_policy("goto", env)
    expected = np.mean([run_episode(env, goto, s).mean_return for s in (1003, 1004)])
    assert ref["mean_return"]["mean"] == pytest.approx(expected, rel=1e-12)
