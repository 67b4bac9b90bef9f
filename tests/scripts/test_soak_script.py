"""The soak script: invariants hold over a long faulty episode (short in CI, 10⁵ steps when slow)."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def soak(tmp_path, *args):
    out = tmp_path / "soak.json"
    subprocess.run([sys.executable, "scripts/soak.py", *args, "--json", str(out)], cwd=ROOT, check=True,
                   capture_output=True, timeout=900)
    return json.loads(out.read_text())


def test_soak_smoke(tmp_path):
    r = soak(tmp_path, "--steps", "1500")
    assert r["steps"] == 1500
    assert r["max_relative_sum_error"] <= 1e-9
    assert r["min_depth_of_deepest_robot"] > 0
    assert r["requirement_broken_steps"] == 0 and r["fallbacks"] == 0
    assert r["links_lost"] > 0


@pytest.mark.slow
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_soak_1e5_steps(tmp_path, comm_model):
    r = soak(tmp_path, "--comm-model", comm_model)
    assert r["steps"] == 100_000
    assert r["max_relative_sum_error"] <= 1e-9
    assert r["requirement_broken_steps"] == 0 and r["fallbacks"] == 0
    if comm_model == "disk":
        assert r["min_depth_of_deepest_robot"] > 0
    assert r["memory_growth_bytes"] < 2e6   # flat once the log's cap is reached
