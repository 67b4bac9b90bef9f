"""Shared helpers of the agents tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def run_script(name: str, *argv: str, timeout: float = 120,
               check: bool = True) -> subprocess.CompletedProcess:
    """Run ``scripts/<name>`` of this checkout with the test's interpreter."""
    path = os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))
    env = {**os.environ, "PYTHONPATH": path, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(ROOT / "scripts" / name), *argv], capture_output=True,
                          text=True, timeout=timeout, cwd=ROOT, env=env, check=check)
