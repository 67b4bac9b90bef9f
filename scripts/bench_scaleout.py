"""Wall time of the benchmark matrix serial and on a local Ray with 1 and 2 workers, in one run.

Each setting runs ``scripts/benchmark.py`` as its own process, as a user would (Ray's start-up included),
on the same matrix; the rows of every Ray run are checked equal to the serial ones (timings aside).

This machine's speed drifts by up to 2× between minutes (``bench_speed.py`` says the same), more than the
ratio being measured. ``--rounds R`` runs the three settings R times, each round in a rotated order, and
reports every round's ratio and their median; the table shows each setting's median wall time.

    python scripts/bench_scaleout.py                       # the default matrix, one round, ~3 min
    python scripts/bench_scaleout.py --seeds 30 --rounds 3 --plot docs/figures/scaleout.png   # ~22 min

The target of the Ray issue: 2 workers ≥ 1.6× faster than serial on this 2-core machine.
"""

from __future__ import annotations

import argparse
import json
import statistics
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


SETTINGS = {"serial": None, "Ray, 1 worker": 1, "Ray, 2 workers": 2}


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=positive_int, default=10, help="seeds per cell (default 10, as benchmark)")
    p.add_argument("--max-cycles", type=positive_int, default=400, help="steps per episode (default 400)")
    p.add_argument("--rounds", type=positive_int, default=1,
                   help="run the settings this many times, in rotated orders; the median counts (default 1)")
    p.add_argument("--plot", type=Path, help="write the bar chart here (PNG)")
    args = p.parse_args(argv)
    names = list(SETTINGS)
    walls: dict[str, list[float]] = {k: [] for k in names}
    infos: dict[str, list[dict]] = {k: [] for k in names}
    with tempfile.TemporaryDirectory() as tmp:
        serial_rows = None
        for r in range(args.rounds):
            for name in names[r % 3:] + names[:r % 3]:
                wall, rows, info = run(Path(tmp) / f"{r}-{SETTINGS[name]}", args.seeds, args.max_cycles,
                                       SETTINGS[name])
                serial_rows = rows if serial_rows is None else serial_rows
                if rows != serial_rows:
                    raise SystemExit(f"the rows of {name} (round {r + 1}) differ from the serial ones")
                walls[name].append(wall)
                infos[name].append(info)
    ratios = [s / t for s, t in zip(walls["serial"], walls["Ray, 2 workers"], strict=True)]
    speedup = statistics.median(ratios)
    median = {k: statistics.median(v) for k, v in walls.items()}
    print("| run | wall time | × serial | Ray's start-up | env steps/s per cell (mean) |")
    print("|---|---:|---:|---:|---:|")
    for k in names:
        start = statistics.median(i["start_seconds"] for i in infos[k])
        speed = statistics.median(i["mean_steps_per_s"] for i in infos[k])
        print(f"| {k} | {median[k]:.1f} s | {median['serial'] / median[k]:.2f} | {start:.1f} s "
              f"| {speed:,.0f} |")
    if args.rounds > 1:
        print("rounds (serial / 2 workers): " + ", ".join(f"{x:.2f}×" for x in ratios))
    met = "met" if speedup >= TARGET_TWO_WORKERS else "NOT met"
    what = "median of the rounds' " if args.rounds > 1 else ""
    print(f"2 workers / serial, {what}ratio: {speedup:.2f}× (target ≥ {TARGET_TWO_WORKERS}×: {met}); "
          "rows equal")
    if args.plot:
        plot(median, args.plot)
    return {"walls": walls, "ratios": ratios, "speedup": speedup}


if __name__ == "__main__":
    main()
