"""Smoke test of ``scripts/bench_env.py`` with a tiny budget."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

SCRIPT = Path(__file__).resolve().parents[2] / "scripts" / "bench_env.py"


def test_bench_env_runs_and_prints_the_table():
    out = subprocess.run([sys.executable, str(SCRIPT), "--seconds", "0.05", "--sizes", "8", "70",
                          "--max-cycles", "20"], capture_output=True, text=True, timeout=120, check=True)
    lines = out.stdout.strip().splitlines()
    assert lines[0].split()[:2] == ["env", "agents"]
    assert any(line.startswith("swarm_comm_v0 n=70") for line in lines)
    assert lines[-1].startswith("mpe2 simple_spread_v3 N=10") and lines[-1].endswith("1.00x")
