"""The library's docstrings and comments carry no measurement history: timings belong to the benchmarks'
output and to the README's performance table, which one repository command produces (docs/design.md)."""

from __future__ import annotations

import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
# a timing (a number with a unit of time below the second) or a commit cited as the source of a figure
TIMING = re.compile(r"\d[\d,.]*\s*(µs|us|ms|ns)\b|commit [0-9a-f]{7,}")


def test_the_library_states_no_timings_in_its_sources():
    hits = [f"{path.relative_to(ROOT)}:{i}: {line.strip()}"
            for package in ("ccbf_marl", "envs", "agents")
            for path in sorted((ROOT / package).rglob("*.py"))
            for i, line in enumerate(path.read_text(encoding="utf-8").splitlines(), 1)
            if TIMING.search(line)]
    assert not hits, "timings in the library's sources (a benchmark's output is their place):\n" + "\n".join(
        hits)
