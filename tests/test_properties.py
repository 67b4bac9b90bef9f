"""Property-based tests (hypothesis): the filter as a pure function, and env + shield as a state machine.

Profiles: the default is derandomised and small (CI); ``HYPOTHESIS_PROFILE=thorough`` runs many more
examples with fresh randomness.
"""

from __future__ import annotations

import os
import warnings

import numpy as np
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from ccbf_marl import CCBFShield, GuaranteeWarning, Unicycle, or_constraint, probability_constraint
from ccbf_marl.backend import numba_available
from ccbf_marl.barriers import GaussianLink
from ccbf_marl.safety_filter import SafetyFilter
from ccbf_marl.solvers import INFEASIBLE, INVALID_NOMINAL
from envs import swarm_comm_v0

settings.register_profile("ci", max_examples=60, derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("thorough", max_examples=2000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "ci"))

OR = or_constraint((0.0, 0.0), 0.5)
PROB = probability_constraint(GaussianLink((0.0, 0.0), 0.5, 0.9), 0.1)
finite = st.floats(-1.0, 1.0, allow_nan=False)
any_float = st.one_of(st.floats(allow_nan=True, allow_infinity=True), finite)


@st.composite
def filter_problems(draw):
    n = draw(st.integers(1, 12))
    barrier = draw(st.sampled_from([OR, PROB]))
    pos = draw(arrays(np.float64, (n, 3), elements=st.floats(-0.8, 0.8)))
    est = draw(arrays(np.float64, (n,), elements=st.floats(-0.01, 0.05)))
    c = est + barrier.margin if barrier is OR else np.log(1 - barrier.q - barrier.margin - est)
    u = draw(arrays(np.float64, (n, 2), elements=any_float))
    dt = draw(st.sampled_from([0.01, 0.05, 0.3]))
    fused = draw(st.booleans())
    return barrier, pos, (c / n)[:, None, None], u, dt, fused


def _backend(fused: bool) -> str:
    return "numba" if fused and numba_available() else "numpy"


@given(filter_problems())
def test_filter_satisfies_its_condition_or_says_why(problem):
    barrier, x, w, u, dt, fused = problem
    f = SafetyFilter(barrier, Unicycle(), len(x), dt=dt, backend=_backend(fused))
    res = f(x, w, u)
    assert np.all(np.isfinite(res.u))
    assert not Unicycle().clip(res.u)[1].any()
    holds = f.condition_holds(x, w, res.u)
    explained = (res.status == INFEASIBLE) | (res.status == INVALID_NOMINAL)
    assert np.all(holds | explained)
    # an infeasible verdict only where even stopping violates the condition (estimate < 0)
    assert np.all(res.estimate[res.status == INFEASIBLE] < 1e-9)


@given(filter_problems())
def test_filter_is_idempotent_and_keeps_safe_nominals(problem):
    barrier, x, w, u, dt, fused = problem
    f = SafetyFilter(barrier, Unicycle(), len(x), dt=dt, backend=_backend(fused))
    first = f(x, w, u)
    second = f(x, w, first.u)
    ok = first.status != INFEASIBLE
    np.testing.assert_array_equal(second.u[ok], first.u[ok])
    clean = Unicycle().clip(np.nan_to_num(u))[0]
    safe = f.condition_holds(x, w, clean) & np.all(np.isfinite(u), axis=1)
    np.testing.assert_array_equal(f(x, w, clean).u[safe], clean[safe])


class ShieldedSwarm(RuleBasedStateMachine):
    """Random interleavings of resets, good, bad and adversarial actions, drops and failures."""

    @initialize(seed=st.integers(0, 2**16), comm=st.sampled_from(["disk", "probability"]),
                drop=st.sampled_from([0.0, 0.3]), fail=st.booleans())
    def build(self, seed, comm, drop, fail):
        kw = {"link_drop": drop}
        if fail:
            kw["failures"] = {"robot_2": 15}
        self.env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=5, comm_model=comm, max_cycles=40, **kw))
        self.obs, _ = self.env.reset(seed=seed)
        self.rng = np.random.default_rng(seed)

    def _step(self, actions):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", GuaranteeWarning)   # a failure may leave estimates < 0: counted
            self.obs, _, _, _, self.infos = self.env.step(actions)

    @precondition(lambda self: bool(self.env.agents))
    @rule()
    def valid(self):
        self._step({a: self.rng.uniform([0, -1], [0.1, 1]) for a in self.env.agents})

    @precondition(lambda self: bool(self.env.agents))
    @rule(value=st.sampled_from([np.nan, np.inf, -np.inf, 1e30, -1e30, 10.0]), index=st.integers(0, 1))
    def invalid(self, value, index):
        acts = {a: np.array([0.05, 0.0]) for a in self.env.agents}
        acts["robot_1"][index] = value
        self._step(acts)

    @precondition(lambda self: bool(self.env.agents))
    @rule()
    def adversarial(self):
        acts = {}
        for a, o in self.obs.items():
            acts[a] = np.array([0.1, np.clip(3 * np.arctan2(-o[5], -o[4]), -1, 1)])
        self._step(acts)

    @rule(seed=st.integers(0, 100))
    def reset(self, seed):
        self.obs, _ = self.env.reset(seed=seed)

    @invariant()
    def consistent(self):
        env = self.env
        assert set(env.agents) <= set(env.possible_agents)
        for a, o in self.obs.items():
            assert env.observation_space(a).contains(o)
        live = env.core.live
        y, phi = env.core.y[live].sum(), env.barrier.phi(env.unwrapped.poses)[live].sum()
        assert abs(y - phi) <= 1e-12 * (1 + abs(phi))
        if not (~live).any() and hasattr(self, "infos"):
            assert all(i["cost"] == 0.0 for i in self.infos.values())   # B ≥ 0 ⇒ requirement met
            for i in self.infos.values():
                f = i["shield_action_filtered"]
                assert np.all(np.isfinite(f)) and 0 <= f[0] <= 0.1 and abs(f[1]) <= 1


_THOROUGH = os.environ.get("HYPOTHESIS_PROFILE") == "thorough"
ShieldedSwarm.TestCase.settings = settings(max_examples=300 if _THOROUGH else 15, stateful_step_count=30,
                                           deadline=None, derandomize=not _THOROUGH)
TestShieldedSwarm = ShieldedSwarm.TestCase
