"""The shield's y fields have finite bounds derived from the barrier (ShieldCore.field_bounds): the values
are those of the formula, they do not depend on the swarm size, realistic episodes stay inside them
(nothing is clipped), shielded or not, and SuperSuit's normalize_obs_v0 keeps the fields informative."""

from __future__ import annotations

import numpy as np
import pytest

from agents import SwarmVecEnv
from ccbf_marl import CCBFShield
from ccbf_marl.barriers import ConsensusBarrier, Term, or_constraint, probability_constraint
from ccbf_marl.barriers.links import GaussianLink
from ccbf_marl.dynamics import Unicycle
from ccbf_marl.shield_core import OBS_CLIP, ShieldCore
from envs import swarm_comm_v0


def test_the_boxes_are_the_ranges_widened_by_their_width():
    r = 0.5
    b = or_constraint((0.0, 0.0), r, margin=1e-6)
    lo, hi = b.consensus_box()
    assert lo.tolist() == [[-r * r]] and hi.tolist() == [[2 * r * r]]         # φ ∈ [0, r²]
    p = probability_constraint(GaussianLink(center=(0.0, 0.0), radius=1.0, p_max=0.9), q=0.2, margin=1e-6)
    a = np.log(0.1)                                                             # φ ∈ [log(1 − p_max), 0]
    lo, hi = p.consensus_box()
    np.testing.assert_allclose([lo[0, 0], hi[0, 0]], [2 * a, -a])


def test_the_bounds_do_not_depend_on_the_swarm_size():
    """One policy serves every n: the observation space is the same for 4 and 40 robots; the estimate
    column (whose range grows with n) keeps ±OBS_CLIP."""
    spaces = [CCBFShield(swarm_comm_v0.parallel_env(n_robots=n)).observation_space("robot_0")
              for n in (4, 40)]
    assert spaces[0] == spaces[1]
    d = swarm_comm_v0.parallel_env(n_robots=4).observation_space("robot_0").shape[0]
    assert spaces[0].low[d + 1] == -OBS_CLIP and spaces[0].high[d + 1] == OBS_CLIP      # the estimate
    assert spaces[0].low[d] == -0.25 and spaces[0].high[d] == 0.5                      # own y (r = 0.5)


def test_a_barrier_without_phi_range_keeps_the_wide_bounds():
    t = Term(outer=lambda c: c[..., 0], outer_grad=np.ones_like, inner=lambda x: x[:, :1] ** 2,
             inner_jac=lambda x: np.stack([2 * x[:, :1], 0 * x[:, 1:2], 0 * x[:, 2:3]], axis=-1),
             concave=True, monotone="increasing", name="free")
    b = ConsensusBarrier([t])
    assert b.consensus_box() is None
    low, high = ShieldCore(b, Unicycle(), 4, 0.05).field_bounds(2)
    assert (low == -OBS_CLIP).all() and (high == OBS_CLIP).all() and low.shape == (4,)


@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_the_spaces_carry_the_bounds_and_realistic_episodes_stay_inside(comm_model):
    """Random actions, every other step full speed straight ahead (the swarm leaves the base station
    when unshielded): with the shield and without, no field reaches its bound."""
    for mode in ("off", "sampled"):
        venv = SwarmVecEnv(16, shield=mode, n_robots=8, comm_model=comm_model, seed=0, max_cycles=200)
        low, high = venv.core.field_bounds(venv.world.neighbours)
        space = venv.observation_space
        d = space.shape[0] - low.size
        np.testing.assert_array_equal(space.low[d:], low.astype(np.float32))
        np.testing.assert_array_equal(space.high[d:], high.astype(np.float32))
        assert np.isfinite(space.low).all() and np.isfinite(space.high).all()
        y_cols = np.arange(low.size) != 1                                   # column 1 is the estimate
        assert (high - low)[y_cols].max() < 10.0                            # not ±1000
        rng = np.random.default_rng(0)
        obs = venv.reset()
        worst = 0.0
        for t in range(400):
            a = rng.uniform(venv.action_space.low, venv.action_space.high, size=(venv.num_envs, 2))
            if t % 2 == 0:
                a[:] = (0.1, 0.0)
            obs, *_ = venv.step(a)
            fields = obs[:, d:]
            assert space.contains(obs[0])
            # distance to the nearer bound, as a share of the column's width: > 0 means nothing is clipped
            share = np.minimum(fields - low, high - fields) / (high - low)
            worst = min(worst, share.min()) if t else share.min()
        assert worst > 0.0, (mode, worst)


def test_normalize_obs_keeps_the_shield_fields_informative():
    """SuperSuit's normalize_obs_v0 rescales by the Box bounds; with ±1000 the shield's columns had a std
    of 3e-4 after it (the review). With the barrier's bounds every y column varies by > 1 %."""
    ss = pytest.importorskip("supersuit")
    env = ss.normalize_obs_v0(CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, max_cycles=200)))
    obs, _ = env.reset(seed=0)
    d = swarm_comm_v0.parallel_env(n_robots=8).observation_space("robot_0").shape[0]
    rows = []
    rng = np.random.default_rng(0)
    while env.agents:
        rows.extend(o[d:] for o in obs.values())
        obs, *_ = env.step({a: np.array([0.1, rng.uniform(-1, 1)]) for a in env.agents})
    std = np.delete(np.std(np.array(rows), axis=0), 1)              # column 1 is the estimate (±1000)
    assert (std > 1e-2).all(), std
