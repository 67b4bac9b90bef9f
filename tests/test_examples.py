"""The recipes in examples/ run, learn and stay safe: each is imported from its file and run small.

Recipes whose library is not installed are skipped; the libraries of the default install (SB3, SuperSuit,
TorchRL) are in ``[all]``, so CI runs those. The heavy installs (BenchMARL, RLlib) have their own markers.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


def load(name: str):
    spec = importlib.util.spec_from_file_location(f"examples_{name}", EXAMPLES / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module           # (BenchMARL pickles the recipe's callback by reference)
    spec.loader.exec_module(module)
    return module


def test_every_recipe_is_at_most_60_lines_and_has_a_test():
    recipes = sorted(p.stem for p in EXAMPLES.glob("*.py"))
    assert recipes, "no recipes found"
    tested = Path(__file__).read_text()
    for name in recipes:
        assert len((EXAMPLES / f"{name}.py").read_text().splitlines()) <= 60, name
        assert f'load("{name}")' in tested, f"examples/{name}.py has no test here"


def test_torchrl_ippo_learns_and_the_shield_keeps_every_state_safe():
    pytest.importorskip("torchrl")
    history = load("torchrl_ippo").main(n_envs=16, batches=6, max_cycles=50)
    assert len(history) == 6
    assert all(h["cost"] == 0.0 and h["min_barrier"] >= 0.0 for h in history)
    assert history[-1]["reward"] > history[0]["reward"] + 5e-3, [h["reward"] for h in history]


def test_supersuit_sb3_trains_through_supersuit_and_logs_the_shields_episodes():
    pytest.importorskip("supersuit")
    summary = load("supersuit_sb3").main(timesteps=2048, copies=2, max_cycles=32)
    assert summary["timesteps"] >= 2048
    # 2 copies × 8 robots = 16 slots: 2048 steps = 128 steps per copy = 4 episodes of 32 per copy
    assert summary["episodes"] >= 6 and summary["violation_steps"] == 0


@pytest.mark.slow
@pytest.mark.benchmarl
@pytest.mark.parametrize("algorithm", ["mappo", "ippo"])
def test_benchmarl_trains_with_mappo_and_ippo_and_the_shield_keeps_every_batch_safe(algorithm):
    pytest.importorskip("benchmarl")
    out = load("benchmarl_mappo").main(algorithm, frames=2000, batch=1000, n_envs=10, max_cycles=50)
    assert out["frames"] == 2000 and len(out["shield"]) == 2
    assert all(b["collection/shield/cost"] == 0.0 and b["collection/shield/min_barrier"] >= 0.0
               for b in out["shield"])


@pytest.mark.slow
@pytest.mark.rllib
def test_rllib_ppo_trains_one_shared_policy():
    pytest.importorskip("ray.rllib")
    returns = load("rllib_ppo").main(iterations=2, max_cycles=50, batch=800)
    assert len(returns) == 2 and all(r == r for r in returns)        # finite (not NaN) returns
    assert returns[-1] > returns[0]
