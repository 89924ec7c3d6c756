"""Benchmark: ``trial sweep`` of a ``theorem2`` plan on 1 and 2 local workers (points/s,
simulation and analysis in memory), the first-point latency of a worker (imports and the
numba kernel loaded from its cache), and optionally a big sweep on a dask LocalCluster.

    python bench/bench_sweep.py [--points 20] [--duration-s 20] [--dask 0]

Each sweep runs in a fresh subprocess, as a user runs it, into a fresh store; the figures
come from the sweep's own summary line (wall time of the whole command, start-up
included) and from the store (each point's ``simulation_s`` and ``analysis_s``). Prints
the figures; not a timed test.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def sweep(store: Path, points: int, duration_s: float, *engine: str) -> tuple[float, str]:
    cmd = [sys.executable, "-m", "trials", "sweep", "theorem2", "--set", f"duration_s={duration_s}"]
    cmd += ["--grid", f"controller.E=2:9:{points}", "--store", str(store), *engine]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return time.perf_counter() - t0, done.stderr.strip().splitlines()[-1]


#: A fresh worker process: warm-up, the first point, then ``points`` more, each phase timed
#: in CPU seconds (``time.process_time``: on a shared machine wall time measures the others).
_CPU_CHILD = """
import sys, time
t0 = time.process_time()
from trials.campaign._sweepwork import warm_sweep, simulate_point
from trials.campaign.grid import Sweep, parse_grid
from trials.plans import load_plan, plan_from_text
from recorder.sim import SimSource
from trials.campaign._memlog import log_of_blocks
from trials.campaign._rows import FileKey, rows_of
from pipeline.analyse import analyse
duration_s, n = float(sys.argv[1]), int(sys.argv[2])
p = load_plan("theorem2", [f"duration_s={duration_s}"])
warm_sweep()
t1 = time.process_time()
first = Sweep(p.name, p.to_toml(), p.seed, (parse_grid("controller.E=5"),))
simulate_point(next(first.points()), {})
t2 = time.process_time()
sweep = Sweep(p.name, p.to_toml(), p.seed, (parse_grid(f"controller.E=2:9:{n}"),))
keys = list(sweep.points())
c0 = time.process_time()
for key in keys:
    simulate_point(key, {})
whole = (time.process_time() - c0) / n
sim = an = rows = 0.0
for key in keys:
    a = time.process_time()
    overrides = [*key.overrides, f"seed={key.seed}"]
    plan = plan_from_text(key.plan_text, origin=key.plan_name, overrides=overrides)
    source = SimSource(plan, block_ticks=max(plan.ticks, 1))
    blocks = list(source.blocks())
    b = time.process_time()
    log = log_of_blocks(blocks, metadata=source.metadata, plan_text=plan.to_toml(), name="x")
    report = analyse(log, workers=1)
    c = time.process_time()
    rows_of(report, FileKey("x", key.point, 0, 0), provenance={})
    d = time.process_time()
    sim, an, rows = sim + (b - a) / n, an + (c - b) / n, rows + (d - c) / n
print(t1 - t0, t2 - t1, whole, sim, an, rows)
"""


def cpu_figures(duration_s: float, points: int) -> tuple[float, ...]:
    """(warm-up, first point, CPU a point, of which simulation, analysis, row), CPU s."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-c", _CPU_CHILD, str(duration_s), str(points)]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return tuple(float(v) for v in out.stdout.split())


def per_point(store: Path) -> tuple[float, float]:
    import pyarrow.parquet as pq

    t = pq.read_table(store / "points.parquet").to_pydict()
    n = len(t["point"])
    return sum(t["simulation_s"]) / n, sum(t["analysis_s"]) / n


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=20)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--dask", type=int, default=0, help="points of a LocalCluster sweep (0: none)")
    args = ap.parse_args()
    print(f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores")
    warm_s, first_s, cpu_s, sim_cpu_s, an_cpu_s, row_cpu_s = cpu_figures(
        args.duration_s, args.points
    )
    print(
        f"first point of a fresh worker (CPU): warm-up {warm_s:.2f} s (imports, numba kernel"
        f" from its cache), then the point {first_s:.2f} s"
    )
    print(
        f"CPU a point after warm-up, one worker: {cpu_s * 1e3:.0f} ms: at most {1 / cpu_s:.1f}"
        f" points/s a core, {2 / cpu_s:.1f} on 2 idle cores; split (a second pass, phase by "
        f"phase): simulation {sim_cpu_s * 1e3:.0f} ms, analysis {an_cpu_s * 1e3:.0f} ms, row "
        f"{row_cpu_s * 1e3:.0f} ms"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            store = Path(tmp) / f"w{workers}"
            wall_s, line = sweep(store, args.points, args.duration_s, "--workers", str(workers))
            sim_s, an_s = per_point(store)
            rate = args.points / wall_s
            print(
                f"{workers} worker(s): {args.points} points of {args.duration_s:g} s in "
                f"{wall_s:.1f} s wall (start-up included): {rate:.2f} points/s; per point "
                f"simulation {sim_s * 1e3:.0f} ms, analysis {an_s * 1e3:.0f} ms"
            )
            print(f"  {line}")
        if args.dask:
            from distributed import LocalCluster

            with LocalCluster(
                n_workers=2, threads_per_worker=1, dashboard_address=None, host="127.0.0.1"
            ) as cluster:
                store = Path(tmp) / "dask"
                wall_s, line = sweep(
                    store, args.dask, args.duration_s, "--dask", cluster.scheduler_address
                )
            print(f"dask LocalCluster, 2 workers: {args.dask} points in {wall_s:.1f} s; {line}")


if __name__ == "__main__":
    main()
