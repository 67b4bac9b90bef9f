"""Smoke test of ``scripts/bench_speed.py`` on a tiny budget: every row is measured and written."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_bench_speed_writes_every_row(tmp_path):
    out = tmp_path / "speed.json"
    subprocess.run([sys.executable, "scripts/bench_speed.py", "--sizes", "4", "--modes", "raw", "sampled",
                    "--batch", "2", "--mpe", "3", "--seconds", "0.2", "--json", str(out)],
                   cwd=ROOT, check=True, capture_output=True, timeout=300)
    rows = json.loads(out.read_text())["rows"]
    names = [r["name"] for r in rows]
    assert names == ["swarm_comm_v0 n=4 raw", "swarm_comm_v0 n=4 sampled", "SwarmVecEnv E=2 n=8 off",
                     "SwarmVecEnv E=2 n=8 sampled", "mpe2 simple_spread_v3 N=3"]
    for r in rows:
        assert r["env_steps_per_s"] > 0 and r["agent_steps_per_s"] == r["env_steps_per_s"] * r["agents"]
