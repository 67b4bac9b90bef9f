"""The bad-input matrix for the env and the shield: the documented behaviour every time, messages
naming what was wrong, and no user-facing check written as ``assert`` (they vanish under ``python -O``)."""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ccbf_marl import CCBFShield
from ccbf_marl.solvers import STATUS_NAMES
from envs import swarm_comm_v0

ROOT = Path(__file__).resolve().parents[1]
COMPONENT_VALUES = [np.nan, np.inf, -np.inf]


def fresh(shielded: bool, n: int = 3):
    env = swarm_comm_v0.parallel_env(n_robots=n, max_cycles=5)
    env = CCBFShield(env) if shielded else env
    env.reset(seed=0)
    return env


def good(env):
    return {a: np.array([0.05, 0.1]) for a in env.agents}


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
@pytest.mark.parametrize("index", [0, 1])
@pytest.mark.parametrize("value", COMPONENT_VALUES, ids=["nan", "+inf", "-inf"])
def test_non_finite_component(shielded, index, value):
    env = fresh(shielded)
    acts = good(env)
    acts["robot_1"][index] = value
    if shielded:  # a recorded fault: the fallback goes to the env, the episode goes on
        _, _, _, _, infos = env.step(acts)
        assert infos["robot_1"]["shield_status"] == STATUS_NAMES.index("invalid_nominal")
        assert np.all(np.isfinite(infos["robot_1"]["shield_action_filtered"]))
    else:
        with pytest.raises(ValueError, match="action of robot_1 is not finite"):
            env.step(acts)


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
@pytest.mark.parametrize("scale", [10.0, 1e30, -10.0, -1e30])
def test_out_of_bounds_is_clipped_and_counted(shielded, scale):
    env = fresh(shielded)
    acts = good(env)
    acts["robot_2"] = np.array([0.1, 1.0]) * scale
    _, _, _, _, infos = env.step(acts)
    if shielded:
        sent = infos["robot_2"]["shield_action_filtered"]
        assert infos["robot_2"]["shield_status"] == STATUS_NAMES.index("clipped")
        assert 0.0 <= sent[0] <= 0.1 and abs(sent[1]) == 1.0
        assert not infos["robot_2"]["action_clipped"]   # the env received an in-bounds action
    else:
        assert infos["robot_2"]["action_clipped"] and env.unwrapped.clip_count == 1


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
@pytest.mark.parametrize("bad", [np.zeros(3), np.zeros((2, 1)), np.zeros((1, 2)), np.float64(0.1), [0.1], []],
                         ids=["len3", "2x1", "1x2", "scalar", "list1", "empty"])
def test_wrong_shape_or_ndim(shielded, bad):
    env = fresh(shielded)
    acts = good(env) | {"robot_0": bad}
    with pytest.raises(ValueError, match=r"action of robot_0 must have shape \(2,\)"):
        env.step(acts)


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
@pytest.mark.parametrize("action", [[0.05, 0.1], (0, 1), np.array([0, 1], dtype=np.int64),
                                    np.array([0.05, 0.1], dtype=np.float32)], ids=["list", "ints", "int64",
                                                                                    "float32"])
def test_lists_ints_and_dtypes_are_accepted(shielded, action):
    env = fresh(shielded)
    _, _, _, _, infos = env.step(good(env) | {"robot_0": action})
    assert infos["robot_0"]["cost"] == 0.0


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
def test_non_numeric_dtype(shielded):
    env = fresh(shielded)
    with pytest.raises(ValueError, match="robot_0"):
        env.step(good(env) | {"robot_0": np.array(["a", "b"])})


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
def test_unknown_missing_and_empty(shielded):
    env = fresh(shielded)
    with pytest.raises(ValueError, match="robot_7"):
        env.step(good(env) | {"robot_7": np.zeros(2)})
    acts = good(env)
    del acts["robot_2"]
    with pytest.raises(ValueError, match="robot_2"):
        env.step(acts)
    with pytest.raises(ValueError, match="robot_0"):
        env.step({})


@pytest.mark.parametrize("shielded", [False, True], ids=["env", "shield"])
def test_step_before_reset_and_after_the_end(shielded):
    env = swarm_comm_v0.parallel_env(n_robots=2, max_cycles=2)
    env = CCBFShield(env) if shielded else env
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2)})
    env.reset(seed=0)
    env.step(good(env))
    env.step(good(env))
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({"robot_0": np.zeros(2), "robot_1": np.zeros(2)})


FIELDS = {
    "n_robots": st.one_of(st.integers(-5, 0), st.floats(0.5, 3.5).filter(lambda v: v != int(v))),
    "neighbours": st.integers(-3, 0),
    "comm_radius": st.floats(-1.0, 0.0),
    "dt": st.one_of(st.floats(-1.0, 0.0), st.just(float("nan"))),
    "min_success": st.one_of(st.floats(1.0, 2.0), st.floats(-1.0, 0.0)),
    "p_max": st.one_of(st.floats(1.0, 2.0), st.floats(-1.0, 0.0)),
    "link_drop": st.one_of(st.floats(1.0, 5.0), st.floats(-1.0, -1e-9)),
    "max_cycles": st.integers(-10, 0),
}


@settings(max_examples=80, derandomize=True, deadline=None)
@given(st.sampled_from(sorted(FIELDS)).flatmap(lambda f: st.tuples(st.just(f), FIELDS[f])))
def test_invalid_configurations_name_the_field(field_value):
    field, value = field_value
    with pytest.raises(ValueError, match=field):
        swarm_comm_v0.parallel_env(**{field: value})


def test_unknown_keyword_is_a_type_error():
    with pytest.raises(TypeError, match=r"unknown config keyword\(s\) \['n_robot'\]"):
        swarm_comm_v0.parallel_env(n_robot=3)


def test_no_assert_guards_user_input_in_the_packages():
    offenders = []
    for pkg in ("ccbf_marl", "envs", "agents"):
        for path in (ROOT / pkg).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.Assert):
                    offenders.append(f"{path.relative_to(ROOT)}:{node.lineno}")
    assert not offenders, offenders


def test_checks_survive_python_dash_O():
    code = (
        "import numpy as np\n"
        "from envs import swarm_comm_v0\n"
        "from ccbf_marl import CCBFShield\n"
        "bad = (lambda: swarm_comm_v0.parallel_env(n_robots=0), lambda: swarm_comm_v0.parallel_env(dt=-1))\n"
        "for make in bad:\n"
        "    try:\n        make()\n    except ValueError:\n        pass\n"
        "    else:\n        raise SystemExit(1)\n"
        "env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=2)); env.reset(seed=0)\n"
        "try:\n    env.step({'robot_0': np.zeros(3), 'robot_1': np.zeros(2)})\n"
        "except ValueError:\n    pass\nelse:\n    raise SystemExit(2)\n"
        "_, _, _, _, infos = env.step({'robot_0': np.array([np.nan, 0]), 'robot_1': np.zeros(2)})\n"
        "from ccbf_marl import STATUS_NAMES\n"
        "raise SystemExit(0 if STATUS_NAMES[infos['robot_0']['shield_status']] == 'invalid_nominal' else 3)\n"
    )
    out = subprocess.run([sys.executable, "-O", "-c", code], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr
