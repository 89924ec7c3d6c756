"""Benchmark: ``trial batch`` over simulated logs, the second (unchanged) run, ``trial
query`` and ``trial campaign`` on a store of 5,000 runs, the dask engine.

    python bench/bench_campaign.py [--logs 200] [--duration-s 30] [--keep DIR]

Makes ``--logs`` logs of ``--duration-s`` with the simulator (paper-fig2: several gains,
pump speeds and seeds, a step every 5 s), then in fresh subprocesses, as a user runs
them: the batch on 1 and on 2 local workers, the second run over the unchanged folder,
and the batch on a dask LocalCluster of 2 workers; in this process: a query and the
campaign summary over a store of 5,000 synthesised runs (copies of real rows). The
per-log overhead is the one-worker batch's wall time less its start (imports, the store)
and less the load + analysis time the store records for each log, over the logs. Prints
the figures; not a timed test.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def make_logs(folder: Path, n: int, duration_s: float) -> None:
    from recorder.record import record
    from recorder.sim import SimSource
    from trials.plans import load_plan

    folder.mkdir(parents=True, exist_ok=True)
    steps = [[t, 2.0 + (i % 2)] for i, t in enumerate(range(0, int(duration_s), 5))]
    for i in range(n):
        path = folder / f"run{i:04d}.mcap"
        if path.exists():
            continue
        overrides = [
            f"duration_s={duration_s}",
            f"setpoint.schedule={steps}",
            f"seed={i}",
            f"controller.E={(5, 6, 7)[i % 3]}",
            f"pump.schedule=[[0.0, {(500, 690)[i % 2]}.0]]",
        ]
        plan = load_plan("paper-fig2", overrides)
        record(SimSource(plan), path, plan_text=plan.to_toml())


def timed_batch(logs: Path, store: Path, *extra: str) -> tuple[float, str]:
    cmd = [sys.executable, "-m", "trials", "batch", str(logs), "--store", str(store), *extra]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    t0 = time.perf_counter()
    done = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True)
    return time.perf_counter() - t0, done.stderr.strip().splitlines()[-1]


def synthetic_store(source: Path, target: Path, runs: int) -> None:
    from trials.campaign import Store
    from trials.campaign._rows import LogRows

    real = Store.open(source)
    run_rows = [r for r in real.read("runs").to_pylist() if r["status"] == "ok"]
    steps = real.read("steps").to_pylist()
    checks = real.read("checks").to_pylist()
    out = Store.open(target, create=True)
    batch: list[LogRows] = []
    for i in range(runs):
        template = run_rows[i % len(run_rows)]
        path = f"/synthetic/run{i:05d}.mcap"
        mine = [{**s, "path": path} for s in steps if s["path"] == template["path"]]
        checked = [{**c, "path": path} for c in checks if c["path"] == template["path"]]
        batch.append(LogRows({**template, "path": path}, mine, checked))
    out.write_fragment(batch)
    out.compact()


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--logs", type=int, default=200)
    ap.add_argument("--duration-s", type=float, default=30.0)
    ap.add_argument("--keep", type=Path, default=None, help="Keep (and reuse) logs here.")
    ap.add_argument("--skip-dask", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    logs = args.keep or work / "logs"
    t0 = time.perf_counter()
    make_logs(logs, args.logs, args.duration_s)
    print(f"made {args.logs} logs of {args.duration_s:g} s in {time.perf_counter() - t0:.1f} s")
    print(f"load average at start: {os.getloadavg()[0]:.1f}")

    import pyarrow.parquet as pq

    wall1, line1 = timed_batch(logs, work / "one", "--workers", "1")
    print(f"batch, 1 worker: {wall1:.1f} s  ({line1})")
    runs = pq.read_table(work / "one" / "runs.parquet").to_pandas()
    analysis = float(runs["analysis_s"].sum())
    empty_wall, _ = timed_batch(logs / "run0000.mcap", work / "start", "--workers", "1")
    start = empty_wall - float(runs["analysis_s"].iloc[0])
    overhead = (wall1 - start - analysis) / len(runs)
    print(
        f"  load + analysis per log {analysis / len(runs) * 1000:.0f} ms; start (imports, "
        f"store) {start:.1f} s; overhead per log {overhead * 1000:.0f} ms (floor < 50 ms)"
    )
    wall2, _line2 = timed_batch(logs, work / "two", "--workers", "2")
    print(f"batch, 2 workers: {wall2:.1f} s, speed-up {wall1 / wall2:.2f}x (floor >= 1.8x)")
    again, line3 = timed_batch(logs, work / "one", "--workers", "1")
    print(f"second run, unchanged: {again:.2f} s (floor < 2 s)  ({line3})")
    print(f"load average now: {os.getloadavg()[0]:.1f}")

    synthetic_store(work / "one", work / "big", 5000)
    from trials.campaign import Store
    from trials.campaign.query import run_query
    from trials.campaign.summary import summarise

    big = Store.open(work / "big")
    sql = (
        "SELECT plan, controller, pump_rpm, count(*) n, median(settling_time_s) med, "
        "quantile_cont(loop_delay_s, 0.9) p90 FROM runs GROUP BY ALL ORDER BY ALL"
    )
    run_query(big, sql)  # DuckDB's first query loads its extension code
    t = time.perf_counter()
    for _ in range(5):
        run_query(big, sql)
    q = (time.perf_counter() - t) / 5
    t = time.perf_counter()
    summary = summarise(big)
    c = time.perf_counter() - t
    print(
        f"query on 5,000 runs: {q * 1000:.0f} ms (floor < 100 ms); "
        f"campaign summary: {c * 1000:.0f} ms (floor < 1 s), {len(summary.groups)} groups"
    )
    if not args.skip_dask:
        from distributed import LocalCluster

        with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=None) as cl:
            wall_d, _line = timed_batch(logs, work / "dask", "--dask", cl.scheduler_address)
        print(
            f"batch, dask LocalCluster of 2: {wall_d:.1f} s, {wall_d / wall2:.2f}x the local "
            "pool of 2 (floor within 1.2x)"
        )
    if args.keep is None:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
