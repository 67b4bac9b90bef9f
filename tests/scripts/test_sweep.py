"""scripts/sweep.py on a local Ray Tune: one trial trains, is evaluated under the sampled shield twice
(with a checkpoint each time), and the table is written."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def test_a_small_sweep_trains_reports_checkpoints_and_writes_the_table(tmp_path):
    pytest.importorskip("ray.tune")
    out = tmp_path / "sweep"
    proc = subprocess.run([sys.executable, "scripts/sweep.py", "--quick", "--algos", "ppo-lagrangian",
                           "--shields", "off", "--seeds", "1", "--out", str(out)], cwd=ROOT,
                          env=dict(os.environ), capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / "sweep.json").read_text())
    (row,) = data["rows"]
    assert (row["algo"], row["shield"], row["seeds"]) == ("ppo-lagrangian", "off", 1)
    assert row["violation_steps"]["mean"] == 0.0          # evaluated under the sampled shield
    checkpoints = sorted(p.name for p in (out / "tune").rglob("checkpoint_*") if p.is_dir())
    assert len(checkpoints) == 2, checkpoints               # 4,096 timesteps, every 2,048
    assert "| ppo-lagrangian | off | disk | 1 |" in (out / "sweep.md").read_text()
