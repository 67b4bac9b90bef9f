"""Wall time of the benchmark matrix serial and on a local Ray with 1 and 2 workers, in one run.

Each setting runs ``scripts/benchmark.py`` as its own process, as a user would (Ray's start-up included),
on the same matrix; the rows of every Ray run are checked equal to the serial ones (timings aside).

    python scripts/bench_scaleout.py                       # the default matrix, ~3 min on 2 cores
    python scripts/bench_scaleout.py --seeds 30 --plot docs/figures/scaleout.png   # the README's, ~6 min

The target of the Ray issue: 2 workers ≥ 1.6× faster than serial on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import _common  # noqa: F401  (first: it puts this checkout on sys.path)
from _common import positive_int

ROOT = Path(__file__).resolve().parents[1]
TARGET_TWO_WORKERS = 1.6


def run(out: Path, seeds: int, max_cycles: int, ray_cpus: int | None) -> tuple[float, list[dict], dict]:
    cmd = [sys.executable, "scripts/benchmark.py", "--seeds", str(seeds), "--max-cycles", str(max_cycles),
           "--no-plots", "--no-progress", "--out", str(out)]
    if ray_cpus is not None:
        cmd += ["--ray", "--ray-cpus", str(ray_cpus)]
    start = time.perf_counter()
    proc = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True)
    wall = time.perf_counter() - start
    if proc.returncode != 0:
        raise SystemExit(f"{' '.join(cmd)} failed:\n{proc.stderr[-3000:]}")
    data = json.loads((out / "benchmark.json").read_text())
    rows, config = data["rows"], data["config"]
    speed = sum(r["steps_per_s"]["mean"] for r in rows) / len(rows)
    info = {"start_seconds": (config["ray"] or {}).get("start_seconds", 0.0), "mean_steps_per_s": speed}
    return wall, [{k: v for k, v in r.items() if k != "steps_per_s"} for r in rows], info


def plot(walls: dict[str, float], path: Path) -> None:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(5.0, 3.4))
    ax = fig.subplots()
    labels = list(walls)
    ax.bar(labels, [walls[k] for k in labels], color=["0.55", "tab:blue", "tab:blue"])
    for i, k in enumerate(labels):
        ax.text(i, walls[k], f"{walls[k]:.0f} s", ha="center", va="bottom", fontsize=9)
    ax.set_ylabel("wall time of the matrix [s]")
    ax.set_title("scripts/benchmark.py on a 2-core machine", fontsize=10)
    ax.grid(axis="y", alpha=0.3)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=positive_int, default=10, help="seeds per cell (default 10, as benchmark)")
    p.add_argument("--max-cycles", type=positive_int, default=400, help="steps per episode (default 400)")
    p.add_argument("--plot", type=Path, help="write the bar chart here (PNG)")
    args = p.parse_args(argv)
    walls, infos = {}, {}
    with tempfile.TemporaryDirectory() as tmp:
        walls["serial"], serial_rows, infos["serial"] = run(Path(tmp) / "serial", args.seeds,
                                                            args.max_cycles, None)
        for cpus in (1, 2):
            name = f"Ray, {cpus} worker{'s' * (cpus > 1)}"
            wall, rows, infos[name] = run(Path(tmp) / f"ray{cpus}", args.seeds, args.max_cycles, cpus)
            if rows != serial_rows:
                raise SystemExit(f"the rows on Ray with {cpus} worker(s) differ from the serial ones")
            walls[name] = wall
    speedup = walls["serial"] / walls["Ray, 2 workers"]
    print("| run | wall time | × serial | Ray's start-up | env steps/s per cell (mean) |")
    print("|---|---:|---:|---:|---:|")
    for k, v in walls.items():
        i = infos[k]
        print(f"| {k} | {v:.1f} s | {walls['serial'] / v:.2f} | {i['start_seconds']:.1f} s | "
              f"{i['mean_steps_per_s']:,.0f} |")
    met = "met" if speedup >= TARGET_TWO_WORKERS else "NOT met"
    print(f"2 workers / serial: {speedup:.2f}× (target ≥ {TARGET_TWO_WORKERS}×: {met}); rows equal")
    if args.plot:
        plot(walls, args.plot)
    return {"walls": walls, "speedup": speedup}


if __name__ == "__main__":
    main()
