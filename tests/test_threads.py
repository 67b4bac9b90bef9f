"""The compiled row loops on threads (ccbf_marl.threads): the same result as one thread, exactly, and a
forked child of a process that ran threads steps serially instead of aborting."""

from __future__ import annotations

import multiprocessing as mp
import os
import subprocess
import sys

import numpy as np
import pytest

from ccbf_marl import threads
from ccbf_marl.kernels import HAVE_NUMBA

pytestmark = pytest.mark.skipif(not HAVE_NUMBA, reason="threads are the compiled backend's")


def _rollout(n_envs: int, n_robots: int, off: bool, steps: int = 30):
    from agents.vec_env import SwarmVecEnv

    was, threads._state["off"] = threads._state["off"], off
    try:
        venv = SwarmVecEnv(n_envs=n_envs, n_robots=n_robots, shield="sampled", seed=3, backend="numba")
        obs = [venv.reset()]
        rng = np.random.default_rng(0)
        out = []
        for _ in range(steps):
            rows = venv.num_envs
            a = np.column_stack([rng.uniform(-0.05, 0.15, rows), rng.uniform(-1.5, 1.5, rows)])
            o, r, d, _ = venv.step(a)
            out.append((o, r, d, venv.last.u, venv.last.status, venv.world.poses.copy()))
        return obs, out
    finally:
        threads._state["off"] = was


# batched copies (k-NN by brute force), and one swarm (the grid)
@pytest.mark.parametrize("shape", [(128, 8), (1, 700)])
def test_threaded_rollout_equals_the_serial_one_exactly(shape):
    if threads.blocks(10**6) < 2:
        pytest.skip("one thread here (numba's thread count, the layer, or CCBF_THREADS=0)")
    assert shape[0] * shape[1] >= threads.MIN_ROWS
    (o1,), a = _rollout(*shape, off=False)
    (o2,), b = _rollout(*shape, off=True)
    np.testing.assert_array_equal(o1, o2)
    for step_a, step_b in zip(a, b, strict=True):
        for x, y in zip(step_a, step_b, strict=True):
            np.testing.assert_array_equal(x, y)


def test_blocks_serial_below_the_threshold_and_when_switched_off():
    assert threads.blocks(threads.MIN_ROWS - 1) == 1
    was, threads._state["off"] = threads._state["off"], True
    try:
        assert threads.blocks(10**6) == 1
    finally:
        threads._state["off"] = was
    code = "from ccbf_marl import threads; print(threads.blocks(10**6))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**os.environ, "CCBF_THREADS": "0"})
    assert out.stdout.strip() == "1"


def _child(q) -> None:
    from agents.vec_env import SwarmVecEnv

    venv = SwarmVecEnv(n_envs=128, n_robots=8, shield="sampled", seed=3, backend="numba")
    venv.reset()
    venv.step(np.tile([0.05, 0.2], (venv.num_envs, 1)))
    q.put((threads.blocks(10**6), float(venv.world.poses.sum())))


@pytest.mark.skipif(sys.platform != "linux", reason="fork is the Linux default start method")
def test_a_forked_child_runs_serially_after_the_parent_ran_threads():
    # GNU OpenMP aborts a forked child that launches threads after the parent did: the guard must keep
    # the child serial, and the child's step must still be right
    from agents.vec_env import SwarmVecEnv

    venv = SwarmVecEnv(n_envs=128, n_robots=8, shield="sampled", seed=3, backend="numba")
    venv.reset()
    venv.step(np.tile([0.05, 0.2], (venv.num_envs, 1)))            # the parent runs threads (if any)
    want = float(venv.world.poses.sum())
    ctx = mp.get_context("fork")
    q = ctx.Queue()
    p = ctx.Process(target=_child, args=(q,))
    p.start()
    p.join(120)
    assert p.exitcode == 0, f"the forked child died (exit code {p.exitcode})"
    blocks, got = q.get(timeout=5)
    assert got == want
    if threads._state["pid"] is not None:                          # the parent launched threads
        assert blocks == 1
