"""The backend contract (ccbf_marl.backend): the compiled mirror computes what the numpy reference computes,
and an edit of the reference always changes the run.

* Equality: over a random matrix of configurations (sizes, comm models, dynamics, modes, faults), the
  numba and numpy backends give states within 1e-10 and identical statuses and safety verdicts at every
  step, through the dict API and through ``SwarmVecEnv``.
* E2 (review): a reference function replaced at run time, or a reference module edited on disk, makes
  ``auto`` run the reference, so the run changes; ``numba`` then refuses.
"""

from __future__ import annotations

import itertools
import os
import shutil
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

from agents.vec_env import SwarmVecEnv
from ccbf_marl import CCBFShield, CCBFWarning, ConfigError, backend, consensus
from envs import swarm_comm_v0
from envs.swarm_comm import rewards

ROOT = Path(__file__).resolve().parents[1]
TOL = 1e-10
needs_numba = pytest.mark.skipif(not backend.numba_available(), reason="the numba backend needs numba")


@pytest.fixture(autouse=True)
def _fresh_warnings():
    backend._WARNED.clear()
    yield
    backend._WARNED.clear()


def _matrix(count: int, seed: int):
    """``count`` configurations drawn (seeded) from the product of the axes the backends must agree on."""
    axes = dict(n_robots=(2, 8, 17, 70), comm_model=("disk", "probability"),
                dynamics=("unicycle", "single_integrator"), mode=("sampled", "continuous", "off"),
                faults=("none", "link_drop", "failure", "delay"))
    product = list(itertools.product(*axes.values()))
    rng = np.random.default_rng(seed)
    picks = rng.choice(len(product), size=count, replace=False)
    return [dict(zip(axes, product[i], strict=True)) for i in picks]


FAULTS = {"none": {}, "link_drop": {"link_drop": 0.2}, "failure": {"failures": {"robot_0": 20}},
          "delay": {"message_delay": 2}}


def _episode(case: dict, which: str, steps: int = 60, start: np.ndarray | None = None):
    """Per step: poses, y, statuses, the env's cost (the safety verdict) and the rewards (from ``start``,
    if given, else a seeded random start)."""
    kw = dict(n_robots=case["n_robots"], comm_model=case["comm_model"], dynamics=case["dynamics"],
              max_cycles=steps, **FAULTS[case["faults"]])
    if case["mode"] == "continuous":
        kw["dt"] = 0.02
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")     # GuaranteeWarnings of the adversarial runs (both backends alike)
        env = CCBFShield(swarm_comm_v0.parallel_env(backend=which, **kw), mode=case["mode"], gamma=2.0)
        env.reset(seed=3, options=None if start is None else {"poses": start})
        rng = np.random.default_rng(7)
        base = env.unwrapped
        lo, hi = base.dynamics.control_low, base.dynamics.control_high
        for _ in range(steps):
            # nominals beyond the box on both sides, so the filter and the clip both act
            u = rng.uniform(lo - 0.5 * (hi - lo), hi + 0.5 * (hi - lo), size=(len(env.agents), len(lo)))
            _, r, _, _, infos = env.step(dict(zip(env.agents, u, strict=True)))
            out.append((np.array(base.poses), env.core.y.copy(),
                        [infos[a]["shield_status"] for a in infos], [infos[a]["cost"] for a in infos],
                        np.array(list(r.values()))))
    return env, out


@needs_numba
@pytest.mark.parametrize("case", _matrix(14, seed=15), ids=lambda c: "-".join(map(str, c.values())))
def test_the_compiled_mirror_computes_what_the_reference_computes(case):
    fast_env, fast = _episode(case, "numba")
    ref_env, ref = _episode(case, "numpy")
    assert fast_env.backend.name == "numba" and ref_env.backend.name == "numpy"
    _check_agree(fast, ref)


def _check_agree(fast, ref):
    """Two runs' per-step records (:func:`_episode`) agree: the equality contract."""
    for t, (a, b) in enumerate(zip(fast, ref, strict=True)):
        assert np.max(np.abs(a[0] - b[0])) <= TOL, f"poses differ at step {t}"
        assert np.max(np.abs(a[1] - b[1])) <= TOL, f"consensus states differ at step {t}"
        assert a[2] == b[2], f"statuses differ at step {t}"
        assert a[3] == b[3], f"safety verdicts (cost) differ at step {t}"
        np.testing.assert_allclose(a[4], b[4], rtol=0, atol=1e-9, err_msg=f"rewards at step {t}")


@needs_numba
@pytest.mark.parametrize("comm_model", ["disk", "probability"])
def test_the_backends_agree_from_a_lattice_start(comm_model):
    """A lattice start ties every robot's neighbour distances exactly; above BRUTE_MAX the reference's KD-tree
    broke the ties as it found them and the compiled grid by index, so the graphs differed and the runs
    split (0.24 m after 150 steps at n = 100)."""
    g = np.arange(10) * 0.04 - 0.18
    x, y = np.meshgrid(g, g)
    start = np.c_[x.ravel(), y.ravel(), np.arctan2(y.ravel(), x.ravel())]
    case = dict(n_robots=100, comm_model=comm_model, dynamics="unicycle", mode="sampled", faults="none")
    fast, ref = (_episode(case, which, steps=80, start=start)[1] for which in ("numba", "numpy"))
    _check_agree(fast, ref)


@needs_numba
@pytest.mark.parametrize(("mode", "E", "n"), [("sampled", 5, 8), ("continuous", 3, 6), ("off", 4, 8),
                                               ("sampled", 2, 80)])
def test_the_vector_env_agrees_between_backends(mode, E, n):
    runs = {}
    for which in ("numba", "numpy"):
        venv = SwarmVecEnv(n_envs=E, n_robots=n, shield=mode, seed=1, backend=which,
                           max_cycles=40, **({"dt": 0.02} if mode == "continuous" else {}))
        venv.reset()
        rng = np.random.default_rng(2)
        steps = []
        for _ in range(90):                                   # through one end of episode and restart
            u = rng.uniform([-0.05, -1.5], [0.15, 1.5], size=(E * n, 2))
            obs, r, _, infos = venv.step(u)
            steps.append((venv.world.poses.copy(), venv.core.y.copy(), venv.last.status.copy(),
                          [i["cost"] for i in infos], obs, r))
        runs[which] = (venv, steps)
    assert runs["numba"][0].backend.name == "numba" and runs["numpy"][0].backend.name == "numpy"
    for t, (a, b) in enumerate(zip(runs["numba"][1], runs["numpy"][1], strict=True)):
        assert np.max(np.abs(a[0] - b[0])) <= TOL, f"poses differ at step {t}"
        assert np.max(np.abs(a[1] - b[1])) <= TOL, f"consensus states differ at step {t}"
        assert np.array_equal(a[2], b[2]), f"statuses differ at step {t}"
        assert a[3] == b[3], f"safety verdicts (cost) differ at step {t}"
        np.testing.assert_allclose(a[4], b[4], rtol=0, atol=1e-5, err_msg=f"observations at step {t}")
        np.testing.assert_allclose(a[5], b[5], rtol=0, atol=1e-5, err_msg=f"rewards at step {t}")


def _returns(**kw) -> tuple[float, np.ndarray, str]:
    from agents import GoToGoal

    env = CCBFShield(swarm_comm_v0.parallel_env(n_robots=8, max_cycles=200, **kw))
    policy = GoToGoal(env)
    total = 0.0
    obs, _ = env.reset(seed=0)
    while env.agents:
        obs, r, _, _, _ = env.step(policy.act(obs))
        total += sum(r.values())
    return total, np.array(env.unwrapped.poses), str(env.backend)


def _halved(fn):
    def half(*args, **kwargs):
        return 0.5 * fn(*args, **kwargs)
    return half


@needs_numba
def test_a_reference_replaced_at_run_time_is_what_runs(monkeypatch):
    """E2: halving the consensus weights and doubling the reward change a default run."""
    _, poses, name = _returns(backend="auto")      # (auto explicitly: CI also runs with CCBF_BACKEND=numpy)
    assert name == "numba"
    monkeypatch.setattr(consensus, "mixing_weights", _halved(consensus.mixing_weights))
    with pytest.warns(CCBFWarning, match=r"ccbf_marl\.consensus\.mixing_weights was replaced"):
        halved, halved_poses, name = _returns(backend="auto")
    assert name.startswith("numpy") and np.max(np.abs(halved_poses - poses)) > 1e-3
    orig = rewards.total

    def doubled(*args, **kwargs):
        r, reached = orig(*args, **kwargs)
        return 2.0 * r, reached

    monkeypatch.setattr(rewards, "total", doubled)
    with pytest.warns(CCBFWarning, match=r"envs\.swarm_comm\.rewards\.total was replaced"):
        both, both_poses, _ = _returns(backend="auto")
    assert np.array_equal(both_poses, halved_poses)
    assert both == pytest.approx(2.0 * halved, rel=1e-12)   # the same trajectory, every reward doubled
    with pytest.raises(ConfigError, match="compiled mirror is stale"):
        swarm_comm_v0.parallel_env(backend="numba")


@needs_numba
@pytest.mark.parametrize(("owner", "name"), [("consensus", "degrees"), ("rewards", "progress"),
                                             ("Unicycle", "clip"), ("graph", "_brute"),
                                             ("solvers", "quiet_c_stdout")])
def test_replacing_any_function_of_a_mirrored_module_makes_auto_run_numpy(monkeypatch, owner, name):
    """Not only the functions the mirror copies: a helper they call (degrees for the weights) counts too."""
    from ccbf_marl import dynamics, solvers
    from envs.swarm_comm import graph

    where = {"consensus": consensus, "rewards": rewards, "Unicycle": dynamics.Unicycle, "graph": graph,
             "solvers": solvers}[owner]
    original = getattr(where, name)

    def replaced(*args, **kwargs):
        return original(*args, **kwargs)

    monkeypatch.setattr(where, name, replaced)
    with pytest.warns(CCBFWarning, match=rf"{name} was replaced at run time"):
        assert swarm_comm_v0.parallel_env(backend="auto").backend.name == "numpy"
    with pytest.raises(ConfigError, match=rf"{name} was replaced"):
        CCBFShield(swarm_comm_v0.parallel_env(backend="numpy"), backend="numba")


@needs_numba
def test_a_reference_edited_on_disk_is_what_runs(tmp_path):
    """E2 with a real source edit: doubling ``progress()`` in a copy of the package doubles the progress
    reward of a default run, and the copy says that it runs numpy."""
    for pkg in ("ccbf_marl", "envs", "agents"):
        shutil.copytree(ROOT / pkg, tmp_path / pkg, ignore=shutil.ignore_patterns("__pycache__"))
    path = tmp_path / "envs" / "swarm_comm" / "rewards.py"
    src = path.read_text()
    assert "return coef * (d_prev - d_now)" in src
    path.write_text(src.replace("return coef * (d_prev - d_now)", "return 2.0 * coef * (d_prev - d_now)"))
    code = ("import warnings, numpy as np\n"
            "from envs import swarm_comm_v0\n"
            "with warnings.catch_warnings(record=True) as w:\n"
            "    warnings.simplefilter('always')\n"
            "    env = swarm_comm_v0.parallel_env(n_robots=4, progress_coef=1.0, arrival_bonus=0.0,"
            " effort_coef=0.0)\n"
            "env.reset(seed=0)\n"
            "_, r, *_ = env.step({a: np.array([0.1, 0.0]) for a in env.agents})\n"
            "print(env.backend); print(repr(sum(r.values())))\n"
            "print(any('rewards was edited' in str(x.message) for x in w))\n")
    env = {**os.environ, "PYTHONPATH": str(tmp_path), "CCBF_BACKEND": "auto"}
    edited = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, env=env, capture_output=True,
                            text=True, check=True).stdout.split("\n")
    env["PYTHONPATH"] = str(ROOT)
    original = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                              text=True, check=True).stdout.split("\n")
    assert edited[0].startswith("numpy") and edited[2] == "True"
    assert original[0] == "numba" and original[2] == "False"
    assert float(edited[1]) == pytest.approx(2.0 * float(original[1]), rel=1e-9)


def test_the_recorded_hashes_are_current():
    """Every reference module has the hash its mirror was written for (else: edit the mirror to match,
    run this file's equality tests, then python -m ccbf_marl.refresh_mirrors)."""
    import envs.swarm_comm  # noqa: F401  (registers the env's reference modules)

    assert backend.stale_mirrors() == []
    assert set(backend.FINGERPRINTS) == set(backend.MIRRORED)


def test_backend_names_are_checked_and_shown():
    with pytest.raises(ConfigError, match=r"backend must be one of"):
        swarm_comm_v0.parallel_env(backend="fast")
    with pytest.raises(ConfigError, match=r"backend must be one of"):
        CCBFShield(swarm_comm_v0.parallel_env(), backend="cuda")
    env = CCBFShield(swarm_comm_v0.parallel_env(backend="numpy"))
    assert "backend=numpy" in str(env) and env.core.filter.backend.name == "numpy"
    assert not env.core.filter.fused
    assert "backend=numpy" in str(SwarmVecEnv(n_envs=2, backend="numpy"))


def test_the_environment_variable_sets_the_default(monkeypatch):
    monkeypatch.setenv(backend.ENV_VAR, "numpy")
    assert swarm_comm_v0.parallel_env().backend.name == "numpy"
    if backend.numba_available():
        assert swarm_comm_v0.parallel_env(backend="numba").backend.name == "numba"   # explicit wins
    monkeypatch.setenv(backend.ENV_VAR, "gpu")
    with pytest.raises(ConfigError, match=r"CCBF_BACKEND"):
        swarm_comm_v0.parallel_env()
