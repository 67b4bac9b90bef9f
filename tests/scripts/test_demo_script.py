"""Smoke test of ``scripts/demo.py``: both episodes run, the shield keeps the requirement, the files exist."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "demo.py"


def run_script(script: Path, *argv: str) -> subprocess.CompletedProcess:
    """Run a script of this checkout with the test's interpreter (the checkout first on the path)."""
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(script), *argv], capture_output=True, text=True, timeout=300,
                          cwd=ROOT, env=env, check=True)


def test_demo_shield_prevents_the_violations_the_unshielded_run_has(tmp_path):
    out = tmp_path / "figs" / "demo.png"
    # 250 steps (12.5 s): GoToGoal pulls the last robot out of range after about 9 s when unshielded
    proc = run_script(SCRIPT, "--n-robots", "8", "--max-cycles", "250", "--seed", "1", "--out", str(out))

    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    record = json.loads(out.with_suffix(".json").read_text())
    assert record["args"]["n_robots"] == 8 and record["args"]["max_cycles"] == 250
    assert record["env_config"]["comm_model"] == "disk" and record["env_config"]["max_cycles"] == 250
    shielded, unshielded = record["results"]["shielded"], record["results"]["unshielded"]
    assert shielded["mode"] == "sampled" and unshielded["mode"] == "off"
    assert shielded["steps"] == unshielded["steps"] == 250
    assert shielded["violation_steps"] == 0
    assert shielded["min_barrier"] >= 0.0
    assert shielded["robots_in_range"] >= 1
    assert shielded["fallbacks"] == 0
    assert shielded["intervention_rate"] > 0.0
    assert unshielded["violation_steps"] > 0
    assert unshielded["robots_in_range"] == 0
    assert unshielded["intervention_rate"] == 0.0

    lines = proc.stdout.splitlines()
    assert lines[0].split()[:3] == ["run", "violation", "steps"]
    assert lines[1].split()[:2] == ["shielded", "0/250"]
    assert lines[2].startswith("unshielded")


def test_demo_probability_model_runs(tmp_path):
    out = tmp_path / "prob.png"
    run_script(SCRIPT, "--comm-model", "probability", "--n-robots", "5", "--max-cycles", "60",
               "--out", str(out))
    record = json.loads(out.with_suffix(".json").read_text())
    assert out.is_file()
    assert record["env_config"]["comm_model"] == "probability"
    assert record["results"]["shielded"]["violation_steps"] == 0
