"""The shield's per-step telemetry, computed on the Python lists its infos take, agrees with those infos;
the innovation's φ is the barrier's; the env's poses view follows the step.

(These are the places the dict step was made cheaper at n = 10: the episode totals on lists instead of
numpy reductions, the log's early-out from the shield's lists, φ(x⁺) from the compiled kernel, the cached
read-only poses view.)
"""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from ccbf_marl import STATUS_NAMES, CCBFShield, backend
from ccbf_marl.barriers import or_constraint
from ccbf_marl.barriers.builtin import OrBarrier
from ccbf_marl.dynamics import Unicycle
from ccbf_marl.log import ViolationLog
from ccbf_marl.safety_filter import SafetyFilter
from envs import swarm_comm_v0

needs_numba = pytest.mark.skipif(not backend.numba_available(), reason="the numba backend needs numba")
EPS = float(np.finfo(np.float64).eps)


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_episode_summary_is_the_sum_of_the_step_infos(comm_model):
    """Random nominals that drive the swarm out of range (the shield holds the last robots back), some
    NaN and some beyond v_max, over a whole episode: every total of the summary equals what the
    per-agent infos of the steps add up to."""
    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=10, comm_model=comm_model, max_cycles=300))
    env.reset(seed=3)
    rng = np.random.default_rng(3)
    names = list(env.possible_agents)
    seen = {"robot_steps": 0, "interventions": 0, "delta": 0.0, "invalid": 0, "clipped": 0, "fallbacks": 0,
            "min_estimate": np.inf, "min_barrier": np.inf}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while env.agents:
            u = rng.uniform([0.05, -0.3], [0.15, 0.3], size=(len(names), 2))   # out, some beyond v_max
            u[rng.random(len(names)) < 0.05, 0] = np.nan           # invalid nominals: the fallback
            _, _, _, _, infos = env.step(dict(zip(names, u, strict=True)))
            for info in infos.values():
                status = STATUS_NAMES[info["shield_status"]]
                seen["robot_steps"] += 1
                seen["interventions"] += info["shield_intervened"]
                seen["delta"] += info["shield_delta_u"]
                seen["invalid"] += status == "invalid_nominal"
                seen["clipped"] += status == "clipped"
                seen["fallbacks"] += info["shield_fallback"]
                seen["min_estimate"] = min(seen["min_estimate"], info["shield_barrier_estimate"])
                seen["min_barrier"] = min(seen["min_barrier"], info["shield_barrier_true"])
    s = env.last_episode
    assert s["steps"] == 300 and seen["robot_steps"] == 3000
    assert seen["invalid"] > 0 and seen["clipped"] > 0 and seen["interventions"] > 0   # the test is not idle
    assert s["invalid_nominals"] == seen["invalid"]
    assert s["fallbacks"] == seen["fallbacks"]
    assert s["intervention_rate"] == pytest.approx(seen["interventions"] / 3000, rel=1e-12)
    assert s["mean_delta_u"] == pytest.approx(seen["delta"] / 3000, rel=1e-9)
    assert s["min_estimate"] == seen["min_estimate"] and s["min_barrier"] == seen["min_barrier"]
    # the summary's clipped counts the robots whose nominal was clipped, whatever the filter did next
    assert s["clipped"] >= seen["clipped"]
    assert env.unwrapped.clip_count == 0               # and the env only ever received in-bounds actions


def test_the_log_keeps_the_same_rows_whether_or_not_the_caller_says_what_happened():
    rng = np.random.default_rng(0)
    told, untold = ViolationLog(), ViolationLog()
    for step in range(200):
        n = 12
        status = np.where(rng.random(n) < 0.1, rng.integers(1, 5, n), 0).astype(np.int8)
        intervened = rng.random(n) < 0.1
        est, delta = rng.normal(size=n), np.where(intervened, rng.random(n), 0.0)
        violated = bool(rng.random() < 0.05)
        untold.record(0, step, 1.0, est, status, intervened, delta, violated)
        told.record(0, step, 1.0, est, status, intervened, delta, violated,
                    notable=any(status.tolist()) or any(intervened.tolist()))
    assert untold.rows > 0 and told.records() == untold.records()


@needs_numba
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_the_compiled_innovation_phi_is_the_barriers(comm_model):
    """SafetyFilter.phi, which the shield innovates with, is the barrier's own φ: compiled (the same
    formula) to the rounding on the numba backend, the barrier's call itself on numpy."""
    env = swarm_comm_v0.parallel_env(n_robots=50, comm_model=comm_model)
    env.reset(seed=1)
    b = env.barrier
    rng = np.random.default_rng(1)
    x = np.column_stack([rng.uniform(-3, 3, 500), rng.uniform(-3, 3, 500), rng.uniform(-np.pi, np.pi, 500)])
    ref = b.phi(x)
    fast = SafetyFilter(b, Unicycle(), 50, backend="numba")
    assert fast.fused
    got = fast.phi(x)
    assert got.shape == ref.shape
    np.testing.assert_allclose(got, ref, rtol=8 * EPS, atol=1e-300)
    ro = x.view()
    ro.flags.writeable = False                   # the env's poses come as a read-only view
    np.testing.assert_array_equal(fast.phi(ro), got)
    np.testing.assert_array_equal(SafetyFilter(b, Unicycle(), 50, backend="numpy").phi(x), ref)


class _ShiftedOr(OrBarrier):
    """A subclass that changes φ (and does not declare the closed form): its own φ must be used."""

    def phi(self, x):
        return super().phi(x) + 0.25


def test_a_barrier_subclass_innovates_with_its_own_phi():
    b = _ShiftedOr((0.0, 0.0), 1.0)
    x = np.random.default_rng(2).normal(size=(20, 3))
    f = SafetyFilter(b, Unicycle(), 20, backend="auto")
    assert not f.fused
    np.testing.assert_array_equal(f.phi(x), b.phi(x))
    assert not np.array_equal(f.phi(x), or_constraint((0.0, 0.0), 1.0).phi(x))


def test_the_poses_view_follows_every_step_and_never_changes_under_a_caller():
    env = swarm_comm_v0.parallel_env(n_robots=6)
    env.reset(seed=0)
    before = env.poses
    kept = before.copy()
    assert not before.flags.writeable and env.poses is before      # (one view per pose array)
    env.step({a: np.array([0.1, 0.3], dtype=np.float32) for a in env.agents})
    after = env.poses
    assert not after.flags.writeable
    assert not np.array_equal(after, kept)                           # the robots moved
    np.testing.assert_array_equal(before, kept)                      # a view kept from before did not
    env.poses = kept                                                 # assigned from outside: a new view
    np.testing.assert_array_equal(env.poses, kept)
    assert env.poses is not after


@pytest.mark.parametrize("log_all, max_rows", [(False, None), (True, None), (True, 7000), (False, 3)])
def test_the_log_keeps_every_row_it_should(log_all, max_rows):
    """The records are the rows the class docstring says, in order, up to ``max_rows``, with the rest
    counted in ``dropped``, across the columns' growth (10,000 rows with ``log_all``) and a read between
    steps; the same whether or not the caller says what happened."""
    rng = np.random.default_rng(3)
    told, untold = (ViolationLog(log_all=log_all, max_rows=max_rows) for _ in range(2))
    expected = []
    n, steps = 40, 250
    for step in range(steps):
        status = np.where(rng.random(n) < 0.05, rng.integers(1, 5, n), 0).astype(np.int8)
        intervened = rng.random(n) < 0.1
        est, delta = rng.normal(size=n), np.where(intervened, rng.random(n), 0.0)
        violated, b = bool(rng.random() < 0.05), float(rng.normal())
        for i in range(n):
            if log_all or violated or status[i] or intervened[i]:
                expected.append({"episode": 1, "step": step, "robot": i, "barrier_true": b,
                                 "barrier_estimate": est[i], "status": STATUS_NAMES[status[i]],
                                 "intervened": bool(intervened[i]), "delta_u": delta[i],
                                 "violation": violated})
        untold.record(1, step, b, est, status, intervened, delta, violated)
        told.record(1, step, b, est, status, intervened, delta, violated,
                    notable=bool(status.any() or intervened.any()))
        if step == 100:
            assert untold.records() == expected[:max_rows]
    kept = expected[:max_rows]
    for log in (told, untold):
        assert log.records() == kept
        assert log.rows == len(kept) and log.dropped == len(expected) - len(kept)
    assert len(expected) > len(kept) or max_rows is None
