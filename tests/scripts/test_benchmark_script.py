"""Smoke tests of ``scripts/benchmark.py`` on tiny settings: the files, the row keys, and that the numbers
say what the benchmark is for (the sampled shield never breaks the requirement; the adversary without a
shield does)."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "benchmark.py"
METRICS = ("violation_steps", "violation_rate", "min_barrier", "success_rate", "mean_return",
           "intervention_rate", "mean_delta_u", "fallbacks", "steps_per_s")
PNG = b"\x89PNG\r\n\x1a\n"


def run(*argv: str, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=timeout, check=True)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """Two seeds, 240 steps (12 s: the adversary leaves the disc after ~5 s and drives the swarm's
    link probability below q after ~10 s), goto and adversarial, every shield and comm model."""
    out = tmp_path_factory.mktemp("bench")
    proc = run("--seeds", "2", "--max-cycles", "240", "--policies", "goto", "adversarial", "ppo:/no/such.zip",
               "--out", str(out), "--no-progress")
    return out, proc, json.loads((out / "benchmark.json").read_text())


def test_every_row_carries_every_key(tiny):
    _, _, record = tiny
    rows = record["rows"]
    cells = {(r["policy"], r["shield"], r["comm_model"]) for r in rows}
    assert cells == {(p, s, c) for p in ("goto", "adversarial") for s in ("off", "continuous", "sampled")
                     for c in ("disk", "probability")}
    assert len(rows) == len(cells)
    for r in rows:
        assert r["n_robots"] == 8 and r["seeds"] == 2 and r["max_cycles"] == 240
        for m in METRICS:
            assert set(r[m]) == {"mean", "std"}, m
            assert all(isinstance(v, float) and math.isfinite(v) for v in r[m].values()), (m, r[m])
        assert 0.0 <= r["violation_rate"]["mean"] <= 1.0
        assert 0.0 <= r["success_rate"]["mean"] <= 1.0
        assert r["steps_per_s"]["mean"] > 0
        assert r["shield_log_agrees"]
    assert record["config"]["args"]["seeds"] == 2
    assert set(record["config"]["row_keys"]) >= {"policy", "shield", "comm_model", "n_robots", *METRICS}


def test_the_numbers_show_what_the_shield_does(tiny):
    _, _, record = tiny
    by = {(r["policy"], r["shield"], r["comm_model"]): r for r in record["rows"]}
    for (policy, shield, comm), r in by.items():
        if shield == "sampled":
            assert r["violation_steps"] == {"mean": 0.0, "std": 0.0}, (policy, comm)
            assert r["fallbacks"]["mean"] == 0.0 and r["guarantee_warnings"] == 0
        if shield == "off":
            assert r["intervention_rate"]["mean"] == 0.0
    for comm in ("disk", "probability"):
        assert by[("adversarial", "off", comm)]["violation_steps"]["mean"] > 0, comm
    # continuous mode at n·γ·dt = 2 warns at construction (caught and counted, not raised)
    assert all(by[("goto", "continuous", c)]["guarantee_warnings"] >= 1 for c in ("disk", "probability"))
    # with the shield, one robot must stay behind in the disk model: success ≤ (n−1)/n
    assert by[("goto", "sampled", "disk")]["success_rate"]["mean"] <= 7 / 8


def test_outputs_are_written_and_the_table_printed(tiny):
    out, proc, record = tiny
    for name in ("violations.png", "success.png", "barrier_trace.png"):
        assert (out / name).read_bytes()[:8] == PNG, name
    assert json.loads((out / "config.json").read_text())["args"] == record["config"]["args"]
    md = (out / "benchmark.md").read_text()
    assert md.count("\n| goto |") == 6 and md.count("\n| adversarial |") == 6
    assert "| policy | shield | comm | violation steps |" in proc.stdout
    assert "note: skipping policy 'ppo:/no/such.zip'" in proc.stdout
    assert record["config"]["skipped_policies"] == {"ppo:/no/such.zip": "no pretrained model at /no/such.zip"}


def test_dt_sweep_continuous_breaks_where_sampled_does_not(tmp_path):
    proc = run("--dt-sweep", "--sweep-dts", "0.01", "0.1", "--sweep-seeds", "1", "--sweep-horizon", "12",
               "--sweep-policies", "adversarial", "--comm-models", "probability", "--out", str(tmp_path),
               "--no-progress")
    rows = json.loads((tmp_path / "dt_sweep.json").read_text())["rows"]
    modes = ("continuous", "sampled")
    assert {(r["mode"], r["dt"]) for r in rows} == {(m, d) for m in modes for d in (0.01, 0.1)}
    by = {(r["mode"], r["dt"]): r for r in rows}
    assert all(by[("sampled", d)]["violation_steps"]["mean"] == 0 for d in (0.01, 0.1))
    assert by[("continuous", 0.1)]["violation_steps"]["mean"] > 0      # n·γ·dt = 4
    assert by[("continuous", 0.1)]["guarantee_warnings"] >= 1
    assert (tmp_path / "dt_sweep.png").read_bytes()[:8] == PNG
    assert "continuous mode breaks from dt = 0.1" in proc.stdout
    assert "sampled mode: 0 violations at every dt with adversarial, probability model" in proc.stdout


def test_bad_arguments_are_refused(tmp_path):
    with pytest.raises(subprocess.CalledProcessError) as e:
        run("--shields", "sometimes", "--out", str(tmp_path))
    assert "unknown mode(s) ['sometimes']" in e.value.stderr


@pytest.mark.slow
def test_quick_run_finishes_and_covers_the_matrix(tmp_path):
    proc = run("--quick", "--out", str(tmp_path), "--no-progress", timeout=180)
    rows = json.loads((tmp_path / "benchmark.json").read_text())["rows"]
    assert {r["policy"] for r in rows} >= {"goto", "random", "adversarial"}
    assert "cells" in proc.stdout.splitlines()[-1]
