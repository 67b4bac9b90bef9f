"""Speed of the per-robot safety filter: the closed form, vectorised over robots, vs a per-robot OSQP loop.

Inputs are realistic active-filter cases: unicycles scattered within 0.45 m of the base station of
``or_constraint((0, 0), 0.5)``, consensus values whose estimates ``Φ(n·w_i)`` lie in ``[0, 0.02]`` (near
the boundary of the safe set, where the filter acts), and random nominal actions in the unicycle box.

* ``closed/sampled`` and ``closed/continuous``: one call of ``ccbf_marl.safety_filter.SafetyFilter`` for
  all n robots (sanitising, the solve, the re-verification and the statuses included; ``φ(x)`` passed in,
  as the shield does).
* ``osqp/loop``: the continuous-mode QP of eq. (16), ``min ‖u − k‖²`` s.t. ``a·u ≥ b``, u in its box,
  as one persistent ``osqp.OSQP`` problem per robot (2 variables, 3 constraint rows), updated with
  ``update(q, l, Ax)`` and solved with ``solve(raise_error=False)`` robot after robot (only the update and
  solve calls are timed; the rows ``a, b`` are computed beforehand). At large n it is timed on a subset
  and extrapolated linearly (marked ``*``).

The continuous closed form and OSQP are checked against each other in the same run (max ``|Δu|``).
The sampled mode has no QP (its condition is exact in closed form), so it has no OSQP counterpart; its
ratio is quoted against the same OSQP loop. Times are the median over rounds of the mean per call.

    python scripts/bench_filter.py              # n = 8, 1000, 100000; about 30 s
    python scripts/bench_filter.py --quick      # a few seconds, rougher figures
    python scripts/bench_filter.py --json outputs/bench_filter.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, fields
from pathlib import Path

import numpy as np
import osqp
import scipy.sparse as sp
from _common import field_type, nonneg_int, positive_float, positive_int

from ccbf_marl import GuaranteeWarning, Unicycle, or_constraint
from ccbf_marl.safety_filter import SafetyFilter
from ccbf_marl.solvers import quiet_c_stdout

# Targets of issue 3.
TARGET_RATE = 10e6        # robot-solves/s at n ≥ 1000
TARGET_SMALL_US = 10.0    # µs for a whole n = 8 call
TARGET_RATIO = 300.0      # × the per-robot OSQP loop


@dataclass
class Args:
    """Command-line arguments of the benchmark."""

    sizes: list[int] = field(default_factory=lambda: [8, 1000, 100000])
    """swarm sizes n to measure"""
    osqp_subset: int = 2000
    """the OSQP loop runs on at most this many robots; larger n are extrapolated from it"""
    seconds: float = 0.3
    """wall-clock budget of one timing round"""
    rounds: int = 5
    """timing rounds per measurement (the median is reported)"""
    gamma: float = 5.0
    """γ of the filter"""
    dt: float = 0.05
    """control period (s)"""
    seed: int = 0
    """seed of the random inputs"""
    quick: bool = False
    """fast, rough run: at most 0.03 s rounds, 3 rounds and an OSQP subset of 300 robots"""
    json: str = ""
    """if set, write the figures to this JSON file"""


TYPES = {"sizes": positive_int, "osqp_subset": positive_int, "seconds": positive_float,
         "rounds": positive_int, "gamma": positive_float, "dt": positive_float, "seed": nonneg_int}


def parse_args(argv: list[str] | None = None) -> Args:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    for f in fields(Args):
        flag = f"--{f.name.replace('_', '-')}"
        default = f.default_factory() if callable(f.default_factory) else f.default
        if isinstance(default, bool):
            p.add_argument(flag, action="store_true", help=f"{f.name}")
        elif isinstance(default, list):
            p.add_argument(flag, type=field_type(f.name, default, TYPES), nargs="+", default=default,
                           help=f"(default: {default})")
        else:
            p.add_argument(flag, type=field_type(f.name, default, TYPES), default=default,
                           help=f"(default: {default})")
    args = Args(**vars(p.parse_args(argv)))
    if args.quick:
        # smaller explicit values still win
        args.seconds, args.rounds = min(args.seconds, 0.03), min(args.rounds, 3)
        args.osqp_subset = min(args.osqp_subset, 300)
    return args


# -- inputs ------------------------------------------------------------------------------------------
BARRIER = or_constraint((0.0, 0.0), 0.5)
MODEL = Unicycle()


def make_inputs(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Poses within 0.45 m of the base, consensus values with estimates in [0, 0.02], nominal actions."""
    r = 0.45 * np.sqrt(rng.uniform(size=n))
    ang = rng.uniform(0.0, 2.0 * np.pi, n)
    x = np.stack([r * np.cos(ang), r * np.sin(ang), rng.uniform(-np.pi, np.pi, n)], axis=1)
    est = rng.uniform(0.0, 0.02, n)
    w = ((est + BARRIER.margin) / n)[:, None, None]           # Φ(n·w) = n·w − ε = est
    u = rng.uniform(MODEL.control_low, MODEL.control_high, size=(n, 2))
    return x, w, u


# -- timing ------------------------------------------------------------------------------------------
# untimed calls before timing: numba's compile or cache load, and warm caches
WARMUP_CALLS = 5


def time_per_call(fn: Callable[[], object], seconds: float, rounds: int) -> float:
    """Median over ``rounds`` of the mean wall time (s) of ``fn()``, each round about ``seconds`` long,
    after ``WARMUP_CALLS`` untimed calls."""
    for _ in range(WARMUP_CALLS):
        fn()
    t0 = time.perf_counter()
    fn()
    once = max(time.perf_counter() - t0, 1e-7)
    reps = max(1, int(seconds / once))
    per = []
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(reps):
            fn()
        per.append((time.perf_counter() - t0) / reps)
    return float(np.median(per))


class OSQPLoop:
    """One persistent 2-variable OSQP problem per robot: ``min ½‖u‖² − k·u`` s.t. ``a·u ≥ b``, box."""

    def __init__(self, a: np.ndarray, b: np.ndarray, k: np.ndarray, eps: float = 1e-10) -> None:
        self.lo, self.hi = MODEL.control_low, MODEL.control_high
        self.a, self.b, self.k = a, b, k
        P = sp.identity(2, format="csc")
        # rows: 0 = a·u ≥ b, 1 = u_0 box, 2 = u_1 box; explicit zeros kept so a = 0 can be updated later
        indices = np.array([0, 1, 0, 2])
        indptr = np.array([0, 2, 4])
        self.probs = []
        with quiet_c_stdout():
            for i in range(len(b)):
                A = sp.csc_matrix((self._ax(i), indices, indptr), shape=(3, 2))
                prob = osqp.OSQP()
                prob.setup(P, -k[i], A, self._l(i), np.array([np.inf, self.hi[0], self.hi[1]]),
                           eps_abs=eps, eps_rel=eps, polishing=True, max_iter=20000, verbose=False)
                self.probs.append(prob)

    def _ax(self, i: int) -> np.ndarray:
        return np.array([self.a[i, 0], 1.0, self.a[i, 1], 1.0])

    def _l(self, i: int) -> np.ndarray:
        return np.array([self.b[i], self.lo[0], self.lo[1]])

    def solve_all(self) -> tuple[np.ndarray, np.ndarray]:
        """Update and solve every robot's problem; returns ``u (n, 2)`` and OSQP's solved flags."""
        n = len(self.probs)
        u = np.empty((n, 2))
        solved = np.empty(n, dtype=bool)
        with quiet_c_stdout():                              # OSQP 1.x prints a line per solve
            for i, prob in enumerate(self.probs):
                prob.update(q=-self.k[i], l=self._l(i), Ax=self._ax(i))
                res = prob.solve(raise_error=False)
                u[i] = res.x
                solved[i] = res.info.status_val == osqp.SolverStatus.OSQP_SOLVED
        return u, solved


def bench_size(args: Args, n: int, rng: np.random.Generator) -> tuple[list[dict], dict]:
    x, w, u_nom = make_inputs(rng, n)
    phi = BARRIER.phi(x)
    rows = []
    with warnings.catch_warnings():
        # continuous mode at n·γ·dt ≥ 1 warns that the guarantee is void; here only its speed matters
        warnings.simplefilter("ignore", GuaranteeWarning)
        filters = {mode: SafetyFilter(BARRIER, MODEL, n, gamma=args.gamma, dt=args.dt, mode=mode)
                   for mode in ("sampled", "continuous")}
    results = {}
    for mode, filt in filters.items():
        results[mode] = filt(x, w, u_nom, phi=phi)
        t = time_per_call(lambda filt=filt: filt(x, w, u_nom, phi=phi), args.seconds, args.rounds)
        rows.append({"n": n, "solver": f"closed/{mode}", "seconds_per_call": t, "extrapolated": False})

    # the continuous QP's rows, exactly as SafetyFilter builds them
    a_x, b = BARRIER.continuous_rows(x, w, args.gamma, n)
    A = np.einsum("id,idc->ic", a_x, MODEL.g(x))
    m = min(n, args.osqp_subset)
    loop = OSQPLoop(A[:m], b[:m], u_nom[:m])
    u_osqp, solved = loop.solve_all()
    t_sub = time_per_call(loop.solve_all, args.seconds, max(1, args.rounds // 2))
    rows.append({"n": n, "solver": "osqp/loop", "seconds_per_call": t_sub * n / m, "extrapolated": m < n,
                 "timed_robots": m})

    cont = results["continuous"]
    both = solved & (cont.status[:m] == 0)
    agreement = {
        "n": n,
        "compared_robots": int(m),
        "osqp_solved": int(solved.sum()),
        "closed_form_ok": int((cont.status[:m] == 0).sum()),
        "max_abs_du": float(np.max(np.abs(u_osqp[both] - cont.u[:m][both]))) if both.any() else float("nan"),
        "continuous_interventions": int(cont.intervened.sum()),
        "sampled_interventions": int(results["sampled"].intervened.sum()),
    }
    osqp_t = rows[-1]["seconds_per_call"]
    for r in rows:
        r["us_per_call"] = r["seconds_per_call"] * 1e6
        r["ns_per_robot"] = r["seconds_per_call"] / n * 1e9
        r["robot_solves_per_s"] = n / r["seconds_per_call"]
        r["ratio_vs_osqp"] = osqp_t / r["seconds_per_call"]
    return rows, agreement


def targets(rows: list[dict]) -> list[dict]:
    """Issue 3's targets, judged on the closed-form rows (both modes)."""
    out = []
    for r in rows:
        if not r["solver"].startswith("closed/"):
            continue
        if r["n"] >= 1000:
            out.append({"target": f"≥ 10 M robot-solves/s, n = {r['n']}, {r['solver']}",
                        "value": f"{r['robot_solves_per_s'] / 1e6:.1f} M/s",
                        "met": r["robot_solves_per_s"] >= TARGET_RATE})
        if r["n"] == 8:
            out.append({"target": f"≤ 10 µs per n = 8 call, {r['solver']}",
                        "value": f"{r['us_per_call']:.1f} µs", "met": r["us_per_call"] <= TARGET_SMALL_US})
        out.append({"target": f"≥ 300× the OSQP loop, n = {r['n']}, {r['solver']}",
                    "value": f"{r['ratio_vs_osqp']:.0f}×", "met": r["ratio_vs_osqp"] >= TARGET_RATIO})
    return out


def main(argv: list[str] | None = None) -> dict:
    args = parse_args(argv)
    rng = np.random.default_rng(args.seed)
    rows, agreements = [], []
    for n in args.sizes:
        r, a = bench_size(args, n, rng)
        rows += r
        agreements.append(a)

    print(f"{'n':>8}  {'mode/solver':<18}{'µs per call':>14}{'ns per robot':>14}{'robot-solves/s':>16}"
          f"{'vs OSQP loop':>14}")
    for r in rows:
        mark = "*" if r["extrapolated"] else " "
        print(f"{r['n']:>8}  {r['solver']:<18}{r['us_per_call']:>13,.1f}{mark}{r['ns_per_robot']:>14,.1f}"
              f"{r['robot_solves_per_s']:>16,.0f}{r['ratio_vs_osqp']:>13,.1f}x")
    extrapolated = sorted({(r["n"], r["timed_robots"]) for r in rows if r["extrapolated"]})
    for n, m in extrapolated:
        print(f"* n = {n}: the OSQP loop was timed on {m} robots and extrapolated linearly to {n}")
    print("\nclosed form (continuous) vs OSQP on the same problems:")
    for a in agreements:
        print(f"  n = {a['n']:>6}: {a['compared_robots']} robots compared, max |Δu| = {a['max_abs_du']:.2e} "
              f"(OSQP solved {a['osqp_solved']}, closed form ok {a['closed_form_ok']}; filter active on "
              f"{a['continuous_interventions']} (continuous) / {a['sampled_interventions']} (sampled) "
              "robots)")
    tg = targets(rows)
    print("\ntargets (issue 3):")
    for t in tg:
        print(f"  {'met    ' if t['met'] else 'NOT MET'}  {t['target']}: {t['value']}")
    record = {"args": asdict(args), "rows": rows, "agreement": agreements, "targets": tg,
              "numpy": np.__version__, "osqp": osqp.__version__}
    if args.json:
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(record, indent=2) + "\n")
        print(f"\nwrote {path}")
    return record


if __name__ == "__main__":
    main(sys.argv[1:])
