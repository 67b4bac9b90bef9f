"""Every numeric flag of every script is checked while parsing: a value out of its range (0 or negative
counts, negative seeds, non-positive or non-finite periods and horizons, probabilities outside their
interval, unknown choices, empty lists, constraints between two flags) ends the script before any work
with argparse's exit code 2 and ``argument --flag: …`` on stderr, and writes nothing.

The issue's cases run as command lines of their own. The full table runs in one subprocess that executes
each script as ``__main__`` (``runpy``) once per command line, so the heavy imports (torch, SB3) are paid
once; each row is still its own test.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]

# where each script writes: the flags that point its outputs into the case's own directory
OUTPUTS = {
    "train": lambda d: ["--out", str(d / "ppo")],
    "evaluate": lambda d: ["--json", str(d / "eval.json")],
    "benchmark": lambda d: ["--out", str(d / "bench")],
    "reproduce_paper": lambda d: ["--out", str(d / "figs")],
    "demo": lambda d: ["--out", str(d / "demo.png")],
    "soak": lambda d: ["--json", str(d / "soak.json")],
    "bench_speed": lambda d: ["--json", str(d / "speed.json"), "--plot", str(d / "speed.png")],
    "bench_filter": lambda d: ["--json", str(d / "filter.json")],
    "fault_matrix": lambda d: ["--out", str(d / "faults")],
    "bench_libraries": lambda d: ["--markdown", str(d / "libraries.md")],
    "bench_scaleout": lambda d: ["--plot", str(d / "scaleout.png")],
    "sweep": lambda d: ["--out", str(d / "sweep")],
    "scaling": lambda d: ["--json", str(d / "scaling.json")],
}

# (script, the flags the message must name, argv): one representative bad value per flag
CASES: list[tuple[str, tuple[str, ...], tuple[str, ...]]] = [
    *(("train", (flag,), (flag, *values)) for flag, *values in [
        ("--timesteps", "0"), ("--n-robots", "0"), ("--neighbours", "-1"), ("--max-cycles", "0"),
        ("--gamma-shield", "0"), ("--k-l", "-5"), ("--intervention-penalty", "-0.1"), ("--seed", "-1"),
        ("--n-envs", "0"), ("--learning-rate", "0"), ("--n-steps", "1"), ("--batch-size", "1"),
        ("--n-epochs", "0"), ("--gamma", "0"), ("--gamma", "1.5"), ("--gae-lambda", "-0.1"),
        ("--clip-range", "nan"), ("--ent-coef", "inf"), ("--log-std-init", "nan"), ("--net-arch", "64", "0"),
        ("--net-arch",), ("--torch-threads", "0"), ("--verbose", "-1"), ("--shield", "none"),
        ("--comm-model", "wifi"), ("--store", "both"), ("--timesteps", "1e3"), ("--algo", "trpo"),
        ("--cost-penalty", "-1"), ("--cost-limit", "nan"), ("--lambda-lr", "0"), ("--policy", "resnet"),
        ("--local-ratio", "-0.5"), ("--local-ratio", "2"), ("--critic-warmup", "-1"),
        ("--lr-schedule", "cosine"), ("--residual-gate", "-0.1"), ("--residual-gate", "nan")]),
    *(("evaluate", (flag,), (flag, *values)) for flag, *values in [
        ("--n-robots", "0"), ("--neighbours", "0"), ("--episodes", "0"), ("--episodes", "-2"),
        ("--seed", "-1"), ("--max-cycles", "0"), ("--frame-every", "-3"), ("--shield", "on"),
        ("--comm-model", "x"), ("--policy", "nope")]),
    ("evaluate", ("--frame-every", "--max-cycles"), ("--render", "{dir}/x.gif", "--frame-every", "50",
                                                     "--max-cycles", "20")),
    *(("benchmark", (flag,), (flag, *values)) for flag, *values in [
        ("--n-robots", "0"), ("--seeds", "0"), ("--first-seed", "-1"), ("--episodes-per-seed", "0"),
        ("--max-cycles", "-5"), ("--dt", "0"), ("--dt", "nan"), ("--gamma", "-1"), ("--k-l", "inf"),
        ("--sweep-dts", "0.1", "-0.05"), ("--sweep-dts",), ("--sweep-seeds", "0"), ("--sweep-horizon", "0"),
        ("--sweep-horizon", "nan"), ("--shields", "off", "always"), ("--comm-models", "wifi"),
        ("--policies", "nope")]),
    ("benchmark", ("--sweep-policies",), ("--dt-sweep", "--sweep-policies", "goto", "nope")),
    ("benchmark", ("--sweep-horizon", "--sweep-dts"), ("--dt-sweep", "--sweep-horizon", "1e308",
                                                        "--sweep-dts", "1e-10")),
    *(("reproduce_paper", (flag,), (flag, *values)) for flag, *values in [
        ("--seed", "-1"), ("--n-robots", "0"), ("--dt", "0"), ("--horizon", "-1"), ("--gamma", "0"),
        ("--k-l-or", "nan"), ("--k-l-probability", "-1"), ("--q", "0"), ("--q", "1"), ("--goal-tol", "0"),
        ("--gif-steps", "0"), ("--gif-every", "0"), ("--gif-width", "0"), ("--modes", "exact"),
        ("--figures", "5"), ("--figures",), ("--fig4-policy", "random")]),
    ("reproduce_paper", ("--gif-every", "--gif-steps"), ("--gif", "--gif-every", "50", "--gif-steps", "10")),
    ("reproduce_paper", ("--n-robots", "--q"), ("--n-robots", "1", "--q", "0.7", "--figures", "3")),
    ("reproduce_paper", ("--horizon", "--dt"), ("--horizon", "1e308", "--dt", "1e-10")),
    *(("demo", (flag,), (flag, *values)) for flag, *values in [
        ("--n-robots", "0"), ("--seed", "-1"), ("--max-cycles", "0"), ("--gamma", "0"), ("--k-l", "nan"),
        ("--comm-model", "wifi")]),
    *(("soak", (flag,), (flag, *values)) for flag, *values in [
        ("--steps", "0"), ("--n-robots", "-2"), ("--link-drop", "1"), ("--link-drop", "-0.1"),
        ("--link-drop", "nan"), ("--seed", "-1"), ("--log-rows", "0"), ("--comm-model", "wifi"),
        ("--link-drop-mode", "sometimes")]),
    *(("bench_speed", (flag,), (flag, *values)) for flag, *values in [
        ("--sizes", "8", "0"), ("--large", "0"), ("--array-sizes", "0"), ("--batch", "0"),
        ("--filter-sizes", "-8"), ("--mpe", "0"), ("--ppo-envs", "0"), ("--ppo-steps", "0"),
        ("--ppo-batch", "1"), ("--ppo-epochs", "0"), ("--ppo-rounds", "0"), ("--ppo-threads", "-1"),
        ("--seconds", "0"), ("--seconds", "inf"), ("--pair-rounds", "0"), ("--seed", "-1"),
        ("--modes", "raw", "fast"), ("--large-modes", "x"), ("--sizes",)]),
    *(("bench_filter", (flag,), (flag, *values)) for flag, *values in [
        ("--sizes", "0"), ("--osqp-subset", "0"), ("--seconds", "-1"), ("--seconds", "nan"),
        ("--rounds", "0"), ("--gamma", "0"), ("--dt", "inf"), ("--seed", "-1")]),
    *(("fault_matrix", (flag,), (flag, *values)) for flag, *values in [
        ("--seeds", "0"), ("--n-robots", "1"), ("--steps", "0"), ("--fail-steps", "-1"), ("--doubles", "-1"),
        ("--noise-levels", "0"), ("--noise-levels", "nan"), ("--noise-levels", "0.05"),
        ("--first-seed", "-1"), ("--groups", "triple"), ("--graph", "complete"), ("--delays", "0")]),
    ("fault_matrix", ("--fail-steps", "--steps"),
     ("--groups", "single", "--steps", "100", "--fail-steps", "150")),
    ("fault_matrix", ("--steps",), ("--groups", "double", "--steps", "100")),
    *(("bench_libraries", (flag,), (flag, *values)) for flag, *values in [
        ("--seconds", "0"), ("--seconds", "nan"), ("--copies", "0"), ("--n-robots", "0"), ("--seed", "-1")]),
    *(("bench_scaleout", (flag,), (flag, *values)) for flag, *values in [
        ("--seeds", "0"), ("--max-cycles", "-1"), ("--rounds", "0")]),
    *(("sweep", (flag,), (flag, *values)) for flag, *values in [
        ("--seeds", "0"), ("--timesteps", "0"), ("--eval-every", "0"), ("--eval-episodes", "-1"),
        ("--n-robots", "0"), ("--cost-limit", "-1"), ("--algos", "trpo"), ("--shields", "none"),
        ("--policies", "resnet"), ("--local-ratios", "1.5"), ("--learning-rate", "0"), ("--gamma", "0"),
        ("--log-std-init", "nan"), ("--eval-seed", "-1"), ("--reference", "ppo"), ("--eval-shields", "on"),
        ("--critic-warmup", "-5"), ("--lr-schedule", "step"), ("--residual-gate", "inf")]),
    ("train", ("--critic-warmup", "--timesteps"), ("--timesteps", "1000", "--critic-warmup", "1000")),
    ("train", ("--residual-gate", "--policy"), ("--residual-gate", "0.1", "--policy", "mlp")),
    ("sweep", ("--critic-warmup", "--timesteps"), ("--quick", "--critic-warmup", "5000")),   # 4,096 steps
    *(("scaling", (flag,), (flag, *values)) for flag, *values in [
        ("--sizes", "8", "0"), ("--sizes",), ("--episodes", "0"), ("--seed", "-1"), ("--policies", "nope"),
        ("--comm-model", "wifi"), ("--shield", "on")]),
]

# the three cases, and one command line per other script, run as real command lines
CLI_CASES = [
    ("evaluate", ("--frame-every",), ("--render", "{dir}/x.gif", "--frame-every", "0", "--episodes", "1",
                                      "--max-cycles", "10")),
    ("benchmark", ("--sweep-dts",), ("--dt-sweep", "--sweep-dts", "0", "--sweep-seeds", "1")),
    ("benchmark", ("--sweep-horizon",), ("--dt-sweep", "--sweep-horizon", "-1", "--sweep-seeds", "1")),
    ("benchmark", ("--sweep-horizon", "--sweep-dts"),
     ("--dt-sweep", "--sweep-dts", "1e-300", "--sweep-seeds", "1")),
    ("train", ("--n-steps",), ("--timesteps", "64", "--n-steps", "0")),
    ("reproduce_paper", ("--horizon",), ("--horizon", "nan")),
    ("demo", ("--max-cycles",), ("--max-cycles", "0")),
    ("soak", ("--steps",), ("--steps", "-1")),
    ("fault_matrix", ("--doubles",), ("--doubles", "-3")),
    ("bench_speed", ("--pair-rounds",), ("--quick", "--pair-rounds", "0")),
    ("bench_filter", ("--rounds",), ("--quick", "--rounds", "-1")),
    ("bench_libraries", ("--copies",), ("--copies", "-2")),
    ("bench_scaleout", ("--seeds",), ("--seeds", "0")),
    ("sweep", ("--seeds",), ("--quick", "--seeds", "0")),
    ("scaling", ("--episodes",), ("--episodes", "0")),
]

# runs each case's script as __main__ in this one process; prints [{code, stdout, stderr}] as JSON
DRIVER = r"""
import contextlib, io, json, runpy, sys
sys.path.insert(0, "scripts")
results = []
for script, argv in json.loads(sys.argv[1]):
    sys.argv = [script, *argv]
    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            runpy.run_path(script, run_name="__main__")
        except SystemExit as e:
            code = e.code
        except BaseException as e:
            code, err = "raised", io.StringIO(f"{type(e).__name__}: {e}")
    results.append({"code": code, "stdout": out.getvalue(), "stderr": err.getvalue()})
print(json.dumps(results))
"""


def case_id(case) -> str:
    script, _, argv = case
    return f"{script}:{' '.join(argv).replace('{dir}/', '')}"


def command_line(case, directory: Path) -> list[str]:
    script, _, argv = case
    return [a.replace("{dir}", str(directory)) for a in argv] + OUTPUTS[script](directory)


def env() -> dict[str, str]:
    return {**os.environ, "MPLBACKEND": "Agg"}


def assert_refused(case, code, stdout: str, stderr: str, directory: Path) -> None:
    """Exit code 2, the usage and the flag(s) on stderr, nothing on stdout, nothing written."""
    script, flags, _ = case
    assert code == 2, (code, stderr[-2000:])
    error = [line for line in stderr.splitlines() if f"{script}.py: error:" in line]
    assert error and "usage:" in stderr, stderr[-2000:]
    if len(flags) == 1:
        assert f"argument {flags[0]}:" in error[-1], error[-1]
    else:
        assert all(flag in error[-1] for flag in flags), error[-1]
    assert stdout == ""
    assert not directory.exists() or not any(directory.iterdir()), sorted(directory.rglob("*"))


@pytest.fixture(scope="module")
def table(tmp_path_factory) -> dict[str, tuple[dict, Path]]:
    """Every row of ``CASES`` run by ``DRIVER`` in one subprocess: id → (result, the case's directory)."""
    base = tmp_path_factory.mktemp("flags")
    dirs = [base / f"case{k}" for k in range(len(CASES))]
    runs = [[f"scripts/{case[0]}.py", command_line(case, d)] for case, d in zip(CASES, dirs, strict=True)]
    proc = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(runs)], cwd=ROOT, env=env(),
                          capture_output=True, text=True, timeout=300, check=True)
    results = json.loads(proc.stdout.splitlines()[-1])
    return {case_id(c): (r, d) for c, r, d in zip(CASES, results, dirs, strict=True)}


@pytest.mark.parametrize("case", CASES, ids=[case_id(c) for c in CASES])
def test_a_bad_value_is_refused_while_parsing(table, case):
    result, directory = table[case_id(case)]
    assert_refused(case, result["code"], result["stdout"], result["stderr"], directory)


@pytest.mark.parametrize("case", CLI_CASES, ids=[case_id(c) for c in CLI_CASES])
def test_the_command_line_fails_fast_and_names_the_flag(tmp_path, case):
    directory = tmp_path / "out"
    proc = subprocess.run([sys.executable, f"scripts/{case[0]}.py", *command_line(case, directory)], cwd=ROOT,
                          env=env(), capture_output=True, text=True, timeout=120)
    assert_refused(case, proc.returncode, proc.stdout, proc.stderr, directory)


@pytest.fixture(scope="module")
def helps() -> dict[str, dict]:
    """``--help`` of every script, run by ``DRIVER`` in one subprocess (one interpreter start, not one
    per script)."""
    scripts = sorted(OUTPUTS)
    runs = [[f"scripts/{s}.py", ["--help"]] for s in scripts]
    proc = subprocess.run([sys.executable, "-c", DRIVER, json.dumps(runs)], cwd=ROOT, env=env(),
                          capture_output=True, text=True, timeout=300, check=True)
    return dict(zip(scripts, json.loads(proc.stdout.splitlines()[-1]), strict=True))


@pytest.mark.parametrize("script", sorted(OUTPUTS))
def test_every_scripts_help_prints(helps, script):
    """``--help`` works (a bare ``%`` in a flag's help would break argparse's formatting)."""
    result = helps[script]
    usage = result["stdout"].splitlines()[0] if result["stdout"] else ""
    assert result["code"] == 0, result["stderr"][-2000:]
    assert usage.startswith("usage:") and f"{script}.py" in usage, usage


def test_every_script_has_cases():
    scripts = {p.stem for p in (ROOT / "scripts").glob("*.py") if not p.stem.startswith("_")}
    assert scripts == set(OUTPUTS) == {c[0] for c in CASES} == {c[0] for c in CLI_CASES}
