"""scripts/benchmark.py on Ray and resumed: the same rows as the serial run, a crashed task run again and
reported, an interrupted run picked up where it stopped."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SMALL = ["--policies", "goto", "adversarial", "--shields", "off", "sampled", "--comm-models", "disk",
         "probability", "--seeds", "2", "--max-cycles", "40", "--no-plots", "--no-progress"]


def bench(out: Path, *extra: str, env: dict | None = None) -> dict:
    proc = subprocess.run([sys.executable, "scripts/benchmark.py", *SMALL, "--out", str(out), *extra],
                          cwd=ROOT, env={**os.environ, **(env or {})}, capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    data = json.loads((out / "benchmark.json").read_text())
    data["stdout"] = proc.stdout
    return data


def rows_without_timing(data: dict) -> list[dict]:
    return [{k: v for k, v in r.items() if k != "steps_per_s"} for r in data["rows"]]


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    return bench(tmp_path_factory.mktemp("serial"))


def test_on_ray_the_rows_are_the_serial_ones_and_a_crashed_task_is_run_again(serial, tmp_path):
    pytest.importorskip("ray")
    marker = tmp_path / "crashed"
    data = bench(tmp_path / "ray", "--ray", "--ray-cpus", "2", env={"CCBF_BENCHMARK_CRASH_ONCE": str(marker)})
    assert marker.exists()                                   # one worker did die
    assert rows_without_timing(data) == rows_without_timing(serial)
    ray = data["config"]["ray"]
    assert ray["address"] == "local" and ray["resources"]["CPU"] == 2
    (task, failures), = ray["retries"].items()               # exactly one task, reported with its error
    assert len(failures) == 1 and "WorkerCrashedError" in failures[0], failures
    assert f"{task} was run again" in data["stdout"]
    policy, shield, comm, seed = task.split("/")             # named by its cell and its seed
    assert {"policy": policy, "shield": shield, "comm_model": comm} in [
        {k: r[k] for k in ("policy", "shield", "comm_model")} for r in data["rows"]]
    assert seed in ("seed 0", "seed 1")


def test_resume_runs_only_the_missing_and_stale_cells(serial, tmp_path):
    out = tmp_path / "run"
    first = bench(out)
    cells = sorted((out / "cells").glob("*.json"))
    assert len(cells) == len(first["rows"]) == 8
    cells[0].unlink()                                        # interrupted before this cell was written
    stale = json.loads(cells[1].read_text())
    stale["fingerprint"]["max_cycles"] = 999                 # made with other settings
    cells[1].write_text(json.dumps(stale))
    again = bench(out, "--resume")
    assert len(again["config"]["resumed_cells"]) == 6
    assert "resuming: 6 of 8 cells" in again["stdout"] and "not resuming" in again["stdout"]
    assert rows_without_timing(again) == rows_without_timing(first) == rows_without_timing(serial)
    fresh = bench(out)                                       # without --resume every cell runs again
    assert fresh["config"]["resumed_cells"] == []


def test_a_worker_builds_a_cell_once_and_keeps_only_the_last_few(monkeypatch):
    sys.path.insert(0, str(ROOT / "scripts"))
    import _cluster

    monkeypatch.setattr(_cluster, "_MEMO", {})
    built = []

    def build(key):
        built.append(key)
        return object()

    first = _cluster.worker_memo("a", lambda: build("a"))
    assert _cluster.worker_memo("a", lambda: build("a")) is first and built == ["a"]
    for key in "bcde":                                        # one more than MEMO_SIZE = 4
        _cluster.worker_memo(key, lambda k=key: build(k))
    assert list(_cluster._MEMO) == list("bcde")               # the oldest, "a", was dropped
    assert _cluster.worker_memo("a", lambda: build("a")) is not first and built == list("abcdea")


def _worker_environment() -> dict:
    import ccbf_marl.threads as threads

    return {"env": {k: os.environ.get(k) for k in ("NUMBA_NUM_THREADS", "CCBF_THREADS", "OMP_NUM_THREADS",
                                                     "CCBF_SEEN_BY_WORKERS")},
            "path": os.environ.get("PYTHONPATH", "").split(os.pathsep), "threads_off": threads._state["off"]}


def test_a_local_ray_gives_its_workers_one_thread_and_this_checkout_and_leaves_the_driver_as_it_was(
        monkeypatch):
    ray = pytest.importorskip("ray")
    sys.path.insert(0, str(ROOT / "scripts"))
    import _cluster

    monkeypatch.setenv("CCBF_SEEN_BY_WORKERS", "yes")         # the user's settings reach the workers too
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    before = dict(os.environ)
    _cluster.start("local", 1)
    try:
        assert dict(os.environ) == before                     # the one-thread settings are the workers' only
        seen = ray.get(ray.remote(num_cpus=1)(_worker_environment).remote())
    finally:
        _cluster.stop()
    assert seen["env"] == {**_cluster.ONE_THREAD, "CCBF_SEEN_BY_WORKERS": "yes"}
    assert seen["threads_off"] is True
    assert str(ROOT) in seen["path"] and str(ROOT / "scripts") in seen["path"]
