"""Smoke tests of ``scripts/train.py`` and ``scripts/evaluate.py`` (subprocess, tiny budgets), and the
training callbacks in process."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from agents.training import CURVE_FIELDS, ShieldMetricsCallback, TrainConfig, train

from .conftest import ROOT, run_script

PRETRAINED = ROOT / "agents" / "pretrained" / "ppo_swarm.zip"
SUMMARY_KEYS = {"episodes", "mean_return", "success_rate", "violation_steps", "min_barrier",
                "intervention_rate", "fallbacks", "steps_per_s"}


def test_train_then_evaluate_smoke(tmp_path):
    out = tmp_path / "run"
    run_script("train.py", "--timesteps", "2000", "--n-robots", "4", "--n-envs", "2", "--n-steps", "64",
               "--batch-size", "128", "--n-epochs", "1", "--max-cycles", "50", "--net-arch", "32", "32",
               "--no-progress", "--out", str(out), timeout=60)
    assert (out / "model.zip").stat().st_size > 0
    cfg = json.loads((out / "config.json").read_text())
    assert cfg["train_config"]["n_robots"] == 4 and cfg["train_config"]["net_arch"] == [32, 32]
    assert cfg["train_config"]["shield"] == "sampled" and cfg["timesteps_done"] >= 2000
    assert {"torch", "stable_baselines3", "numpy", "python"} <= cfg["versions"].keys()
    assert TrainConfig(**{**cfg["train_config"], "net_arch": tuple(cfg["train_config"]["net_arch"])})
    rows = list(csv.DictReader((out / "training_curve.csv").open()))
    assert rows and tuple(rows[0]) == CURVE_FIELDS
    assert [int(r["timesteps"]) for r in rows] == sorted(int(r["timesteps"]) for r in rows)

    result_path = tmp_path / "eval.json"
    proc = run_script("evaluate.py", "--policy", f"ppo:{out / 'model.zip'}", "--episodes", "1",
                      "--n-robots", "4", "--max-cycles", "60", "--json", str(result_path), timeout=60)
    assert "mean" in proc.stdout
    result = json.loads(result_path.read_text())
    assert result["summary"].keys() >= SUMMARY_KEYS and result["summary"]["episodes"] == 1
    assert result["summary"]["violation_steps"] == 0 and len(result["rows"]) == 1


def test_evaluate_refuses_a_mismatched_model(tmp_path):
    from stable_baselines3 import PPO

    from agents import SwarmVecEnv

    path = tmp_path / "k2.zip"
    PPO("MlpPolicy", SwarmVecEnv(n_envs=1, n_robots=3, neighbours=2), n_steps=8, batch_size=24,
        device="cpu").save(path)
    proc = run_script("evaluate.py", "--policy", f"ppo:{path}", "--episodes", "1", "--max-cycles", "5",
                      check=False, timeout=60)
    assert proc.returncode != 0
    assert "observation space" in proc.stderr
    assert "shape=(17,)" in proc.stderr and "shape=(21,)" in proc.stderr


def test_evaluate_builtin_policies_and_render(tmp_path):
    gif = tmp_path / "ep.gif"
    out = tmp_path / "goto.json"
    run_script("evaluate.py", "--policy", "goto", "--episodes", "2", "--max-cycles", "40",
               "--render", str(gif), "--json", str(out), timeout=60)
    assert gif.read_bytes()[:4] == b"GIF8" and gif.stat().st_size < 2_000_000
    summary = json.loads(out.read_text())["summary"]
    assert summary["episodes"] == 2 and summary["violation_steps"] == 0
    off = tmp_path / "adv.json"
    run_script("evaluate.py", "--policy", "adversarial", "--shield", "off", "--episodes", "1", "--max-cycles",
               "200", "--json", str(off), timeout=60)
    assert json.loads(off.read_text())["summary"]["violation_steps"] > 0


@pytest.mark.skipif(not PRETRAINED.is_file(), reason="no pretrained model in the checkout")
def test_the_pretrained_model_fits_the_default_env_and_reaches_the_goal(tmp_path):
    """``--policy ppo``: the repository's model, shielded, on the default env (3 episodes)."""
    out = tmp_path / "ppo.json"
    run_script("evaluate.py", "--policy", "ppo", "--episodes", "3", "--json", str(out), timeout=90)
    s = json.loads(out.read_text())["summary"]
    assert s["violation_steps"] == 0 and s["fallbacks"] == 0
    assert s["success_rate"] >= 0.6 and s["mean_return"] > 8.0      # RandomPolicy: ≈ 0 and ≈ −2.6


@pytest.mark.skipif(not PRETRAINED.with_name("ppo_swarm_probability.zip").is_file(),
                    reason="no pretrained probability-model in the checkout")
def test_ppo_on_the_probability_model_takes_its_own_pretrained_model(tmp_path):
    """``--policy ppo --comm-model probability`` loads ``ppo_swarm_probability.zip`` (the disk model's does
    not fit: the y fields' bounds differ), which is safe under the shield and does the task."""
    out = tmp_path / "ppo.json"
    run_script("evaluate.py", "--policy", "ppo", "--comm-model", "probability", "--episodes", "3", "--json",
               str(out), timeout=90)
    s = json.loads(out.read_text())["summary"]
    assert s["violation_steps"] == 0 and s["fallbacks"] == 0
    assert s["success_rate"] >= 0.4 and s["mean_return"] > 8.0


@pytest.mark.slow   # 80 evaluation episodes
@pytest.mark.parametrize("comm", ["disk", "probability"])
def test_the_shipped_model_beats_the_heuristics_on_the_readme_episodes(tmp_path, comm):
    """The README's claim for ``agents/pretrained/`` (the gated residual recipe on GoToGoal for the disk
    model, on RelayGoToGoal for the probability model; seed chosen on validation episodes 2000–2099): on
    its 20 evaluation episodes (seeds 1000–1019, sampled shield) the shipped model of each comm model has
    a higher mean return than GoToGoal and than RelayGoToGoal, at least their success, and no violation
    or fallback."""
    got = {}
    for policy in ("ppo", "goto", "relay"):
        out = tmp_path / f"{policy}.json"
        run_script("evaluate.py", "--policy", policy, "--comm-model", comm, "--episodes", "20", "--seed",
                   "1000", "--json", str(out), timeout=300)
        got[policy] = json.loads(out.read_text())["summary"]
    assert got["ppo"]["violation_steps"] == 0 and got["ppo"]["fallbacks"] == 0
    for heuristic in ("goto", "relay"):
        assert got["ppo"]["mean_return"] > got[heuristic]["mean_return"]
        assert got["ppo"]["success_rate"] >= got[heuristic]["success_rate"]


def test_train_records_the_shield_metrics_to_sb3s_logger_and_the_curve(tmp_path):
    from stable_baselines3.common.logger import configure

    cfg = TrainConfig(timesteps=1024, n_robots=4, n_envs=2, n_steps=64, batch_size=256, n_epochs=1,
                      max_cycles=40, net_arch=(16,))
    model, history = train(cfg, out=tmp_path, progress_bar=False)
    assert len(history) == 2 and history[-1]["timesteps"] == 1024
    assert set(history[-1]) == set(CURVE_FIELDS)
    assert history[-1]["episodes"] > 0 and history[-1]["cost_rate"] == 0.0
    assert 0.0 <= history[-1]["intervention_rate"] <= 1.0
    assert Path(tmp_path / "training_curve.csv").is_file()
    # the callback writes to SB3's logger: read it back through a CSV logger
    model.set_logger(configure(str(tmp_path / "log"), ["csv"]))
    model.learn(512, callback=ShieldMetricsCallback(), reset_num_timesteps=False)
    header = (tmp_path / "log" / "progress.csv").read_text().splitlines()[0].split(",")
    logged = {"shield/intervention_rate", "shield/cost_rate", "shield/fallbacks", "shield/mean_delta_u"}
    assert logged <= set(header)


def test_train_config_refuses_bad_values():
    with pytest.raises(ValueError, match="shield"):
        TrainConfig(shield="maybe")
    with pytest.raises(ValueError, match=r"invalid value\(s\) for \['n_envs', 'gamma'\]"):
        TrainConfig(gamma=1.5, n_envs=0)


@pytest.mark.slow
def test_a_short_training_run_beats_random(tmp_path):
    """300k steps (about 15–60 s): the shielded policy already heads for the goal."""
    out = tmp_path / "run"
    run_script("train.py", "--timesteps", "300000", "--no-progress", "--out", str(out), timeout=300)
    res = tmp_path / "eval.json"
    run_script("evaluate.py", "--policy", f"ppo:{out / 'model.zip'}", "--episodes", "3", "--json", str(res))
    s = json.loads(res.read_text())["summary"]
    assert s["violation_steps"] == 0 and s["mean_return"] > 5.0
