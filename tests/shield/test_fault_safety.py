"""Faults the adversarial review broke the shield with: failures, noise, poses set from outside, degenerate
graphs. Judged from the true poses (``requirement_met()``), never from the shield's own estimates."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from agents import AdversarialPolicy, GoToGoal
from ccbf_marl import CCBFShield, GuaranteeWarning, or_constraint
from ccbf_marl.dynamics import Unicycle
from ccbf_marl.shield_core import ShieldCore, noise_margin
from ccbf_marl.solvers import STATUS_NAMES
from envs import swarm_comm_v0

POLICIES = {"goto": GoToGoal, "adversarial": AdversarialPolicy}


def episode(policy="adversarial", seed=0, steps=400, quiet=True, **env_kw):
    """One shielded episode; returns (requirement-broken steps, the shield)."""
    env = CCBFShield(swarm_comm_v0.parallel_env(max_cycles=steps, **env_kw))
    pol = POLICIES[policy](env)
    pol.reset(seed)
    obs, _ = env.reset(seed=seed)
    broken = 0
    with warnings.catch_warnings():
        if quiet:
            warnings.simplefilter("ignore", GuaranteeWarning)
        while env.agents:
            obs, *_ = env.step(pol.act(obs))
            broken += not env.unwrapped.requirement_met()
    return broken, env


# -- 3. failures -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("policy, seed, failures", [
    ("adversarial", 0, {"robot_3": 250}),        # the case: 149 broken steps before the hold
    ("goto", 0, {"robot_4": 350}),               # the edge robot's estimate overstated B after the repair
    ("adversarial", 1, {"robot_5": 150}),
    ("goto", 1, {"robot_5": 250}),
    ("adversarial", 0, {"robot_6": 150}),
    ("adversarial", 0, {"robot_7": 250}),
])
def test_a_failure_out_of_range_does_not_make_the_robot_in_range_leave(policy, seed, failures):
    broken, env = episode(policy, seed, steps=500, failures=failures)
    assert broken == 0
    assert env.stats.failures == 1 and env.stats.holds > 0      # the hold did the work
    live = env.core.live
    np.testing.assert_allclose(env.core.y[live].sum(), env.barrier.phi(env.unwrapped.poses)[live].sum(),
                               atol=1e-12)


@pytest.mark.parametrize("kw", [dict(message_delay=5, failures={"robot_2": 350}),
                                dict(message_delay=2, link_drop=0.3, failures={"robot_2": 250})])
def test_a_failure_with_delayed_messages_holds(kw):
    """A hold that lasted n steps reached only n/(1 + delay) hops: the robot in range let it lapse and
    drove out (34 and 122 broken steps in review). It now lasts 2n hops of 1 + delay steps each."""
    broken, env = episode("adversarial", 1, steps=400, **kw)
    assert broken == 0 and env.stats.holds > 0


def test_delays_longer_than_the_history_it_started_with_keep_the_guarantee():
    """The handshake's history held 65 steps: at delay 200 a neighbour's 200-step-old value was paired
    with the robot's own 64-step-old one (925 broken steps in review). The history grows with the age."""
    broken, env = episode("goto", 0, steps=700, message_delay=200)
    assert broken == 0
    np.testing.assert_allclose(env.core.y.sum(), env.barrier.phi(env.unwrapped.poses).sum(), atol=1e-12)


@pytest.mark.parametrize("graph", ["knn", "knn_connected"])
@pytest.mark.parametrize("failures, seed", [({"robot_5": 138, "robot_4": 154}, 3),
                                            ({"robot_2": 154, "robot_1": 156}, 4),
                                            ({"robot_0": 216, "robot_1": 246}, 4)])
def test_double_failures_that_split_the_graph_hold(failures, seed, graph):
    """These split the 3-NN graph once the failed robots fall silent: the group with the robot in range
    stopped hearing the group carrying the deficit, its holds expired and it drove out. Now a hold lasts
    until every live robot has reported a non-negative estimate (the all-clear); with
    graph="knn_connected" the live robots are also reconnected among themselves."""
    broken, _ = episode("goto", seed, steps=500, failures=failures, graph=graph)
    assert broken == 0


def test_the_last_robot_in_range_failing_is_reported_not_hidden():
    """Unrecoverable: nothing keeps a link once the only robot in range fails. The shield says so at once."""
    env = CCBFShield(swarm_comm_v0.parallel_env(max_cycles=400, failures={"robot_5": 300}))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    while env._t < 300:                                     # robot_5 fails in the env's step 300
        obs, *_ = env.step(pol.act(obs))
    d = np.hypot(*(base.poses[:, :2] - base.base_station).T)
    assert np.flatnonzero(d <= base.comm_radius).tolist() == [5]   # robot_5 is the last one in range
    with pytest.warns(GuaranteeWarning, match="requirement is broken under the shield.*robots have failed"):
        obs, _, _, _, infos = env.step(pol.act(obs))
    assert infos["robot_0"]["cost"] == 1.0 and infos["robot_5"]["failed"]
    _, _, _, _, infos = env.step(pol.act(obs))           # (warned once per episode, counted every step)
    assert infos["robot_5"]["shield_status"] == STATUS_NAMES.index("robot_failed")
    assert env.stats.violation_steps == 2


def test_the_hold_travels_one_hop_per_step_in_the_messages():
    """A chain 0-1-2-3-4: robot 0's negative estimate holds robot k from step k on, and not before
    (ShieldCore._hold: the expiry travels in the messages, one hop per step without delay)."""
    n = 5
    barrier = or_constraint((0.0, 0.0), 1.0)
    core = ShieldCore(barrier, Unicycle(), n, 0.05, hold_steps=n)
    x = np.column_stack([np.linspace(0.5, 0.9, n), np.zeros(n), np.zeros(n)])
    core.reset(x)
    core.consensus.y[0] = -1.0                                  # robot 0's estimate negative
    core.consensus.y[1:] += 1.0 / (n - 1)                       # (the sum moves with it)
    edges = np.array([[i, i + 1] for i in range(n - 1)], dtype=np.intp)
    u = np.zeros((n, 2))
    first = []
    for _ in range(n):
        core.decide(x, np.zeros((0, 2), dtype=np.intp), u)      # no links: robot 0 holds alone
        first.append(core.held.copy())
    assert first[-1].tolist() == [True, False, False, False, False]
    core.reset(x)
    core.consensus.y[0] = -1.0
    core.consensus.y[1:] += 1.0 / (n - 1)
    seen = []
    for _ in range(n):
        core.decide(x, edges, u)
        core.consensus.w = None
        seen.append(core.held.copy())
    for t, held in enumerate(seen):
        assert held.tolist() == [k <= t for k in range(n)]     # robot k holds from step k (0-based) on


# -- 4. message noise --------------------------------------------------------------------------------------
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
@pytest.mark.parametrize("policy", ["goto", "adversarial"])
@pytest.mark.parametrize("sigma", [1e-4, 1e-2])
def test_message_noise_does_not_break_the_requirement(comm_model, policy, sigma):
    """Before the noise margin, σ = 1e-4 broke the disk requirement on 191 of 400 GoToGoal steps."""
    broken, env = episode(policy, 0, comm_model=comm_model, message_noise=sigma)
    assert broken == 0
    assert env.noise_margin == pytest.approx(noise_margin(8, sigma))
    assert env.core.barrier.margin == pytest.approx(env.barrier.margin + env.noise_margin)


def test_a_subclass_keeps_its_own_barrier_on_a_noisy_channel():
    """The noise margin's copy of the barrier was the built-in parent: a subclass's own constraint was then
    replaced by the parent's (332 of 400 steps broke its barrier in review). Now it keeps its class, warned
    that no margin could be raised for it."""
    from ccbf_marl.barriers import OrBarrier

    class SmallDisc(OrBarrier):
        def phi(self, x):
            d2 = (x[:, 0] - self.center[0]) ** 2 + (x[:, 1] - self.center[1]) ** 2
            return np.maximum(0.3**2 - d2, 0.0)[:, None, None]

    env = swarm_comm_v0.parallel_env(message_noise=1e-4)
    with pytest.warns(GuaranteeWarning, match="no margin to raise"):
        shield = CCBFShield(env, barrier=SmallDisc((0.0, 0.0), 0.5))
    assert type(shield.core.barrier) is SmallDisc and shield.noise_margin == 0.0
    assert not shield.core.filter.fused


def test_the_noise_margin_keeps_the_heuristic_moving():
    """The margin costs liveness only near the boundary: at σ = 1e-4 GoToGoal still reaches the goal."""
    _, env = episode("goto", 0, message_noise=1e-4)
    assert env.stats.summary()["fallbacks"] == 0
    at_goal = np.hypot(*(env.unwrapped.poses[:, :2] - env.unwrapped.goal).T) <= 0.15
    assert at_goal.sum() >= 5


# -- 5. poses assigned mid-episode -------------------------------------------------------------------------
def _swap_last_in_range(env):
    base = env.unwrapped
    d = np.hypot(*(base.poses[:, :2] - base.base_station).T)
    inside = np.flatnonzero(d <= base.comm_radius)
    i, j = int(inside[0]), int(np.argmax(d))
    p = base.poses.copy()
    p[[i, j]] = p[[j, i]]
    base.poses = p
    return i, j


def test_poses_assigned_mid_episode_resynchronise_the_consensus():
    """Swapping the robot in range with the farthest one broke the requirement on the next step (the
    in-range robot's estimate was stale); now the estimates equal B(x) before the shield decides."""
    env = CCBFShield(swarm_comm_v0.parallel_env(max_cycles=500))
    pol = GoToGoal(env)
    obs, _ = env.reset(seed=0)
    base = env.unwrapped
    while True:
        obs, *_ = env.step(pol.act(obs))
        d = np.hypot(*(base.poses[:, :2] - base.base_station).T)
        if (d <= base.comm_radius).sum() == 1:
            break
    _swap_last_in_range(env)
    broken = 0
    for k in range(200):
        obs, *_ = env.step(pol.act(obs))
        if k == 0:
            assert env.stats.resyncs == 1
        broken += not base.requirement_met()
    assert broken == 0
    np.testing.assert_allclose(env.core.y.sum(), env.barrier.phi(base.poses).sum(), atol=1e-12)


def _shifted(seed, dx):
    """A shielded env after reset whose robots were then moved by ``dx`` along x from outside."""
    env = CCBFShield(swarm_comm_v0.parallel_env())
    env.reset(seed=seed)
    p = env.unwrapped.poses.copy()
    p[:, 0] += dx
    env.unwrapped.poses = p
    return env


def test_writing_into_the_poses_array_is_refused():
    """An in-place write bypassed pose_epoch and left the env's graph, links and requirement stale (145
    broken steps in review): the array the env hands out is read-only."""
    env = CCBFShield(swarm_comm_v0.parallel_env())
    env.reset(seed=0)
    with pytest.raises(ValueError, match="read-only"):
        env.unwrapped.poses[0, 0] = 5.0


@pytest.mark.parametrize("when", ["reset", "step", "assigned", "unpickled"])
def test_the_poses_view_cannot_be_made_writable(when):
    """Nor can its read-only flag be set back (numpy allows that on a view of a writable array), after a
    reset, a step, an assignment or unpickling (which makes arrays writable)."""
    import pickle

    env = swarm_comm_v0.parallel_env()
    env.reset(seed=0)
    if when == "step":
        env.step({a: np.array([0.05, 0.1]) for a in env.agents})
    elif when == "assigned":
        env.poses = np.asarray(env.poses) + 0.01
    elif when == "unpickled":
        env = pickle.loads(pickle.dumps(env))
    with pytest.raises(ValueError, match="WRITEABLE"):
        env.poses.flags.writeable = True
    with pytest.raises(ValueError, match="read-only"):
        env.poses[0, 0] = 5.0


@pytest.mark.parametrize("bad", [[["0.1", "0", "0"]] * 8, np.ones((8, 3), dtype=bool), np.full((8, 3), 1j)])
def test_poses_must_be_real_numbers(bad):
    env = swarm_comm_v0.parallel_env()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="poses must be numeric"):
        env.poses = bad
    with pytest.raises(ValueError, match=r"reset\(options=\{\"poses\": \.\.\.\}\) must be numeric"):
        env.reset(options={"poses": bad})


def test_resync_makes_every_estimate_the_true_barrier():
    env = _shifted(1, 0.1)
    est = env.core.resync(env.unwrapped.poses)
    np.testing.assert_allclose(est, env.unwrapped.barrier_value(), atol=1e-12)


def test_poses_assigned_outside_the_safe_set_warn_at_the_next_step():
    env = _shifted(0, 5.0)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        env.step({a: np.zeros(2) for a in env.agents})
    texts = [str(w.message) for w in caught if issubclass(w.category, GuaranteeWarning)]
    assert "assigned from outside the dynamics are outside the safe set" in texts[0]
    assert "the requirement is broken under the shield" in texts[1]


def test_reset_options_start_the_robots_where_asked():
    env = CCBFShield(swarm_comm_v0.parallel_env())
    p = np.column_stack([np.linspace(-0.2, 0.2, 8), np.zeros(8), np.zeros(8)])
    env.reset(seed=0, options={"poses": p})
    np.testing.assert_array_equal(env.unwrapped.poses, p)
    np.testing.assert_array_equal(env.core.y[:, 0, 0], env.barrier.phi(p)[:, 0, 0])   # y(0) = φ(x(0))
    with pytest.raises(ValueError, match=r"reset\(options=\{\"poses\": \.\.\.\}\) must be a finite \(8, 3\)"):
        env.reset(options={"poses": np.zeros((7, 3))})


# -- 6, 7. degenerate graphs and swarms ----------------------------------------------------------------------
@pytest.mark.parametrize("kw", [dict(n_robots=1, link_drop=0.1), dict(neighbour_range=1e-6, link_drop=0.1),
                                dict(neighbour_range=1e-6, message_delay=2),
                                dict(neighbour_range=1e-6, message_noise=1e-3),
                                dict(n_robots=2, neighbour_range=1e-6, failures={"robot_0": 5}),
                                dict(failure_rate=0.005), dict(n_robots=1, failures={"robot_0": 3})])
def test_a_graph_without_edges_does_not_crash(kw):
    for seed in range(2):
        _, env = episode("goto", seed, steps=120, **kw)
        assert env.stats.steps == 120


def test_every_robot_failing_does_not_crash():
    with pytest.warns(GuaranteeWarning, match="robots have failed"):
        broken, env = episode("goto", 0, steps=30, quiet=False, n_robots=3,
                              failures={"robot_0": 3, "robot_1": 3, "robot_2": 3})
    assert broken == 27 and not env.core.live.any()
    assert env.stats.summary()["failures"] == 3


def test_the_hold_record_of_a_step_is_what_was_sent_not_what_was_heard():
    """Delayed messages must carry the expiries as they were sent (an aliasing once stored what the robot
    heard that step in the record its neighbours read a step later)."""
    n = 3
    core = ShieldCore(or_constraint((0.0, 0.0), 1.0), Unicycle(), n, 0.05, hold_steps=n)
    x = np.column_stack([np.linspace(0.5, 0.7, n), np.zeros(n), np.zeros(n)])
    core.reset(x)
    core.consensus.y[0] = -1.0
    core.consensus.y[1:] += 0.5
    edges = np.array([[0, 1], [1, 2]], dtype=np.intp)
    values = np.zeros((2, 2, 1))
    ok = np.ones((2, 2), dtype=bool)
    before = core.hold_until.copy()
    core.decide(x, edges, np.zeros((n, 2)), delivery=(values, ok, 1))
    np.testing.assert_array_equal(core._sent_holds[-1][0], before)     # as sent: no expiry yet
    assert core.hold_until[0] > 0                                       # robot 0 set one this step
