"""scripts/scaling.py: a policy trained at n = 8 runs at larger n under the shield with no violation."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "scripts"))


def test_small_sizes_give_one_row_per_policy_and_size(tmp_path):
    import scaling

    rows = scaling.main(["--policies", "goto", "ppo", "--sizes", "4", "16", "--episodes", "1",
                         "--json", str(tmp_path / "s.json")])
    expected = [("goto", 4), ("ppo", 4), ("goto", 16), ("ppo", 16)]
    assert [(r["policy"], r["n_robots"]) for r in rows] == expected
    assert all(r["violation_steps"] == 0 and r["fallbacks"] == 0 for r in rows)
    goto16 = rows[2]
    assert goto16["success_rate"] > 0.5                       # the heuristic reaches the goal at n = 16
    assert json.loads((tmp_path / "s.json").read_text())["rows"][0]["policy"] == "goto"


@pytest.mark.slow
def test_the_pretrained_n8_policy_runs_at_n512_with_no_violation():
    import scaling

    (row,) = scaling.main(["--policies", "ppo", "--sizes", "512", "--episodes", "1"])
    assert row["violation_steps"] == 0 and row["fallbacks"] == 0
    assert row["n_robots"] == 512 and row["guarantee_warnings"] == 0
