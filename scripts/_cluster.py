"""Run independent jobs as Ray tasks: local Ray by default, a cluster by address (``scripts/benchmark.py
--ray``).

Why a small runner of our own over ``ray.get(list)``: a job that fails (an exception, or its worker
process dying) is resubmitted up to ``retries`` times and every failure is reported to the caller, and
results are handed over as they arrive (the benchmark writes each cell at once, so an interrupted run
resumes). Ray's own ``max_retries`` retries only crashed workers and does not say that it did.

Workers get this checkout on their path (``PYTHONPATH``: the repository root and ``scripts/``) for a local
Ray; on a cluster the repository is shipped as the job's ``working_dir`` (Ray's runtime environment),
without virtual environments, outputs and git data. Each worker runs its compiled loops and torch on one
thread (``NUMBA_NUM_THREADS``, ``CCBF_THREADS``, ``OMP_NUM_THREADS`` = 1): the parallelism is the tasks.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any
from unittest import mock

ROOT = Path(__file__).resolve().parents[1]
ONE_THREAD = {"NUMBA_NUM_THREADS": "1", "CCBF_THREADS": "0", "OMP_NUM_THREADS": "1"}
EXCLUDES = [".git", ".venv", ".venv-*", "outputs", "**/__pycache__", ".hypothesis", "*.egg-info"]


def start(address: str, num_cpus: int | None = None) -> dict:
    """Connect to Ray: ``"local"`` starts one on this machine (``num_cpus``: all cores if None), anything
    else (``"auto"``, ``"ray://host:10001"``, ``"host:6379"``) joins that cluster. Returns its resources."""
    try:
        import ray
    except ModuleNotFoundError:
        raise SystemExit("--ray needs Ray: pip install -e '.[ray]'") from None
    paths = os.pathsep.join([str(ROOT), str(ROOT / "scripts"), os.environ.get("PYTHONPATH", "")])
    if address == "local":
        # A local Ray's workers inherit the environment of the raylet that ray.init starts, so the settings
        # go there for the length of the call instead of through a runtime_env, which makes every worker
        # wait for Ray's runtime-env agent before its first task.
        # Ray runs its workers at nice 15 unless told otherwise; here they are the work, and at 15 they lose
        # CPU time to the driver and Ray's own daemons (python scripts/bench_scaleout.py shows the effect).
        settings = {"RAY_worker_niceness": os.environ.get("RAY_worker_niceness", "0"), **ONE_THREAD,
                    "PYTHONPATH": paths}
        with mock.patch.dict(os.environ, settings):
            ray.init(num_cpus=num_cpus, include_dashboard=False, log_to_driver=False)
    else:
        ours = {k: v for k, v in os.environ.items() if k.startswith("CCBF_")}     # (CCBF_BACKEND, …)
        runtime_env = {"working_dir": str(ROOT), "excludes": EXCLUDES,
                       "env_vars": {**ours, **ONE_THREAD, "PYTHONPATH": "scripts"}}
        ray.init(address=address, runtime_env=runtime_env, log_to_driver=False)
    return {k: v for k, v in ray.cluster_resources().items() if k in ("CPU", "memory")}


def stop() -> None:
    import ray

    ray.shutdown()


_MEMO: dict[Any, Any] = {}
MEMO_SIZE = 4


def worker_memo(key: Any, build: Callable[[], Any]) -> Any:
    """``build()``, kept in this (worker) process under ``key`` for the next tasks that ask for it; the
    oldest of more than :data:`MEMO_SIZE` entries is dropped. Here and not in the caller's script because
    a script run as ``__main__`` reaches the workers by value, with fresh copies of its globals."""
    if key not in _MEMO:
        while len(_MEMO) >= MEMO_SIZE:
            _MEMO.pop(next(iter(_MEMO)))
        _MEMO[key] = build()
    return _MEMO[key]


def run(fn: Callable[..., Any], jobs: list[tuple], retries: int = 2) -> Iterator[tuple[int, Any, list[str]]]:
    """Run ``fn(*job)`` for every job as a Ray task (one CPU each); yield ``(index, result, failures)`` as
    each finishes, ``failures`` the error of every earlier attempt of that job. A job that still fails after
    ``retries`` resubmissions raises ``RuntimeError`` naming it and every error (nothing is dropped)."""
    import ray

    # no task events: they feed Ray's dashboard and state API, which these runs do not start, and cost
    # every task a report to the GCS (python scripts/bench_scaleout.py)
    task = ray.remote(num_cpus=1, max_retries=0, enable_task_events=False)(fn)
    pending = {task.remote(*job): i for i, job in enumerate(jobs)}
    failures: dict[int, list[str]] = {i: [] for i in range(len(jobs))}
    while pending:
        # all that finished within the next half second: one call per batch, not one per job (each call
        # walks every pending reference)
        done, _ = ray.wait(list(pending), num_returns=len(pending), timeout=0.5)
        for ref in done:
            i = pending.pop(ref)
            try:
                result = ray.get(ref)
            except (ray.exceptions.RayTaskError, ray.exceptions.WorkerCrashedError,
                    ray.exceptions.RayActorError) as err:
                failures[i].append(f"{type(err).__name__}: {str(err).splitlines()[0][:300]}")
                if len(failures[i]) > retries:
                    raise RuntimeError(f"job {i} {jobs[i]!r} failed {len(failures[i])} times: "
                                       + " | ".join(failures[i])) from err
                pending[task.remote(*jobs[i])] = i
                continue
            yield i, result, failures[i]
