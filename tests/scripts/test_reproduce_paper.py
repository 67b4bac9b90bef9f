"""Smoke tests of ``scripts/reproduce_paper.py`` on short settings, with the paper's claims asserted from
its JSON: one robot in range at the end and the others at the destination (Figs. 2 and 4), and the bound
``min_i Φ(n·y_i) ≤ B(x)`` of Theorem 2 at every step (Fig. 3)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
SCRIPT = ROOT / "scripts" / "reproduce_paper.py"
PNG = b"\x89PNG\r\n\x1a\n"
FILES = {"2": "fig2_or_constraint.png", "3": "fig3_probability_estimates.png", "4": "fig4_unicycles.png"}


def run(*argv: str, check: bool = True, timeout: float = 120) -> subprocess.CompletedProcess:
    env = {**os.environ, "MPLBACKEND": "Agg"}
    return subprocess.run([sys.executable, str(SCRIPT), *argv], capture_output=True, text=True, cwd=ROOT,
                          env=env, timeout=timeout, check=check)


@pytest.fixture(scope="module")
def short(tmp_path_factory):
    """dt = 0.02 s, 25 s per figure, both modes (about 10 s in all)."""
    out = tmp_path_factory.mktemp("figs")
    proc = run("--dt", "0.02", "--horizon", "25", "--out", str(out))
    return out, proc, json.loads((out / "reproduce_paper.json").read_text())


def test_every_check_passes_and_is_printed(short):
    out, proc, record = short
    assert proc.returncode == 0 and record["all_passed"]
    checks = record["checks"]
    modes = ("continuous", "sampled")
    assert {(c["figure"], c["mode"]) for c in checks} == {(f, m) for f in "234" for m in modes}
    assert all(c["passed"] for c in checks)
    assert proc.stdout.count("PASS  ") == len(checks) and "FAIL" not in proc.stdout
    for fig, name in FILES.items():
        assert (out / name).read_bytes()[:8] == PNG, fig


@pytest.mark.parametrize("fig", ["2", "4"])
def test_one_robot_stays_in_range_the_others_reach_the_destination(short, fig):
    _, _, record = short
    for mode, run_ in record["figures"][fig]["runs"].items():
        par = run_["parameters"]
        p = np.array(run_["final_positions"])
        d_base = np.linalg.norm(p - np.array(par["base_station o"]), axis=1)
        d_goal = np.linalg.norm(p - np.array(par["destination"]), axis=1)
        assert np.sum(d_base <= par["r (comm_radius)"]) == 1, mode
        assert np.sum(d_goal <= par["destination radius"]) == len(p) - 1, mode
        assert run_["fallbacks"] == 0, mode
    if fig == "4":
        par = record["figures"]["4"]["runs"]["continuous"]["parameters"]
        assert (par["n_robots"], par["neighbours (k-NN graph)"], par["dynamics"]) == (8, 3, "unicycle")
        assert par["u_v range"] == [0.0, 0.1] and par["u_w range"] == [-1.0, 1.0]


def test_theorem2_bound_holds_at_every_step(short):
    _, _, record = short
    bound = [c for c in record["checks"] if c["figure"] == "3" and "Theorem 2" in c["check"]]
    assert len(bound) == 2 and all(c["passed"] for c in bound)
    assert {c["mode"] for c in record["checks"] if "Theorem 1" in c["check"]} == {"continuous", "sampled"}
    par = record["figures"]["3"]["runs"]["sampled"]["parameters"]
    assert (par["gamma"], par["k_L"], par["q"], par["comm_model"]) == (5.0, 20.0, 0.1, "probability")
    assert "p(x)" in par and len(par["start positions"]) == 8


def test_open_parameters_are_printed(short):
    _, proc, _ = short
    for key in ("start: uniform in the disc", "r (comm_radius): 0.5", "p(x): 0.9·exp", "dt: 0.02",
                "k_u: 1.0", "policy: TransferGoToGoal"):
        assert key in proc.stdout, key


def test_a_failing_check_gives_a_nonzero_exit(tmp_path):
    """3 s is too short for anyone to reach the destination: the Fig. 2 check fails and says so."""
    proc = run("--figures", "2", "--modes", "sampled", "--horizon", "3", "--dt", "0.05",
               "--out", str(tmp_path), check=False)
    assert proc.returncode == 1
    assert "FAIL  [sampled] Fig. 2: the other 7 robots within 0.15 m of the destination" in proc.stdout


def test_gif_is_small_and_animated(tmp_path):
    from PIL import Image

    run("--figures", "4", "--modes", "sampled", "--horizon", "3", "--dt", "0.05", "--gif",
        "--gif-steps", "40", "--gif-every", "8", "--gif-width", "200", "--out", str(tmp_path), check=False)
    path = tmp_path / "shield_vs_noshield.gif"
    with Image.open(path) as im:
        assert im.n_frames == 6 and im.size[0] == 400
    assert path.stat().st_size < 3e6


# -- the checks can fail: break the method where each check looks, and that check fails ----------------
def _checks(monkeypatch, fig: str, mode: str, *patches) -> dict[str, bool]:
    sys.path.insert(0, str(ROOT / "scripts"))
    try:
        import reproduce_paper as rp
    finally:
        sys.path.remove(str(ROOT / "scripts"))
    for obj, name, value in patches:
        monkeypatch.setattr(obj, name, value)
    args = rp.Args(dt=0.02, horizon=25.0, modes=[mode], figures=[fig])
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")             # the patched reference runs on numpy, and says so
        sim = rp.simulate(args, fig, mode)
    return {name.split(": ", 1)[1]: ok for name, ok, _ in rp.checks_for(args, fig, mode, sim)}


def test_the_checks_pass_unbroken(monkeypatch):
    assert all(_checks(monkeypatch, "4", "continuous").values())


def test_a_broken_sum_fails_the_sum_check(monkeypatch):
    from ccbf_marl import consensus

    def leaky(y, edges, eps):                       # one end of every link receives 1 % less than sent
        flat = y.reshape(y.shape[0], -1)
        flow = eps[:, None] * (flat[edges[:, 1]] - flat[edges[:, 0]])
        return consensus.apply_flows(flat, edges, flow, -0.99 * flow).reshape(y.shape)

    real = consensus.ConsensusFilter.mix

    def mix(self, edges, edge_mask=None):
        w = real(self, edges, edge_mask)
        self.w = leaky(self.y, np.asarray(edges, dtype=np.intp).reshape(-1, 2),
                       consensus.mixing_weights(np.asarray(edges, dtype=np.intp).reshape(-1, 2),
                                                self.y.shape[0], self.k_L, self.dt))
        return self.w if w is not None else w

    got = _checks(monkeypatch, "4", "sampled", (consensus.ConsensusFilter, "mix", mix))
    assert got["Σ_i y_i = Σ_i φ_i at every step"] is False


def test_a_flipped_gradient_sign_fails_the_qp_replay(monkeypatch):
    from ccbf_marl.barriers.core import ConsensusBarrier

    real = ConsensusBarrier.continuous_rows

    def flipped(self, x, y, gamma, n=None):          # a sign error in eq. (16)'s row a_i·ẋ ≥ b_i
        a, b = real(self, x, y, gamma, n)
        return -a, b

    got = _checks(monkeypatch, "2", "continuous", (ConsensusBarrier, "continuous_rows", flipped))
    assert got["eq. (16) replayed by an independent closed form"] is False


def test_steering_toward_k_instead_of_z_fails_the_anchor_check(monkeypatch):
    import agents.heuristic as heuristic
    from ccbf_marl import transfer

    def no_transfer(x, k, a, b, k_w, v_max, w_max):  # eq. (29) dropped: z = k (GoToGoal's steering)
        return transfer.transfer_control(x, k, np.zeros_like(a), np.zeros_like(b), k_w, v_max, w_max)

    got = _checks(monkeypatch, "4", "continuous", (heuristic, "transfer_control", no_transfer))
    anchor = "the robot in range ends within 0.001 m of the boundary point nearest the destination"
    assert got[anchor] is False
