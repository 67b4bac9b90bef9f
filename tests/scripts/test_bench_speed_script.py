"""Smoke test of ``scripts/bench_speed.py`` on a tiny budget: every row is measured and written, with the
target checks, the skipped modes and the scaling plot."""

from __future__ import annotations

import json
import math
import statistics
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.slow   # a speed benchmark: out of the default run (docs/design.md; CONTRIBUTING)
def test_bench_speed_writes_every_row_and_the_targets(tmp_path):
    out, fig = tmp_path / "speed.json", tmp_path / "speed.png"
    proc = subprocess.run(
        [sys.executable, "scripts/bench_speed.py", "--sizes", "8", "10", "1000",
         "--modes", "raw", "sampled", "continuous-osqp", "--large", "1000", "--large-modes", "raw", "sampled",
         "--array-sizes", "8", "1000", "--batch", "1", "1024", "--filter-sizes", "8", "1000", "--mpe", "10",
         "--ppo-envs", "2", "--ppo-steps", "16", "--ppo-epochs", "1", "--ppo-rounds", "2",
         "--seconds", "0.05", "--pair-rounds", "2", "--json", str(out), "--plot", str(fig),
         "--markdown", str(tmp_path / "speed.md")],
        cwd=ROOT, check=True, capture_output=True, text=True, timeout=300)
    record = json.loads(out.read_text())
    rows = record["rows"]
    names = [r["name"] for r in rows]
    assert names == [
        "swarm_comm_v0 n=8 raw", "swarm_comm_v0 n=8 sampled", "swarm_comm_v0 n=8 continuous-osqp",
        "swarm_comm_v0 n=10 raw", "swarm_comm_v0 n=10 sampled", "swarm_comm_v0 n=10 continuous-osqp",
        "swarm_comm_v0 n=1000 raw", "swarm_comm_v0 n=1000 sampled",
        "SwarmVecEnv E=1 n=8 sampled", "SwarmVecEnv E=1 n=1000 sampled", "SwarmVecEnv E=1 n=8 off",
        "SwarmVecEnv E=1024 n=8 off", "SwarmVecEnv E=1024 n=8 sampled",
        "mpe2 simple_spread_v3 N=10",
        "SafetyFilter n=8 sampled", "SafetyFilter n=8 continuous", "OSQP loop n=8 per robot",
        "SafetyFilter n=1000 sampled", "SafetyFilter n=1000 continuous", "OSQP loop n=1000 per robot",
        "k-NN n=1000 grid (numba)", "k-NN n=1000 KD-tree (numpy)",
        "PPO rollout E=2 n=8 zero-cost", "PPO rollout E=2 n=8 off", "PPO rollout E=2 n=8 sampled",
        "PPO rollout E=2 n=8 sampled-numpy",
    ]
    for r in rows:
        assert r["env_steps_per_s"] > 0
        assert math.isclose(r["agent_steps_per_s"], r["env_steps_per_s"] * r["agents"])
        assert r["agents"] == r["envs"] * r["robots"]
    ppo = {r["shield"]: r for r in rows if r["kind"] == "ppo"}
    assert all(r["agents"] == 16 and r["iterations"] == 2 for r in ppo.values())
    assert ppo["zero-cost"]["shield_calls"] == 0 and ppo["sampled"]["shield_calls"] > 0
    assert ppo["sampled-numpy"]["shield_calls"] > 0 and ppo["off"]["shield_calls"] == 0
    assert 0 < ppo["sampled"]["shield_share"] < 1 and ppo["sampled"]["vs_ceiling"] > 0
    assert record["ppo"]["torch_threads"] == 1
    # continuous-osqp skipped at n >= --large, and said so
    assert any("n=1000" in note and "continuous-osqp" in note for note in record["notes"])
    assert "skipped" in proc.stdout

    targets = record["targets"]
    assert len(targets) == 9
    assert targets[0]["target"].startswith("compiled (numba) code") and targets[0]["value"] > 100
    # the MPE2 ratio comes from interleaved pairs (per-round rates of both sides, medians)
    pairs = record["pairs"]
    assert set(pairs) == {"vs_mpe", "threads"}   # (threads: the largest batch, threads vs one thread)
    assert len(pairs["threads"]["rounds"]) == 2
    for key, target in (("vs_mpe", targets[1]),):
        assert len(pairs[key]["rounds"]) == 2 and all(a > 0 and b > 0 for a, b in pairs[key]["rounds"])
        assert target["value"] == pairs[key]["ratio"] and "interleaved" in target["target"]
    # the two iteration-time targets: medians over the interleaved rounds of the per-round ratios, each
    # iteration its own rollout plus the round's mean update time (the same work for every model)
    def per_round(a, b):
        update = [statistics.mean(ppo[s]["rounds"][k]["train_s"] for s in ppo) for k in range(2)]
        its = [[r["rollout_s"] + u for r, u in zip(ppo[s]["rounds"], update, strict=True)] for s in (a, b)]
        return statistics.median(x / y for x, y in zip(*its, strict=True))

    assert targets[4]["value"] == pytest.approx(per_round("off", "sampled"), rel=1e-12)
    assert targets[5]["value"] == pytest.approx(per_round("sampled-numpy", "sampled"), rel=1e-12)
    for t in targets:
        assert isinstance(t["met"], bool), t
        assert isinstance(t["value"], float) and t["threshold"] > 0 and t["op"] in (">=", "<=")
        assert t["met"] == (t["value"] >= t["threshold"] if t["op"] == ">=" else t["value"] <= t["threshold"])
    assert "targets (performance issue" in proc.stdout and proc.stdout.count("MET") >= 9
    assert fig.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    table = (tmp_path / "speed.md").read_text()
    assert table.count("\n| ") == len(rows) + len(targets) + 1 + len(pairs) + 1
    assert "| compiled (numba) code" in table and "| SwarmVecEnv 1024 x 8 sampled, threads" in table
