"""Input validation across the env, the batched env and the SB3 adapter: real numbers only
(``ccbf_marl.validation.as_action_array``), no reshaping of misshapen actions, ``reset()`` before
``step()``, numpy scalars in configs and refusal of configs whose arithmetic overflows."""

from __future__ import annotations

import math
import re
from decimal import Decimal
from fractions import Fraction

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from agents import SwarmVecEnv
from ccbf_marl.backend import numba_available
from ccbf_marl.errors import ConfigError, check_int, check_nonnegative, check_open_unit, check_positive
from ccbf_marl.validation import as_action_array
from envs import swarm_comm_v0
from envs.swarm_comm.batched import BatchedSwarmComm
from envs.swarm_comm.config import SwarmCommConfig, make_config

E, N = 2, 3   # copies, robots of the batched tests: E·N = 6 slots


# -- the validator -------------------------------------------------------------------------------------------
@pytest.mark.parametrize("value", [
    np.array([0.05, 0.1]), np.array([0.05, 0.1], dtype=np.float32), np.array([0, 1], dtype=np.int64),
    np.array([0, 1], dtype=np.uint8), np.array([0.5, 1], dtype=np.float16), [0.05, 0.1], (0, 1), [0, 0.1],
    [np.float32(0.05), np.float64(0.1)], [np.int64(0), 1], np.array([0.05, 0.1], dtype=object),
    np.array([Fraction(1, 2), 1], dtype=object), [Fraction(1, 20), 0.1],
], ids=lambda v: type(v).__name__ + "-" + str(getattr(v, "dtype", "")))
def test_validator_accepts_real_numbers_as_float64(value):
    out = as_action_array(value, "u")
    assert out.dtype == np.float64 and out.shape == (2,)
    np.testing.assert_array_equal(out, [float(x) for x in np.asarray(value, dtype=object)])


def test_validator_stacks_rows_and_keeps_float64_arrays_as_they_are():
    rows = [np.array([0.1, 0.2], dtype=np.float32), np.array([0.3, 0.4])]
    out = as_action_array(rows, "u", (2, 2))
    np.testing.assert_array_equal(out, np.array(rows, dtype=np.float64))
    a = np.zeros((4, 2))
    assert as_action_array(a, "u") is a                          # no copy, as np.asarray
    assert as_action_array(np.float64(0.5), "u").shape == ()
    assert as_action_array(3, "u") == 3.0


def test_validator_does_not_check_finiteness():
    out = as_action_array([np.nan, np.inf], "u")
    assert np.isnan(out[0]) and np.isposinf(out[1])
    assert np.isnan(as_action_array(np.array([np.nan, -np.inf], dtype=object), "u")[0])


BAD = {
    "object-None": np.array([None, 0.1], dtype=object),
    "None": None,
    "list-None": [None, 0.1],
    "str-array": np.array(["0.05", "0.1"]),
    "str-list": ["0.05", 0.1],
    "str": "0.05",
    "bytes": b"0.05",
    "object-str": np.array(["0.05", 0.1], dtype=object),
    "complex": np.array([0.05 + 1j, 0.0]),
    "complex-zero-imag": np.array([0.05 + 0j, 0.0]),
    "complex-list": [0.05 + 0j, 0.0],
    "object-complex": np.array([0.05 + 0j, 0.0], dtype=object),
    "bool-array": np.array([True, False]),
    "bool-list": [True, False],
    "bool-among-floats": [True, 0.05],
    "np-bool-among-floats": [np.float64(0.05), np.bool_(True)],
    "bool-row-among-rows": [np.zeros(2), np.array([True, False])],
    "object-bool": np.array([True, 0.1], dtype=object),
    "decimal": np.array([Decimal("0.05"), 0.1], dtype=object),
    "datetime": np.array(["2020-01-01", "2020-01-02"], dtype="datetime64[D]"),
    "structured": np.zeros(2, dtype=[("v", "f8")]),
    "dict": {"v": 0.05, "w": 0.1},
}


@pytest.mark.parametrize("value", list(BAD.values()), ids=list(BAD))
def test_validator_refuses_what_is_not_a_real_number(value):
    with pytest.raises(ValueError, match=r"^u_name must be numeric: real numbers \(int or float; not bool"):
        as_action_array(value, "u_name")


@pytest.mark.parametrize("value", [
    [[0.1, 0.2], [0.1]],
    [10**400, 0.0],
    np.ma.masked_array([0.05, 0.1], mask=[True, False]),
], ids=["ragged", "int-beyond-float64", "masked"])
def test_validator_refuses_ragged_huge_and_masked(value):
    with pytest.raises(ValueError, match=r"^u_name (must be a rectangular|holds 1000|must not have masked)"):
        as_action_array(value, "u_name")


@pytest.mark.skipif(np.finfo(np.longdouble).max <= np.finfo(np.float64).max, reason="long double is float64")
def test_validator_refuses_long_doubles_beyond_float64():
    with pytest.raises(ValueError, match="beyond float64's range"):
        as_action_array(np.array([np.longdouble("1e400"), 0.0], dtype=np.longdouble), "u")


def test_validator_checks_the_shape_it_is_given():
    with pytest.raises(ValueError, match=r"^u must have shape \(2,\), got shape \(3,\)$"):
        as_action_array(np.zeros(3), "u", (2,))
    with pytest.raises(ValueError, match=r"^u must have shape \(4, 2\), got shape \(2, 4\)$"):
        as_action_array(np.zeros((2, 4)), "u", (4, 2))


# -- item 9: the env's actions -------------------------------------------------------------------------------
def _env(n=3):
    env = swarm_comm_v0.parallel_env(n_robots=n, max_cycles=5)
    env.reset(seed=0)
    return env


def _good(env):
    return {a: np.array([0.05, 0.1]) for a in env.agents}


@pytest.mark.parametrize("value", list(BAD.values()), ids=list(BAD))
def test_env_step_refuses_non_real_actions_naming_the_robot(value):
    env = _env()
    p0 = env.poses.copy()
    with pytest.raises(ValueError, match=r"swarm_comm_v0: action of robot_1 must be numeric"):
        env.step(_good(env) | {"robot_1": value})
    np.testing.assert_array_equal(env.poses, p0)
    assert env.num_moves == 0


def _hidden_in_rows():
    """Rows that the stacked fast path used to take as numbers: a masked row (its mask dropped) and bool
    rows of another library (torch), which numpy's stacking turns into 1.0/0.0."""
    torch = pytest.importorskip("torch")
    return {"masked": (np.ma.masked_array([0.05, 0.1], mask=[True, False]), "must not have masked entries"),
            "torch-bool": (torch.tensor([True, False]), "must be numeric"),
            "torch-bool-scalar": ([torch.tensor(True), 0.1], "must be numeric")}


@pytest.mark.parametrize("which", ["masked", "torch-bool", "torch-bool-scalar"])
@pytest.mark.parametrize("shielded", [False, True])
def test_a_bad_row_among_good_ones_is_refused_naming_the_robot(which, shielded):
    from ccbf_marl import CCBFShield

    value, why = _hidden_in_rows()[which]
    env = swarm_comm_v0.parallel_env(n_robots=3)
    env = CCBFShield(env) if shielded else env
    env.reset(seed=0)
    p0 = np.array(env.unwrapped.poses)
    name = "CCBFShield" if shielded else "swarm_comm_v0"
    with pytest.raises(ValueError, match=rf"{name}: action of robot_1 {why}"):
        env.step({a: np.array([0.05, 0.1]) for a in env.agents} | {"robot_1": value})
    np.testing.assert_array_equal(env.unwrapped.poses, p0)
    with pytest.raises(ValueError, match=why):           # and the validator on the stacked rows
        as_action_array([np.array([0.05, 0.1]), value], "u")


@pytest.mark.parametrize("name", ["object-None", "str-array", "complex", "bool-array", "object-str"])
def test_env_step_array_refuses_non_real_actions(name):
    env = _env()
    u = np.zeros((3, 2), dtype=BAD[name].dtype)
    u[1] = BAD[name]
    with pytest.raises(ValueError, match=r"swarm_comm_v0: step_array's actions must be numeric"):
        env.step_array(u)
    assert env.num_moves == 0


def test_env_still_accepts_object_arrays_of_numbers_and_names_shapes():
    env = _env()
    _, _, _, _, infos = env.step(_good(env) | {"robot_0": np.array([0.05, 0], dtype=object)})
    assert infos["robot_0"]["cost"] == 0.0
    with pytest.raises(ValueError, match=r"action of robot_2 must have shape \(2,\), got shape \(2, 1\)"):
        env.step(_good(env) | {"robot_2": np.zeros((2, 1))})


# -- item 8: no reshaping in the SB3 adapter and the batched env ---------------------------------------------
def _venv(backend=None, **kw):
    return SwarmVecEnv(n_envs=E, n_robots=N, max_cycles=10, seed=0, backend=backend, **kw)


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("shape", [(2, E * N), (2 * E * N,), (E * N, 2, 1), (E * N,), (E * N, 3),
                                   (1, E * N, 2)])
def test_vec_env_refuses_misshapen_actions_instead_of_reshaping(backend, shape):
    venv = _venv(_available(backend))
    venv.reset()
    p0 = venv.world.poses.copy()
    msg = rf"must have shape \({E * N}, 2\), got shape {re.escape(str(shape))}"
    with pytest.raises(ValueError, match=msg):
        venv.step(np.zeros(shape, dtype=np.float32))
    np.testing.assert_array_equal(venv.world.poses, p0)
    assert (venv.world.t == 0).all()
    venv.step(np.zeros((E * N, 2), dtype=np.float32))          # the right shape still steps
    assert (venv.world.t == 1).all()


def _available(backend: str) -> str:
    return backend if backend == "numpy" or numba_available() else "numpy"


@pytest.mark.parametrize("backend", ["numba", "numpy"])
@pytest.mark.parametrize("name", ["object-None", "str-array", "complex", "bool-array"])
def test_vec_env_refuses_non_real_actions(backend, name):
    venv = _venv(_available(backend))
    venv.reset()
    u = np.zeros((E * N, 2), dtype=BAD[name].dtype)
    u[0] = BAD[name]
    with pytest.raises(ValueError, match=r"SwarmVecEnv actions \(one row per slot: 6 slots = 2 copies × 3 "
                                         r"robots\) must be numeric"):
        venv.step(u)


@pytest.mark.parametrize("shape", [(2, E * N), (2 * E * N,), (E * N, 2, 1)])
def test_batched_step_refuses_misshapen_actions(shape):
    b = BatchedSwarmComm(E, n_robots=N)
    b.reset(seed=0)
    msg = rf"actions must have shape \({E * N}, 2\), got {re.escape(str(shape))}"
    with pytest.raises(ValueError, match=msg):
        b.step(np.zeros(shape))


@pytest.mark.parametrize("name", ["object-None", "str-array", "complex", "bool-array"])
def test_batched_step_refuses_non_real_actions(name):
    b = BatchedSwarmComm(E, n_robots=N)
    b.reset(seed=0)
    u = np.zeros((E * N, 2), dtype=BAD[name].dtype)
    u[0] = BAD[name]
    with pytest.raises(ValueError, match=r"^actions must be numeric"):
        b.step(u)
    with pytest.raises(ValueError, match=r"^poses must be numeric"):
        b.set_poses(np.array([["0", "0", "0"]] * (E * N)))


# -- item 10: reset() first ----------------------------------------------------------------------------------
@pytest.mark.parametrize("backend", ["numba", "numpy"])
def test_vec_env_step_before_reset_is_a_runtime_error(backend):
    venv = _venv(_available(backend))
    with pytest.raises(RuntimeError, match=r"SwarmVecEnv\.step\(\) called before reset\(\); call reset\(\)"):
        venv.step(np.zeros((E * N, 2)))
    with pytest.raises(RuntimeError, match=r"SwarmVecEnv\.step_wait\(\) called before reset\(\)"):
        venv.step_wait()
    venv.reset()
    with pytest.raises(RuntimeError, match=r"step_wait\(\) called without step_async\(actions\)"):
        venv.step_wait()
    venv.step(np.zeros((E * N, 2)))


def test_vec_env_set_poses_starts_an_episode_without_reset():
    venv, ref = _venv(), _venv()
    ref.reset()
    venv.set_poses(ref.world.poses)
    venv.step(np.zeros((E * N, 2)))
    assert (venv.world.t == 1).all()


@pytest.mark.parametrize("call", [
    lambda b: b.step(np.zeros((E * N, 2))), lambda b: b.observe(), lambda b: b.communication_edges(),
    lambda b: b.requirement_met(), lambda b: b.barrier_values(), lambda b: b.neighbour_slots,
    lambda b: b.neighbour_mask, lambda b: b.reset_envs(np.array([True, False])),
], ids=["step", "observe", "edges", "requirement_met", "barrier_values", "slots", "mask",
        "partial-reset_envs"])
def test_batched_methods_before_reset_are_runtime_errors(call):
    b = BatchedSwarmComm(E, n_robots=N)
    with pytest.raises(RuntimeError, match=r"BatchedSwarmComm\.\w+(\(\))? called before reset\(\)"):
        call(b)
    b.reset_envs(np.ones(E, dtype=bool))    # restarting every copy is a reset
    call(b)


def test_batched_reset_envs_needs_a_bool_mask_of_the_copies():
    b = BatchedSwarmComm(E, n_robots=N)
    b.reset(seed=0)
    for bad in (np.array([0, 1]), np.array([True]), [1, 0, 1]):
        with pytest.raises(ValueError, match=rf"which must be a \({E},\) bool mask"):
            b.reset_envs(bad)


# -- item 11: numpy numbers in configs; overflow -------------------------------------------------------------
@pytest.mark.parametrize(("field", "value", "stored"), [
    ("n_robots", np.int64(8), 8), ("n_robots", np.int32(4), 4), ("n_robots", np.uint8(3), 3),
    ("n_robots", np.array(5), 5), ("n_robots", np.float64(6.0), 6), ("neighbours", np.int64(2), 2),
    ("max_cycles", np.int64(10), 10), ("message_delay", np.int64(1), 1),
    ("comm_radius", np.float64(0.6), 0.6), ("comm_radius", np.float32(0.5), 0.5), ("comm_radius", 1, 1.0),
    ("dt", np.float32(0.05), float(np.float32(0.05))), ("v_max", np.array(0.2), 0.2),
    ("p_max", np.float32(0.75), 0.75), ("min_success", np.float64(0.2), 0.2),
    ("link_drop", np.float64(0.1), 0.1), ("margin", np.float64(1e-5), 1e-5), ("obs_clip", np.int64(5), 5.0),
    ("neighbour_range", np.float64(1.0), 1.0), ("goal", (np.float64(1.2), np.float32(0.0)), (1.2, 0.0)),
    ("goal", np.array([1.5, 0.5]), (1.5, 0.5)), ("base_station", [np.int64(0), 0], (0.0, 0.0)),
    ("failures", {"robot_0": np.int64(3)}, ((0, 3),)),
])
def test_config_accepts_numpy_numbers_and_stores_python_ones(field, value, stored):
    cfg = make_config(**{field: value})
    got = getattr(cfg, field)
    assert got == stored and type(got) is type(stored)
    if isinstance(stored, tuple) and stored and not isinstance(stored[0], tuple):
        assert all(type(v) is float for v in got)
    swarm_comm_v0.parallel_env(**{field: value}).reset(seed=0)


def test_numpy_integers_for_the_batched_env_the_vec_env_and_their_seeds():
    b = BatchedSwarmComm(np.int64(2), n_robots=np.int64(3))
    assert type(b.n_envs) is int and b.rows == 6
    b.reset(seed=np.int64(4))
    venv = SwarmVecEnv(n_envs=np.int64(2), n_robots=np.int64(3), seed=np.int64(1),
                       intervention_penalty=np.float32(0.5))
    assert venv.num_envs == 6 and type(venv.penalty) is float
    venv.reset()
    venv.seed(np.int64(7))
    venv.reset()


def test_batched_keywords_override_a_config_instead_of_being_dropped():
    b = BatchedSwarmComm(2, SwarmCommConfig(n_robots=4), dt=0.1)
    assert b.n_robots == 4 and b.dt == 0.1
    with pytest.raises(TypeError, match="config must be a SwarmCommConfig"):
        BatchedSwarmComm(2, {"n_robots": 3})


@pytest.mark.parametrize(("n_envs", "pattern"), [
    (None, "got None"), (float("nan"), "got nan"), (float("inf"), "got inf"), (2.5, "got 2.5"),
    ("4", "got '4'"), (True, "got True"), (0, "got 0"), (np.int64(0), r"got np\.int64\(0\)"),
])
def test_bad_n_envs_is_a_config_error(n_envs, pattern):
    with pytest.raises(ConfigError, match=rf"n_envs must be an integer >= 1, {pattern}"):
        SwarmVecEnv(n_envs=n_envs, n_robots=2)


@pytest.mark.parametrize("penalty", [float("inf"), float("nan"), "0.5", None, True])
def test_bad_intervention_penalty(penalty):
    with pytest.raises(ValueError, match="intervention_penalty must be a finite number >= 0"):
        SwarmVecEnv(n_envs=1, n_robots=2, intervention_penalty=penalty)


@pytest.mark.parametrize(("check", "args"), [
    (check_positive, ()), (check_nonnegative, ()), (check_open_unit, ()), (check_int, (0,)),
])
def test_error_helpers_take_numpy_numbers_and_refuse_bool_and_strings(check, args):
    value = np.float32(0.5) if check is not check_int else np.int64(3)
    out = check("x", value, *args)
    assert out == value and type(out) in (int, float)
    assert check("x", np.array(value), *args) == out           # 0-d arrays too
    for bad in (True, np.bool_(False), "0.5", b"1", 0.5 + 0j, None, [0.5]):
        with pytest.raises(ConfigError, match=r"^x must be"):
            check("x", bad, *args)


def test_error_helpers_never_raise_bare_overflow():
    with pytest.raises(ConfigError, match=r"x must be finite and > 0, got 1000"):
        check_positive("x", 10**400)
    with pytest.raises(ConfigError, match=r"x must be a finite number >= 0, got 1000"):
        check_nonnegative("x", 10**400)
    with pytest.raises(ConfigError, match=r"x must be an integer >= 1, got inf"):
        check_int("x", float("inf"), 1)
    with pytest.raises(ConfigError, match=r"x must be an integer in \[1, 9\], got 10"):
        check_int("x", 10, 1, 9)


@pytest.mark.parametrize(("kw", "pattern"), [
    (dict(comm_radius=1e308), r"comm_radius = 1e\+308: comm_radius² .* overflows float64 .* comm_radius "
                              r"must be <= 1\.341e\+154"),
    (dict(comm_radius=1e200), r"comm_radius = 1e\+200: comm_radius²"),
    (dict(comm_radius=10**400), r"comm_radius must be finite and > 0, got 1000"),
    (dict(comm_radius=1e154, n_robots=8), r"n_robots = 8, comm_radius = 1e\+154: n_robots·comm_radius²"),
    (dict(comm_radius=1e-200, start_radius=1e-201, margin=0.0), r"comm_radius = 1e-200: comm_radius² "
                                                                 r"underflows"),
    (dict(neighbour_range=1e200), r"neighbour_range = 1e\+200: neighbour_range² .* neighbour_range must "
                                  r"be <="),
    (dict(obs_clip=1e39), r"obs_clip = 1e\+39: the observations and their space are float32"),
    (dict(obs_clip=1e308), r"obs_clip = 1e\+308"),
    (dict(v_max=1e308, dt=10.0), r"v_max = 1e\+308: the action space's bounds are float32"),
    (dict(v_max=1e38, dt=1e300), r"v_max = 1e\+38, dt = 1e\+300: the distance of one step"),
    (dict(w_max=1e39), r"w_max = 1e\+39: the action space's bounds are float32"),
    (dict(w_max=1e38, dt=1e300), r"w_max = 1e\+38, dt = 1e\+300: w_max·dt"),
    (dict(dynamics="single_integrator", speed=1e39), r"speed = 1e\+39: the action space's bounds"),
    (dict(dt=1e308), r"dt = 1e\+308, max_cycles = 400: start_radius \+ max_cycles·\(one step\)"),
    (dict(dynamics="single_integrator", speed=1e38, dt=1e300), r"speed = 1e\+38, dt = 1e\+300"),
    (dict(max_cycles=10**300, v_max=1e10), r"max_cycles must be an integer in \[1, 9223372036854775807\]"),
    (dict(max_cycles=2**62, v_max=1e38, dt=1e260), r"max_cycles = 4611686018427387904: start_radius \+ "
                                                    r"max_cycles"),
    (dict(base_station=(-1e308, 0.0), goal=(1e308, 0.0), comm_model="probability"),
     r"base_station = \(-1e\+308, 0\.0\), goal = \(1e\+308, 0\.0\): the distance \|goal − base_station\|"),
    (dict(v_max=1e38, dt=1e120), r"start_radius = 0\.3, v_max = 1e\+38, dt = 1e\+120, max_cycles = 400: the "
                                  r"squared distance to the base station"),
    (dict(goal=(1.7e308, 0.0)), r"progress_coef = 10\.0, .*: the largest reward"),
    (dict(goal=(1.7e308, 0.0), progress_coef=0.0, goal_radius=1e308), r"goal = \(1\.7e\+308, 0\.0\), "
                                                                      r"goal_radius = 1e\+308: the renderer"),
    (dict(progress_coef=1e308), r"progress_coef = 1e\+308, .*: the largest reward"),
    (dict(arrival_bonus=1e308, effort_coef=1e308), r"arrival_bonus = 1e\+308, effort_coef = 1e\+308"),
    (dict(n_robots=10**400), r"n_robots must be an integer in \[1, 9223372036854775807\] \(the env keeps"),
    (dict(n_robots=2**62), r"n_robots = 4611686018427387904: the state's length"),
    (dict(neighbours=2**62), r"neighbours = 4611686018427387904: the observation's length"),
    (dict(message_delay=2**63 - 1), r"message_delay must be an integer in \[0, 9223372036854775806\]"),
    (dict(n_robots=float("inf")), r"n_robots must be an integer >= 1, got inf"),
    (dict(n_robots=float("nan")), r"n_robots must be an integer >= 1, got nan"),
    (dict(failures={"robot_0": float("inf")}), r"failures\['robot_0'\] must be an integer >= 0, got inf"),
    (dict(goal=(10**400, 0)), r"goal must be a finite \(x, y\) pair"),
    (dict(goal="12"), r"goal must be a finite \(x, y\) pair, got '12'"),
    (dict(goal=(1.0, 2.0, 3.0)), r"goal must be a finite \(x, y\) pair"),
    (dict(dt=True), r"dt must be a positive number, got True"),
    (dict(comm_radius="0.5"), r"comm_radius must be a positive number, got '0.5'"),
    (dict(margin=np.bool_(False)), r"margin must be a finite number >= 0, got np\.False_"),
    (dict(link_drop=False), r"link_drop must be a probability in \[0, 1\), got False"),
    (dict(neighbours=np.bool_(True)), r"neighbours must be an integer >= 1, got np\.True_"),
    (dict(comm_model=np.array(["disk"])), r"comm_model must be one of"),
])
def test_configs_that_overflow_or_are_not_numbers_are_config_errors(kw, pattern):
    with pytest.raises(ConfigError, match=pattern):
        swarm_comm_v0.parallel_env(**kw)


LOG10 = st.floats(-3.0, 308.0)


@settings(max_examples=150, derandomize=True, deadline=None)
@given(st.fixed_dictionaries({
    "comm_radius": LOG10, "start_frac": st.floats(0.01, 0.99), "neighbour_range": LOG10, "obs_clip": LOG10,
    "v_max": LOG10, "w_max": LOG10, "dt": st.floats(-3.0, 308.0), "goal_x": st.floats(-308.0, 308.0),
    "base_x": st.floats(-308.0, 308.0), "progress_coef": st.floats(-3.0, 308.0),
    "comm_model": st.sampled_from(["disk", "probability"]),
    "dynamics": st.sampled_from(["unicycle", "single_integrator"]),
}))
def test_every_accepted_config_steps_with_finite_numbers(d):
    """No magic caps: whatever the config accepts, the env computes with finite numbers; whatever it
    refuses is a ConfigError, never an OverflowError or a warning."""
    sign = lambda x: math.copysign(10 ** abs(x), x)  # noqa: E731
    r = 10 ** d["comm_radius"]
    kw = dict(n_robots=4, max_cycles=3, comm_model=d["comm_model"], dynamics=d["dynamics"], comm_radius=r,
              start_radius=r * d["start_frac"], neighbour_range=10 ** d["neighbour_range"],
              obs_clip=10 ** d["obs_clip"], v_max=10 ** d["v_max"], speed=10 ** d["v_max"],
              w_max=10 ** d["w_max"], dt=10 ** d["dt"], goal=(sign(d["goal_x"]), 0.0),
              base_station=(sign(d["base_x"]), 0.0), progress_coef=10 ** d["progress_coef"],
              margin=0.009 if d["comm_model"] == "disk" else 1e-6, min_success=0.01)
    try:
        env = swarm_comm_v0.parallel_env(**kw)
    except ConfigError:
        return
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(3):
        box = env.action_space("robot_0")
        obs, rew, _, _, _ = env.step({a: rng.uniform(box.low, box.high) for a in env.agents})
        assert all(np.isfinite(o).all() for o in obs.values())
        assert all(math.isfinite(v) for v in rew.values())
        assert np.isfinite(env.poses).all() and np.isfinite(env.state()).all()
        assert not math.isnan(env.barrier_value())


def test_a_tensor_that_needs_grad_is_a_value_error_not_a_runtime_error():
    torch = pytest.importorskip("torch")
    with pytest.raises(ValueError, match="u must be"):
        as_action_array(torch.zeros(2, requires_grad=True), "u")
    np.testing.assert_array_equal(as_action_array(torch.zeros(2), "u"), np.zeros(2))


@pytest.mark.parametrize("kw", [{"log_all": "no"}, {"log_all": 1}, {"max_rows": -1}, {"max_rows": 2.5}])
def test_the_log_options_are_checked(kw):
    """``log_all="no"`` is truthy and used to switch full logging on."""
    from ccbf_marl import CCBFShield
    from ccbf_marl.log import ViolationLog

    with pytest.raises(ConfigError, match=rf"{next(iter(kw))}.* must be"):
        ViolationLog(**kw)
    if "log_all" in kw:
        with pytest.raises(ConfigError, match="log_all must be True or False"):
            CCBFShield(swarm_comm_v0.parallel_env(), **kw)


def test_what_the_vec_env_cannot_honour_is_refused_not_ignored():
    """SB3's set_options was stored and ignored at reset, and a render_mode was accepted and rendered
    nothing."""
    venv = SwarmVecEnv(n_envs=E, n_robots=N, seed=0)
    venv.reset()
    venv.set_options({"poses": np.zeros((E * N, 3))})
    with pytest.raises(ValueError, match=r"SwarmVecEnv.reset takes no options.*set_poses"):
        venv.reset()
    venv.reset()                                   # (the options were dropped with the error)
    with pytest.raises(ValueError, match="BatchedSwarmComm does not render"):
        SwarmVecEnv(n_envs=E, n_robots=N, render_mode="rgb_array")


@pytest.mark.parametrize("where", ["setter", "reset", "batched"])
def test_poses_beyond_the_position_limit_are_refused(where):
    """Finite but huge positions (1e200) made the squared distances overflow: the numpy k-NN then listed a
    robot as its own neighbour, and the backends' observations differed."""
    from envs.swarm_comm.config import POSE_LIMIT

    p = np.zeros((4, 3))
    p[:, 1] = [0.0, 0.1, 0.2, 0.3]
    p[0, 0] = 1e200
    match = r"holds a position coordinate of 1e\+200 m: positions must be within ±" + re.escape(
        f"{POSE_LIMIT:g}")
    if where == "batched":
        world = BatchedSwarmComm(1, n_robots=4)
        with pytest.raises(ValueError, match=match):
            world.set_poses(p)
        return
    env = swarm_comm_v0.parallel_env(n_robots=4)
    env.reset(seed=0)
    with pytest.raises(ValueError, match=match):
        if where == "setter":
            env.poses = p
        else:
            env.reset(options={"poses": p})
    p[0, 0] = POSE_LIMIT                      # the limit itself is accepted, and the graph stays sound
    env.poses = p
    own = np.arange(4)[:, None] == env.neighbour_slots
    assert not (own & env.neighbour_mask).any()          # nobody is its own (real) neighbour
