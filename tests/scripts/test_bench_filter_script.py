"""Smoke test of ``scripts/bench_filter.py``: it prints its table, writes its JSON, and the closed form
agrees with the per-robot OSQP loop on the same problems."""

from __future__ import annotations

import json
import math

from .test_demo_script import ROOT, run_script

SCRIPT = ROOT / "scripts" / "bench_filter.py"


def test_bench_filter_quick_run_agrees_with_osqp(tmp_path):
    path = tmp_path / "bench.json"
    proc = run_script(SCRIPT, "--quick", "--sizes", "8", "400", "--osqp-subset", "150", "--seconds", "0.005",
                      "--json", str(path))

    record = json.loads(path.read_text())
    solvers = {(r["n"], r["solver"]) for r in record["rows"]}
    assert solvers == {(n, s) for n in (8, 400) for s in ("closed/sampled", "closed/continuous", "osqp/loop")}
    for r in record["rows"]:
        assert r["seconds_per_call"] > 0 and math.isfinite(r["robot_solves_per_s"])
        assert math.isclose(r["ns_per_robot"], r["seconds_per_call"] / r["n"] * 1e9)
    osqp_400 = next(r for r in record["rows"] if r["n"] == 400 and r["solver"] == "osqp/loop")
    assert osqp_400["extrapolated"] and osqp_400["timed_robots"] == 150

    for a in record["agreement"]:
        assert a["compared_robots"] == min(a["n"], 150)
        assert a["osqp_solved"] == a["closed_form_ok"] == a["compared_robots"]
        assert a["max_abs_du"] < 1e-7
    # the inputs put the filter to work (otherwise the agreement check would be empty of content)
    big = next(a for a in record["agreement"] if a["n"] == 400)
    assert big["sampled_interventions"] > 0 and big["continuous_interventions"] > 0

    assert {t["met"] for t in record["targets"]} <= {True, False}
    assert any("≤ 10 µs" in t["target"] for t in record["targets"])
    assert "n = 400: the OSQP loop was timed on 150 robots" in proc.stdout
    assert "max |Δu|" in proc.stdout
