"""The filter's acceptance check is exact to rounding, and fast paths run only for the barrier they copy.

Regressions of the adversarial review: (1) a slack of ``1e-12·(1 + |lhs| + |rhs|)`` accepted actions whose
condition failed by up to 1e-12, which near ``B = 0`` is larger than the barrier values themselves, so
with a small margin the last robot in range drove out; (2) a subclass of a built-in barrier inherited the
built-in's compiled kernel and closed form and had the parent's constraint enforced instead of its own.
"""

from __future__ import annotations

import copy
import pickle

import numpy as np
import pytest

from ccbf_marl import BarrierError, CCBFWarning, ConfigError, Unicycle, or_constraint, probability_constraint
from ccbf_marl.barriers import GaussianLink, OrBarrier
from ccbf_marl.kernels import HAVE_NUMBA
from ccbf_marl.safety_filter import SafetyFilter
from envs import swarm_comm_v0

from .util import swarm_near

FUSED = [False, True] if HAVE_NUMBA else [False]


def _edge_case(barrier, n, inside, excess, v_nom=0.1):
    """One robot ``inside`` (in φ units) of the disc edge, facing out at speed ``v_nom``, whose estimate
    ``n·w − ε`` is ``excess``; the other robots far outside, with estimates 0."""
    r = barrier.radius
    x = np.tile([5.0, 5.0, 0.0], (n, 1))
    x[0] = [np.sqrt(r * r - inside), 0.0, 0.0]              # heading +x: straight out of the disc
    w = np.full((n, 1, 1), barrier.margin / n)
    w[0] = (barrier.margin + excess) / n
    u = np.tile([v_nom, 0.0], (n, 1))
    return x, w, u


@pytest.mark.parametrize("fused", FUSED)
def test_an_action_that_fails_the_condition_by_a_tiny_amount_is_refused(fused):
    """The issue's one-call case at a margin the arithmetic honours: φ ≈ 1e-14 inside, estimate 1e-15
    above 0. Driving out breaks the condition by ≈ n·φ = 8e-14, which the old slack (≈ 1e-12) accepted."""
    n = 8
    barrier = or_constraint((0.0, 0.0), 0.5, margin=1e-12)
    x, w, u = _edge_case(barrier, n, inside=1e-14, excess=1e-15)
    f = SafetyFilter(barrier, Unicycle(), n, gamma=5.0, dt=0.05, backend=("numba" if fused else "numpy"))
    assert f.fused == fused
    res = f(x, w, u)
    assert res.u[0, 0] < 1e-9                               # stopped (it may creep along the edge)
    assert res.status[0] == 0 and f.condition_holds(x, w, res.u)[0]
    nxt = Unicycle().step(x, res.u, 0.05)
    assert barrier.phi(nxt)[0, 0, 0] > 0.0                  # still inside


@pytest.mark.parametrize("fused", FUSED)
def test_the_fallback_is_admissible_exactly_when_the_estimate_is_non_negative(fused):
    n = 8
    barrier = or_constraint((0.0, 0.0), 0.5, margin=1e-12)
    f = SafetyFilter(barrier, Unicycle(), n, gamma=5.0, dt=0.05, backend=("numba" if fused else "numpy"))
    for excess, status in ((0.0, 0), (1e-20, 0), (-1e-20, 2)):   # ok, ok, infeasible
        x, w, u = _edge_case(barrier, n, inside=1e-14, excess=excess)
        res = f(x, w, u)
        assert res.status[0] == status, (excess, res.status[0])
        assert res.u[0, 0] == 0.0 or status == 0


@pytest.mark.parametrize("kw", [dict(margin=0.0), dict(margin=1e-16), dict(margin=1e-14, n_robots=64),
                                dict(margin=0.0, comm_model="probability")])
def test_margins_the_arithmetic_cannot_honour_are_refused_naming_the_smallest(kw):
    with pytest.raises(ConfigError, match=r"margin = .* is below the smallest .* Use margin >= \d"):
        swarm_comm_v0.parallel_env(**kw)


def test_the_shield_refuses_a_user_barrier_with_too_small_a_margin():
    with pytest.raises(ConfigError, match="margin >= "):
        SafetyFilter(or_constraint((0.0, 0.0), 0.5, margin=0.0), Unicycle(), 8)
    with pytest.raises(ConfigError, match="margin >= "):
        SafetyFilter(probability_constraint(GaussianLink((0, 0), 0.5, 0.9), 0.1, margin=0.0), Unicycle(), 8)
    SafetyFilter(or_constraint((0.0, 0.0), 0.5, margin=0.0), Unicycle(), 8, mode="off")   # nothing enforced


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_the_smallest_margin_holds_against_the_adversary(comm_model):
    """At exactly the smallest margin the error names, the adversarial policy never breaks the requirement
    (judged from the true poses)."""
    from agents import AdversarialPolicy
    from ccbf_marl import CCBFShield

    barrier = swarm_comm_v0.parallel_env(comm_model=comm_model).barrier
    low = barrier.min_margin(8)
    env = CCBFShield(swarm_comm_v0.parallel_env(margin=low, max_cycles=1500, comm_model=comm_model))
    obs, _ = env.reset(seed=0)
    policy = AdversarialPolicy(env)
    broken = 0
    while env.agents:
        obs, *_ = env.step(policy.act(obs))
        broken += not env.unwrapped.requirement_met()
    assert broken == 0


class SmallerDisc(OrBarrier):
    """A user's subclass that changes φ (a disc of 0.8 r) and inherits everything else."""

    def phi(self, x):
        d2 = (x[:, 0] - self.center[0]) ** 2 + (x[:, 1] - self.center[1]) ** 2
        return np.maximum((0.8 * self.radius) ** 2 - d2, 0.0)[:, None, None]


def test_a_subclass_does_not_inherit_the_closed_form():
    sub = SmallerDisc((0.0, 0.0), 0.5)
    assert or_constraint((0.0, 0.0), 0.5).has_closed_form
    assert not sub.has_closed_form
    assert not SafetyFilter(sub, Unicycle(), 8).fused


def test_a_subclass_that_changes_phi_gets_its_own_constraint():
    """On the old code the subclass took the parent's compiled kernel: answers that differ from the
    general filter's and violate the subclass's own condition."""
    n = 200
    sub = SmallerDisc((0.0, 0.0), 0.5)
    rng = np.random.default_rng(0)
    x = swarm_near(rng, n, (0.0, 0.0), radius=0.45)
    w = sub.phi(x) * rng.uniform(0.0, 1.2, (n, 1, 1)) + sub.margin / n    # every estimate ≥ 0
    u = rng.uniform([0.0, -1.0], [0.1, 1.0], (n, 2))
    default = SafetyFilter(sub, Unicycle(), n, backend="numba" if HAVE_NUMBA else "numpy")
    general = SafetyFilter(sub, Unicycle(), n, backend="numpy")
    a, b = default(x, w, u), general(x, w, u)
    np.testing.assert_array_equal(a.u, b.u)
    assert default.condition_holds(x, w, a.u).all()
    parent = SafetyFilter(OrBarrier((0.0, 0.0), 0.5), Unicycle(), n, backend="numpy")(x, w, u)
    assert (np.abs(parent.u - a.u).max(axis=1) > 1e-9).sum() > 10     # the two constraints differ here


class LyingDisc(SmallerDisc):
    """Changes φ and still declares the parent's closed form."""

    CLOSED_FORM = True


def test_a_class_that_declares_the_closed_form_with_other_formulas_is_refused():
    with pytest.raises(BarrierError, match=r"declares its closed form.*differ from the compiled kernel"):
        SafetyFilter(LyingDisc((0.0, 0.0), 0.5), Unicycle(), 8)


@pytest.mark.skipif(not HAVE_NUMBA, reason="the compiled kernel needs numba")
@pytest.mark.parametrize("mode", ["sampled", "continuous"])
@pytest.mark.parametrize("in_place", [False, True])
def test_the_kernel_is_dropped_when_the_barrier_no_longer_matches_it(mode, in_place):
    """Parameters changed behind the kernel's back (the disc's centre moved 0.2 m in the kernel's copy;
    the built-ins refuse that, a user's own class may not): the next call notices, warns and runs the
    general filter on the barrier's own formulas."""
    n = 300
    barrier = OrBarrier((0.0, 0.0), 0.5)
    rng = np.random.default_rng(1)
    x = swarm_near(rng, n, (0.0, 0.0), radius=0.5)
    w = (barrier.margin + rng.uniform(0.0, 1e-3, (n, 1, 1))) / n      # estimates near 0: the filter binds
    u = rng.uniform([0.0, -1.0], [0.1, 1.0], (n, 2))
    dt = 0.05 if mode == "sampled" else 1e-4
    f = SafetyFilter(barrier, Unicycle(), n, mode=mode, dt=dt, backend="numba")
    assert f.fused
    right = f(x, w, u)
    if in_place:   # a writable array (a class of the user's may keep one), checked, then changed in place
        object.__setattr__(barrier, "radial_params", barrier.radial_params.copy())
        np.testing.assert_array_equal(f(x, w, u).u, right.u)      # the same bytes: still the kernel
        assert f.fused
        barrier.radial_params["ox"] += 0.2
    else:          # another array bound in its place
        moved = barrier.radial_params.copy()
        moved["ox"] += 0.2
        object.__setattr__(barrier, "radial_params", moved)
    with pytest.warns(CCBFWarning, match="no longer match its phi and outer"):
        res = f(x, w, u)
    assert not f.fused
    np.testing.assert_allclose(res.u, right.u, atol=1e-9)  # the general filter on the true barrier
    wrong = SafetyFilter(OrBarrier((0.2, 0.0), 0.5), Unicycle(), n, mode=mode, dt=dt)(x, w, u)
    assert (np.abs(wrong.u - res.u).max(axis=1) > 1e-9).sum() > 0  # the stale kernel would have differed


def test_the_kernels_formulas_match_both_built_in_barriers():
    from ccbf_marl.backend import formulas_match
    link = GaussianLink((1.0, 2.0), 0.7, 0.8)
    for b in (or_constraint((0.3, -0.2), 0.5, 1e-6), probability_constraint(link, 0.2)):
        assert formulas_match(b.radial_params, b.phi, b.outer)
        assert not formulas_match(b.radial_params, SmallerDisc((0.3, -0.2), 0.5).phi, b.outer)


def test_the_built_in_barriers_parameters_cannot_change_after_construction():
    """φ, Φ, the closed forms and the kernel's radial_params all derive from them (a writable centre let
    the kernel and the barrier object disagree in review)."""
    b = or_constraint((0.0, 0.0), 0.5)
    for name, value in (("radius", 0.3), ("margin", 1e-3), ("center", np.zeros(2))):
        with pytest.raises(AttributeError, match=f"OrBarrier.{name} cannot be changed"):
            setattr(b, name, value)
    for arr in (b.center, b.radial_params):
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = 1.0
    p = probability_constraint(GaussianLink((0.0, 0.0), 0.5, 0.9), 0.1)
    with pytest.raises(AttributeError, match="cannot be changed"):
        p.q = 0.5


@pytest.mark.parametrize("make", [lambda: or_constraint((0.3, -0.2), 0.5),
                                  lambda: probability_constraint(GaussianLink((0.3, -0.2), 0.5, 0.9), 0.1)])
@pytest.mark.parametrize("copy_by", ["none", "pickle", "deepcopy"])
def test_the_built_in_barriers_arrays_cannot_be_made_writable(make, copy_by):
    """The kernel reads ``radial_params`` and the numpy formulas ``center``: an edit of either in place would
    split the compiled and the numpy filter silently (an unpickled barrier, e.g. in a SubprocVecEnv worker,
    had writable arrays, and a read-only flag can be flipped back). Neither the flag nor the values move,
    and a copy filters exactly as the original."""
    original = make()
    b = {"none": lambda: original, "pickle": lambda: pickle.loads(pickle.dumps(original)),
         "deepcopy": lambda: copy.deepcopy(original)}[copy_by]()
    for arr in (b.center, b.radial_params):
        with pytest.raises(ValueError, match="WRITEABLE"):
            arr.flags.writeable = True
        with pytest.raises(ValueError, match="read-only"):
            arr[0] = arr[0]
    np.testing.assert_array_equal(b.center, original.center)
    assert b.radial_params.tobytes() == original.radial_params.tobytes()
    n = 40
    rng = np.random.default_rng(3)
    x = swarm_near(rng, n, (0.3, -0.2), radius=0.5)
    w = (original.phi(x) + rng.uniform(-1e-3, 1e-3, (n, 1, 1))).mean(axis=0, keepdims=True).repeat(n, axis=0)
    u = rng.uniform([0.0, -1.0], [0.1, 1.0], (n, 2))
    backends = ("numpy", "numba") if HAVE_NUMBA else ("numpy",)
    results = [SafetyFilter(bb, Unicycle(), n, backend=be)(x, w, u)
               for bb in (original, b) for be in backends]
    for r in results[1:]:
        np.testing.assert_allclose(r.u, results[0].u, atol=1e-10)
        np.testing.assert_array_equal(r.status, results[0].status)


@pytest.mark.parametrize("backend", ["numpy", "numba"])
def test_a_tiny_change_of_the_action_still_counts_as_an_intervention(backend):
    """‖Δu‖ squared underflowed to 0 in the numpy filter for a change below ~1e-154, which then reported no
    intervention where the compiled filter (|Δv|) did: both report it, with its size."""
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("needs numba")
    barrier = or_constraint((0.0, 0.0), 0.5)
    x = np.array([[0.45, 0.0, 0.0]])
    z = barrier.phi(x) - 1.0                      # a negative estimate: only the fallback (v = 0) is safe
    res = SafetyFilter(barrier, Unicycle(), 8, backend=backend)(x, z, np.array([[1e-170, 0.5]]))
    assert res.u[0, 0] == 0.0 and res.intervened[0] and res.delta[0] == 1e-170


@pytest.mark.parametrize("backend", ["numpy", "numba"])
@pytest.mark.parametrize("mode", ["sampled", "continuous", "off"])
@pytest.mark.parametrize("n", [6, 600])   # (600: the compiled loop on numba's threads, which cannot raise)
@pytest.mark.parametrize("bad", ["nan heading", "inf position", "nan value"])
def test_a_non_finite_state_or_value_is_refused_naming_the_robot(backend, mode, n, bad):
    """The filter took them: the compiled kernel reported ``ok`` for a NaN heading and numpy
    ``infeasible``, without an error on either (a NaN nominal gets the fallback; a NaN state cannot)."""
    if backend == "numba" and not HAVE_NUMBA:
        pytest.skip("needs numba")
    barrier = or_constraint((0.0, 0.0), 0.5)
    rng = np.random.default_rng(2)
    x = swarm_near(rng, n, (0.0, 0.0), radius=0.4)
    z = np.repeat(barrier.phi(x).mean(axis=0, keepdims=True), n, axis=0)
    u = rng.uniform([0.0, -1.0], [0.1, 1.0], (n, 2))
    robot = n - 2
    if bad == "nan heading":
        x[robot, 2] = np.nan
    elif bad == "inf position":
        x[robot, 0] = np.inf
    else:
        z[robot] = np.nan
    f = SafetyFilter(barrier, Unicycle(), n, mode=mode, dt=0.05 if mode != "continuous" else 1e-4,
                     backend=backend)
    with pytest.raises(ValueError, match=rf"SafetyFilter: robot {robot}'s state x = .* must be finite"):
        f(x, z, u)
