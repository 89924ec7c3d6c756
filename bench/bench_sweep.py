"""Benchmark: ``trial sweep`` of a ``theorem2`` plan on 1 and 2 local workers (points/s,
simulation and analysis in memory, the sweep's default stages), the first-point latency of
a fresh worker (imports and the numba kernel loaded from its cache), the CPU a point costs
and where it goes, and optionally a big sweep on a dask LocalCluster of 2 workers.

    python bench/bench_sweep.py [--points 300] [--duration-s 20] [--stages all|LIST]
                                [--dask-points 10000]

Each sweep runs in a fresh subprocess, as a user runs it, into a fresh store: its wall
time (start-up included), the sweep's own time from its summary line, and the CPU of the
whole process tree (the command and its workers, ``RUSAGE_CHILDREN``). Then one fresh
worker process is timed in CPU seconds (``time.process_time``: on a shared machine wall
time measures the others): its warm-up, its first point, the CPU a point over ``--points``
points, and a second pass split into plan, simulation, in-memory log, each stage and the
row. Prints the figures; not a timed test.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def _children_cpu_s() -> float:
    use = resource.getrusage(resource.RUSAGE_CHILDREN)
    return use.ru_utime + use.ru_stime


def sweep(
    store: Path, points: int, duration_s: float, stages: str | None, *engine: str
) -> tuple[float, float, str]:
    """(wall s, CPU s of the command and its workers, the summary line)."""
    cmd = [sys.executable, "-m", "trials", "sweep", "theorem2", "--set", f"duration_s={duration_s}"]
    cmd += ["--grid", f"controller.E=2:9:{points}", "--store", str(store), *engine]
    cmd += ["--stages", stages] if stages else []
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cpu0, t0 = _children_cpu_s(), time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    wall_s, cpu_s = time.perf_counter() - t0, _children_cpu_s() - cpu0
    return wall_s, cpu_s, done.stderr.strip().splitlines()[-1]


def sweep_seconds(line: str) -> float:
    """The sweep's own time, from its summary line (``...; 12.3 s, 24.4 points/s``)."""
    return float(line.rsplit("; ", 1)[1].split(" s")[0])


#: A fresh worker process: warm-up, the first point, then ``points`` more, each phase timed
#: in CPU seconds; then a second pass phase by phase, each stage timed by wrapping the
#: function ``pipeline.analyse`` calls through its module.
_CPU_CHILD = """
import sys, time, collections
t0 = time.process_time()
from trials.campaign._sweepwork import warm_sweep, simulate_point, plan_of
from trials.campaign.grid import Sweep, parse_grid
from trials.plans import load_plan
duration_s, n, stages = float(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
warm_sweep()
from recorder.sim import SimSource
from trials.campaign._memlog import log_of_blocks
from trials.campaign._rows import FileKey, rows_of
from pipeline import analyse as an
from pipeline.stages import chattering, delay, design, harmonics, limit_cycle, sections
from pipeline.stages import settling, steps
t1 = time.process_time()
p = load_plan("theorem2", [f"duration_s={duration_s}"])
prov = {"stages": ",".join(an.select_stages(None if stages == "all" else stages.split(",")))}
first = Sweep(p.name, p.to_toml(), p.seed, (parse_grid("controller.E=5"),))
simulate_point(next(first.points()), prov)
t2 = time.process_time()
sweep = Sweep(p.name, p.to_toml(), p.seed, (parse_grid(f"controller.E=2:9:{n}"),))
keys = list(sweep.points())
c0 = time.process_time()
for key in keys:
    simulate_point(key, prov)
whole = (time.process_time() - c0) / n
cpu = collections.Counter()
def timed(name, fn):
    def run(*args, **kwargs):
        a = time.process_time()
        try:
            return fn(*args, **kwargs)
        finally:
            cpu[name] += time.process_time() - a
    return run
for module, fn, name in [
    (steps, "find_steps", "steps"), (harmonics, "pump_harmonics", "pump"),
    (delay, "estimate_delay", "delay"), (settling, "settle_all", "settling"),
    (sections, "section_changes", "sections"), (chattering, "chattering", "chattering"),
    (limit_cycle, "limit_cycle", "limit_cycle"), (design, "design_check", "design"),
]:
    setattr(module, fn, timed(name, getattr(module, fn)))
chosen = prov["stages"].split(",")
for key in keys:
    a = time.process_time()
    plan = plan_of(key)
    source = SimSource(plan, block_ticks=max(plan.ticks, 1))
    b = time.process_time()
    blocks = list(source.blocks())
    c = time.process_time()
    log = log_of_blocks(blocks, metadata=source.metadata, plan_text=plan.to_toml(), name="x")
    d = time.process_time()
    report = an.analyse(log, workers=1, stages=chosen)
    e = time.process_time()
    rows_of(report, FileKey("x", key.point, 0, 0), provenance={})
    f = time.process_time()
    for name, s in (("plan", b - a), ("simulation", c - b), ("log", d - c),
                    ("analysis", e - d), ("row", f - e)):
        cpu[name] += s
print(t1 - t0, t2 - t1, whole, *(f"{k}={v / n}" for k, v in cpu.items()))
"""


def cpu_figures(
    duration_s: float, points: int, stages: str
) -> tuple[float, float, float, dict[str, float]]:
    """(warm-up, first point, CPU a point, {phase or stage: CPU a point}), CPU s."""
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    cmd = [sys.executable, "-c", _CPU_CHILD, str(duration_s), str(points), stages]
    out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True).stdout.split()
    split = {k: float(v) for k, v in (item.split("=") for item in out[3:])}
    return float(out[0]), float(out[1]), float(out[2]), split


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=300)
    ap.add_argument("--duration-s", type=float, default=20.0)
    ap.add_argument("--stages", default=None, help="trial sweep --stages (default: its own)")
    ap.add_argument(
        "--dask-points", type=int, default=0, help="points of a LocalCluster sweep (0: none)"
    )
    args = ap.parse_args()
    n, dur = args.points, args.duration_s
    print(
        f"load average: {os.getloadavg()[0]:.1f} on {os.cpu_count()} cores; {n} points of "
        f"{dur:g} s, stages {args.stages or 'the sweep default'}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        for workers in (1, 2):
            store = Path(tmp) / f"w{workers}"
            wall_s, cpu_s, line = sweep(store, n, dur, args.stages, "--workers", str(workers))
            inner_s = sweep_seconds(line)
            print(
                f"{workers} worker(s): {n / wall_s:.1f} points/s wall with start-up "
                f"({wall_s:.1f} s), {n / inner_s:.1f} points/s the sweep itself "
                f"({inner_s:.1f} s, the pool's start included); CPU of the command and its "
                f"workers {cpu_s:.1f} s, {cpu_s / n * 1e3:.0f} ms a point with start-up"
            )
            print(f"  {line}")
        if args.dask_points:
            from distributed import LocalCluster

            with LocalCluster(
                n_workers=2, threads_per_worker=1, dashboard_address=":0", host="127.0.0.1"
            ) as cluster:
                store = Path(tmp) / "dask"
                time.perf_counter()
                wall_s, cpu_s, line = sweep(
                    store, args.dask_points, dur, args.stages, "--dask", cluster.scheduler_address
                )
            m = args.dask_points
            print(
                f"dask LocalCluster, 2 workers: {m} points in {wall_s:.1f} s wall "
                f"({m / wall_s:.1f} points/s end to end, {m / sweep_seconds(line):.1f} the "
                f"sweep itself); {line}"
            )
    stages = args.stages or "steps,settling,limit_cycle,design"
    warm_s, first_s, cpu_s, split = cpu_figures(dur, n, stages)
    print(
        f"first point of a fresh worker (CPU): warm-up {warm_s:.2f} s (imports, numba kernel"
        f" from its cache), then the point {first_s:.2f} s"
    )
    print(
        f"CPU a point after warm-up, one worker: {cpu_s * 1e3:.1f} ms: at most "
        f"{1 / cpu_s:.1f} points/s a core, {2 / cpu_s:.1f} on 2 idle cores"
    )
    phases = ("plan", "simulation", "log", "analysis", "row")
    print("  split (a second pass): " + ", ".join(f"{k} {split[k] * 1e3:.1f} ms" for k in phases))
    ran = {k: v for k, v in split.items() if k not in phases and v > 0}
    print("  analysis by stage: " + ", ".join(f"{k} {v * 1e3:.1f} ms" for k, v in ran.items()))


if __name__ == "__main__":
    main()
