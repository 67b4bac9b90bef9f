"""The fused shielded step of ``SwarmVecEnv`` (``agents/vec_kernels.py``) against the composed step.

Both paths run side by side from the same seed with the same actions (NaN nominals and out-of-box
actions included, across episode ends), and every output and every piece of state must be equal bit for
bit. The uncompiled loop (``backend="python"``) must give the compiled loop's bits too.
"""

from __future__ import annotations

import os

import numpy as np
import pytest

from agents import SwarmVecEnv
from envs.swarm_comm import graph_kernels
from envs.swarm_comm import shielded_kernels as vk

pytestmark = pytest.mark.skipif(not vk.HAVE_NUMBA, reason="the fused step needs numba (the fast extra)")
numba = pytest.importorskip("numba")

FIELDS = ("u", "status", "intervened", "clipped", "delta", "estimate")


def pair(n_envs=3, n_robots=8, **kw):
    fused = SwarmVecEnv(n_envs=n_envs, n_robots=n_robots, seed=0, fused=True, **kw)
    composed = SwarmVecEnv(n_envs=n_envs, n_robots=n_robots, seed=0, fused=False, **kw)
    assert fused.fused and not composed.fused
    return fused, composed


def away(venv):
    """Every robot turns away from the base station and drives at full speed (the filter must act)."""
    p, o = venv.world.poses, venv.world.base_station
    err = (np.arctan2(p[:, 1] - o[1], p[:, 0] - o[0]) - p[:, 2] + np.pi) % (2 * np.pi) - np.pi
    return np.stack([np.full(len(p), venv.world.dynamics.v_max), np.clip(3.0 * err, -1.0, 1.0)], axis=1)


def actions(venv, rng, t):
    """Driving away from the base, with noise that leaves the box, and a NaN nominal now and then (the
    filter's invalid_nominal)."""
    u = away(venv) + rng.normal(0.0, 0.5, size=(venv.num_envs, 2)) * [venv.world.dynamics.v_max, 1.0]
    if t % 7 == 3:
        u[t % venv.num_envs, t % 2] = np.nan
    return u


def plain(infos):
    return [{k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in i.items()} for i in infos]


@pytest.mark.parametrize("kw", [
    dict(shield="sampled"),
    dict(shield="off"),
    dict(shield="continuous", dt=0.02, max_cycles=300),
    dict(shield="sampled", intervention_penalty=0.5),
    dict(shield="sampled", neighbour_range=0.4, neighbours=5),
    dict(shield="sampled", n_robots=2),
    dict(shield="sampled", n_robots=64, n_envs=2),
    dict(shield="sampled", n_envs=vk.PARALLEL_MIN_ROWS // 8),                      # the threaded build
    dict(shield="sampled", n_robots=vk.RANK_MAX + 1, n_envs=3),                   # k-NN by insertion
    dict(shield="sampled", n_robots=vk.ADJ_MAX + 1, n_envs=2),                    # mix on an edge list, grid
    dict(shield="sampled", n_robots=150, n_envs=2, neighbour_range=0.3, neighbours=4),
    dict(shield="sampled", n_robots=vk.GRID_MIN + 1, n_envs=2, neighbours=5),     # k-NN by the cell grid
    dict(shield="sampled", n_robots=300, n_envs=1, neighbour_range=0.25),
], ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()))
def test_fused_step_is_the_composed_step_bit_for_bit(kw):
    kw = dict(kw)
    kw.setdefault("max_cycles", 120)
    a, b = pair(**kw)
    assert np.array_equal(a.reset(), b.reset())
    rng = np.random.default_rng(3)
    for t in range(2 * kw["max_cycles"] + 10):             # two episode ends (automatic resets)
        u = actions(a, rng, t)
        got, want = a.step(u), b.step(u)
        for x, y in zip(got[:3], want[:3], strict=True):     # observations, rewards, dones
            assert x.dtype == y.dtype and np.array_equal(x, y, equal_nan=True), t
        assert plain(got[3]) == plain(want[3])
        for f in FIELDS:
            assert np.array_equal(getattr(a.last, f), getattr(b.last, f)), (t, f)
        assert np.array_equal(a.world.poses, b.world.poses)
        assert np.array_equal(a.core.y, b.core.y)
        assert np.array_equal(a.core.consensus.phi, b.core.consensus.phi)
        assert np.array_equal(a.world.communication_edges(), b.world.communication_edges())
        assert np.array_equal(a.world.requirement_met(), b.world.requirement_met())
    assert a.shield_totals == b.shield_totals
    assert a.shield_totals["intervened"] > 0 or kw["shield"] == "off"


def compiled_and_plain(n_robots):
    """One fused step of a stepped ``SwarmVecEnv`` by the compiled and by the uncompiled loop."""
    venv = SwarmVecEnv(n_envs=2, n_robots=n_robots, seed=1)
    venv.reset()
    rng = np.random.default_rng(0)
    for t in range(5):
        venv.step(actions(venv, rng, t))
    w, c = venv.world, venv.core.consensus
    u = actions(venv, rng, 3)
    outs = []
    for backend in ("numba", "python"):
        reached = w._reached.copy()
        outs.append((vk.step(w.n_robots, w.poses, c.y.reshape(-1), c.phi.reshape(-1), w._d_goal, reached,
                             w._nb.slots, w._nb.mask, u, w.barrier.radial_params, w._advance_params, w.goal,
                             w.base_station, vk.scalars_of(venv.core, w.config), w.n_envs, venv._width,
                             backend=backend), reached))
    return outs


def assert_same(outs):
    (fast, r_fast), (slow, r_slow) = outs
    for name in vk.FusedStep.__slots__:
        assert np.array_equal(getattr(fast, name), getattr(slow, name), equal_nan=True), name
    assert np.array_equal(r_fast, r_slow)


# dense mix and rank k-NN; insertion; edge list and the grid
@pytest.mark.parametrize("n_robots", [6, vk.RANK_MAX + 6, vk.GRID_MIN + 36])
def test_python_backend_gives_the_compiled_bits(n_robots):
    assert_same(compiled_and_plain(n_robots))


@pytest.mark.parametrize(("n_envs", "n_robots", "threads"), [(5, 8, 2), (5, 8, 3), (3, 100, 2), (4, 8, 9)])
def test_threaded_build_gives_the_serial_bits(n_envs, n_robots, threads):
    """The copies split into `threads` runs (uneven splits, more runs than threads, more threads than
    copies): the same bits as the serial loop."""
    venv = SwarmVecEnv(n_envs=n_envs, n_robots=n_robots, seed=2)
    venv.reset()
    rng = np.random.default_rng(1)
    w, c = venv.world, venv.core.consensus
    for t in range(30):
        u = actions(venv, rng, t)
        outs = [vk.step(w.n_robots, w.poses, c.y.reshape(-1), c.phi.reshape(-1), w._d_goal, w._reached.copy(),
                        w._nb.slots, w._nb.mask, u, w.barrier.radial_params, w._advance_params, w.goal,
                        w.base_station, vk.scalars_of(venv.core, w.config), w.n_envs, venv._width,
                        backend=b, threads=threads) for b in ("numba", "parallel")]
        for name in vk.FusedStep.__slots__:
            assert np.array_equal(getattr(outs[0], name), getattr(outs[1], name), equal_nan=True), (t, name)
        venv.step(u)


def test_batches_from_parallel_min_rows_choose_between_the_builds(monkeypatch):
    """Below PARALLEL_MIN_ROWS the serial build runs; from it the chooser times both (each twice,
    the first call of each untimed) and then runs the faster."""
    if numba.get_num_threads() < 2:
        pytest.skip("numba has one thread here")
    monkeypatch.setattr(vk, "_CHOOSERS", {})
    for n_envs, want in ((vk.PARALLEL_MIN_ROWS // 8 - 1, {"_STEP_JIT": 6, "_STEP_PAR": 0}),
                         (vk.PARALLEL_MIN_ROWS // 8, {"_STEP_JIT": 2, "_STEP_PAR": 2})):
        calls = dict.fromkeys(want, 0)

        def counted(build, calls=calls):
            fn = getattr(vk, build)

            def run(*a):
                calls[build] += 1
                return fn(*a)
            return run

        with monkeypatch.context() as m:
            for build in calls:
                m.setattr(vk, build, counted(build))
            venv = SwarmVecEnv(n_envs=n_envs, n_robots=8, seed=0)
            venv.reset()
            for _ in range(6 if want["_STEP_PAR"] == 0 else 4):
                venv.step(np.zeros((venv.num_envs, 2)))
        assert calls == want
    chooser = vk._CHOOSERS[(vk.PARALLEL_MIN_ROWS, 8, min(vk.PARALLEL_MIN_ROWS // 8, numba.get_num_threads()))]
    assert all(np.isfinite(chooser.time))


@pytest.mark.skipif(not hasattr(os, "fork"), reason="fork only")
def test_a_fork_of_a_process_that_ran_threads_steps_serial():
    """GNU OpenMP is not fork-safe: numba terminates a forked child at its first threaded loop if the
    parent ran one. A fork child of a process that ran the threaded build steps serial, with the same
    observations as the parent's next steps."""
    if numba.get_num_threads() < 2:
        pytest.skip("numba has one thread here")
    venv = SwarmVecEnv(n_envs=vk.PARALLEL_MIN_ROWS // 8, n_robots=8, seed=0)
    venv.reset()
    for _ in range(4):                                  # the chooser's first runs include the threaded build
        venv.step(np.zeros((venv.num_envs, 2)))
    assert any(c.seen[1] for c in vk._CHOOSERS.values())
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:                                        # the child: step on, send the observations back
        try:
            obs = [venv.step(np.full((venv.num_envs, 2), 0.05))[0] for _ in range(60)]
            os.write(write, np.stack(obs).tobytes())
        finally:
            os._exit(0)
    os.close(write)
    data = b""
    while chunk := os.read(read, 1 << 20):
        data += chunk
    _, status = os.waitpid(pid, 0)
    assert os.WIFEXITED(status) and os.WEXITSTATUS(status) == 0, status
    want = np.stack([venv.step(np.full((venv.num_envs, 2), 0.05))[0] for _ in range(60)])
    assert np.array_equal(np.frombuffer(data, dtype=want.dtype).reshape(want.shape), want)


def test_step_names_a_bad_backend():
    venv = SwarmVecEnv(n_envs=2, n_robots=4, seed=0)
    venv.reset()
    w, c = venv.world, venv.core.consensus
    with pytest.raises(ValueError, match="backend must be"):
        vk.step(w.n_robots, w.poses, c.y.reshape(-1), c.phi.reshape(-1), w._d_goal, w._reached, w._nb.slots,
                w._nb.mask, np.zeros((8, 2)), w.barrier.radial_params, w._advance_params, w.goal,
                w.base_station, vk.scalars_of(venv.core, w.config), w.n_envs, venv._width, backend="gpu")


def test_a_swarm_too_unbalanced_for_the_grid_takes_the_brute_force(monkeypatch):
    """Where the grid gives up (both grids out of balance) the kernel falls back to the insertion brute
    force (the composed step to a KD-tree): forced in the uncompiled loop, which must still give the
    compiled loop's bits (the grid's slots)."""
    calls = []
    brute = graph_kernels._knn
    monkeypatch.setattr(vk, "_grid_of", lambda *a: False)
    monkeypatch.setattr(vk, "_knn_of", lambda *a: calls.append(1) or brute(*a))
    assert_same(compiled_and_plain(vk.GRID_MIN + 36))
    assert len(calls) == 2                                         # once per copy


@pytest.mark.parametrize("kw", [
    dict(comm_model="probability"),
    dict(dynamics="single_integrator"),
    dict(graph="knn_connected"),
    dict(n_robots=vk.FUSED_MAX + 1, n_envs=1),
    dict(n_robots=1),
], ids=lambda kw: ",".join(f"{k}={v}" for k, v in kw.items()))
def test_cases_outside_the_kernel_take_the_composed_step(kw):
    venv = SwarmVecEnv(**{"n_envs": 2, "seed": 0, **kw})
    assert not venv.fused
    venv.reset()
    obs, *_ = venv.step(np.zeros((venv.num_envs, 2)))
    assert np.isfinite(obs).all()


def test_fused_shield_keeps_the_requirement_where_no_shield_breaks_it():
    """Every robot drives straight away from the base station at full speed; the fused shield keeps
    B ≥ 0 in every copy at every step, the unshielded copies lose the link (the test has teeth)."""
    costs = {}
    for shield in ("sampled", "off"):
        venv = SwarmVecEnv(n_envs=8, n_robots=8, shield=shield, seed=2, max_cycles=400)
        assert venv.fused
        venv.reset()
        total = 0.0
        for _ in range(300):
            _, _, _, infos = venv.step(away(venv))
            total += sum(i["cost"] for i in infos)
            if shield == "sampled":
                assert (venv.world.barrier_values() >= 0.0).all()
        costs[shield] = total
    assert costs["sampled"] == 0.0 and costs["off"] > 0.0


def test_parameters_changed_mid_run_take_effect_as_in_the_composed_step():
    """The fused step reads the core's parameters at every step, as the composed one does."""
    a, b = pair(shield="continuous", dt=0.02, max_cycles=500)
    a.reset(), b.reset()
    rng = np.random.default_rng(4)
    for t in range(160):
        if t == 80:
            for venv in (a, b):
                venv.core.consensus.k_L, venv.core.filter.gamma = 1.0, 2.0
        u = actions(a, rng, t)
        got, want = a.step(u), b.step(u)
        assert all(np.array_equal(x, y, equal_nan=True) for x, y in zip(got[:3], want[:3], strict=True)), t
        assert np.array_equal(a.core.y, b.core.y)
