"""Benchmark: the campaign speed and scale figures for ``trial batch``, ``trial query``,
``trial campaign`` and the dask engine, in wall time and in CPU time.

    python bench/bench_campaign.py [--logs 200] [--duration-s 30] [--keep DIR]
                                   [--overhead-logs 20] [--rounds 1]
                                   [--parts overhead,local,...]
                                   [--skip-dask] [--skip-hour] [--dask-profile]
                                   [--dask-rounds 1]

Makes ``--logs`` logs of ``--duration-s`` with the simulator (paper-fig2: several gains,
pump speeds and seeds, a step every 5 s; on every core; ``--keep DIR`` keeps and reuses
them), then:

- the overhead per log (everything but load and analysis): a one-worker batch of the
  first ``--overhead-logs`` logs run in this process, its wall and CPU time less the
  wall and CPU time spent inside ``analyse_file`` (load + stages), over the logs;
- in fresh ``trial batch`` subprocesses, as a user runs them: 1 and 2 local workers
  (``--rounds`` times, each round 1, 2, 2 and 1 workers), and beside them the
  machine's ceiling: two one-worker batches over half the logs each, side by side, and
  before and after each round the cores' own scaling (a numpy loop, one process against
  two side by side: 2.00 when two busy cores run as two idle ones); the second run over
  the unchanged folder, a dask LocalCluster of 2 workers; for each the wall time and
  the CPU seconds of the whole process tree (the batch and its workers:
  ``RUSAGE_CHILDREN`` of a wrapper process), so that CPU time per log for 1 and 2
  workers can be compared on a busy machine where wall times cannot;
- a store of 5,000 runs (copies of real rows): the query alone on an open connection,
  the connection with its views, ``trial query`` and ``trial campaign`` as processes;
- a worker's peak memory (``ru_maxrss``) for a one-hour log (written as
  ``bench_analyse.py`` writes it), on a pool of 2 workers.

``--parts`` runs some of them only (comma-separated, default all: ``overhead``,
``local`` (1 and 2 workers), ``second`` (the second run), ``query``, ``dask``, ``hour``);
a part that needs a store or the pool of 2's figure for its comparison makes it first
(``second``, ``query``: a 2-worker batch, reported as such). The dask part runs its own
pools of 2 beside it: rounds (``--dask-rounds``) of pool, dask, dask, pool, compared by
their means, as the local part's rounds are.
``--dask-profile`` leaves the dask workers' statistical profiler on.

Compiles the project's modules to bytecode first (``compile_bytecode``: as an installed
package has them). Prints the figures with the load average; not a timed test.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor, ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

#: Runs a command and prints its wall time, CPU seconds (user + system, the command and
#: every descendant it waited for) and the largest peak RSS among them, as JSON.
_WRAPPER = """
import json, resource, subprocess, sys, time
t0 = time.perf_counter()
done = subprocess.run(sys.argv[1:], capture_output=True, text=True)
wall = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_CHILDREN)
print(json.dumps({"wall_s": wall, "cpu_s": use.ru_utime + use.ru_stime,
                  "peak_rss_mb": use.ru_maxrss / 1024, "code": done.returncode,
                  "stderr": done.stderr[-3000:], "stdout_lines": len(done.stdout.splitlines())}))
"""

#: Starts a LocalCluster of 2 single-thread workers, runs ``trial batch --dask`` on it.
#: The workers' statistical profiler is off unless BENCH_DASK_PROFILE=1, as
#: docs/campaigns.md says to start a cluster's workers (it samples the task's stack every
#: 10 ms on the worker's event loop, taking the GIL from the task).
_DASK = """
import json, os, resource, subprocess, sys, time
import dask
from distributed import LocalCluster
profile = os.environ.get("BENCH_DASK_PROFILE") == "1"
dask.config.set({"distributed.worker.profile.enabled": profile})
with LocalCluster(n_workers=2, threads_per_worker=1, dashboard_address=":0") as cluster:
    t0 = time.perf_counter()
    done = subprocess.run([*sys.argv[1:], "--dask", cluster.scheduler_address],
                          capture_output=True, text=True)
    wall = time.perf_counter() - t0
use = resource.getrusage(resource.RUSAGE_CHILDREN)
self = resource.getrusage(resource.RUSAGE_SELF)
print(json.dumps({"wall_s": wall, "cpu_s": use.ru_utime + use.ru_stime + self.ru_utime
                  + self.ru_stime, "peak_rss_mb": use.ru_maxrss / 1024,
                  "code": done.returncode, "stderr": done.stderr[-3000:]}))
"""


def _make_one(folder: Path, i: int, duration_s: float) -> None:
    from recorder.record import record
    from recorder.sim import SimSource
    from trials.plans import load_plan

    path = folder / f"run{i:04d}.mcap"
    if path.exists():
        return
    steps = [[t, 2.0 + (k % 2)] for k, t in enumerate(range(0, int(duration_s), 5))]
    overrides = [
        f"duration_s={duration_s}",
        f"setpoint.schedule={steps}",
        f"seed={i}",
        f"controller.E={(5, 6, 7)[i % 3]}",
        f"pump.schedule=[[0.0, {(500, 690)[i % 2]}.0]]",
    ]
    plan = load_plan("paper-fig2", overrides)
    tmp = path.with_name(f".{path.name}.tmp")  # a killed bench leaves no half log
    record(SimSource(plan), tmp, plan_text=plan.to_toml())
    tmp.rename(path)


def make_logs(folder: Path, n: int, duration_s: float) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    with ProcessPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        list(pool.map(_make_one, [folder] * n, range(n), [duration_s] * n))


def _env() -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(ROOT)}


def wrapped(*cmd: str) -> dict[str, Any]:
    """``cmd`` in a wrapper process: its wall, CPU seconds and peak RSS (see _WRAPPER)."""
    out = subprocess.run(
        [sys.executable, "-c", _WRAPPER, *cmd], capture_output=True, text=True, env=_env()
    )
    result: dict[str, Any] = json.loads(out.stdout)
    if result["code"] != 0:
        sys.exit(f"{' '.join(cmd)} failed:\n{result['stderr']}")
    return result


def batch(logs: Path, store: Path, *extra: str) -> dict[str, Any]:
    return wrapped(
        sys.executable, "-m", "trials", "batch", str(logs), "--store", str(store), *extra
    )


def _last_line(result: dict[str, Any]) -> str:
    return str(result["stderr"]).strip().splitlines()[-1]


def overhead(logs: list[Path], store: Path) -> dict[str, float]:
    """A one-worker batch of ``logs`` in this process (pipeline imported first, as a
    worker does before its first log): time inside and outside ``analyse_file``."""
    import pipeline.analyse
    from trials.campaign import LocalEngine, Store, run_batch
    from trials.campaign._work import warm

    saved = dict(os.environ)
    warm()  # as a worker is; it also sets BLAS variables the batches below must not inherit
    os.environ.clear()
    os.environ.update(saved)
    inside = {"wall_s": 0.0, "cpu_s": 0.0}
    real = pipeline.analyse.analyse_file

    def timed(path: Any, **kwargs: Any) -> Any:
        w, c = time.perf_counter(), time.process_time()
        try:
            return real(path, **kwargs)
        finally:
            inside["wall_s"] += time.perf_counter() - w
            inside["cpu_s"] += time.process_time() - c

    folder = store.parent / "overhead_logs"
    folder.mkdir(parents=True)
    for p in logs:
        os.link(p, folder / p.name)
    # One log first, into another store: what a batch imports once (pyarrow's writer,
    # pandas at the first table) is start-up, not a cost per log.
    run_batch([logs[0]], Store.open(store.parent / "warm", create=True), LocalEngine(1))
    pipeline.analyse.analyse_file = timed
    try:
        w, c = time.perf_counter(), time.process_time()
        summary = run_batch([folder], Store.open(store, create=True), LocalEngine(1))
        wall, cpu = time.perf_counter() - w, time.process_time() - c
    finally:
        pipeline.analyse.analyse_file = real
    assert summary.analysed == len(logs), summary
    n = len(logs)
    return {
        "wall_ms": (wall - inside["wall_s"]) / n * 1000,
        "cpu_ms": (cpu - inside["cpu_s"]) / n * 1000,
        "analysis_wall_s": inside["wall_s"] / n,
        "analysis_cpu_s": inside["cpu_s"] / n,
    }


def synthetic_store(source: Path, target: Path, runs: int) -> None:
    from trials.campaign import Store
    from trials.campaign._rows import LogRows

    real = Store.open(source)
    run_rows = [r for r in real.read("runs").to_pylist() if r["status"] == "ok"]
    steps = real.read("steps").to_pylist()
    checks = real.read("checks").to_pylist()
    out = Store.open(target, create=True)
    batch_rows: list[LogRows] = []
    for i in range(runs):
        template = run_rows[i % len(run_rows)]
        path = f"/synthetic/run{i:05d}.mcap"
        mine = [{**s, "path": path} for s in steps if s["path"] == template["path"]]
        checked = [{**c, "path": path} for c in checks if c["path"] == template["path"]]
        batch_rows.append(LogRows({**template, "path": path}, mine, checked))
    out.write_fragment(batch_rows)
    out.compact()


SQL = (
    "SELECT plan, controller, pump_rpm, count(*) n, median(settling_time_s) med, "
    "quantile_cont(loop_delay_s, 0.9) p90 FROM runs GROUP BY ALL ORDER BY ALL"
)


def query_figures(big: Path) -> None:
    from trials.campaign import Store
    from trials.campaign.query import connect
    from trials.campaign.summary import summarise

    store = Store.open(big)
    w = time.perf_counter()
    con = connect(store)  # duckdb's import, one database and the three views
    first_connect = time.perf_counter() - w
    con.execute(SQL).fetchall()  # the first query loads DuckDB's Parquet reader code
    times, cpus = [], []
    for _ in range(7):
        w, c = time.perf_counter(), time.process_time()
        con.execute(SQL).fetchall()
        times.append(time.perf_counter() - w)
        cpus.append(time.process_time() - c)
    con.close()
    w = time.perf_counter()
    connect(store).close()
    connect_s = time.perf_counter() - w
    w, c = time.perf_counter(), time.process_time()
    summary = summarise(store)
    summ_wall, summ_cpu = time.perf_counter() - w, time.process_time() - c
    print(
        f"query on 5,000 runs (after compaction; floor < 100 ms): the query "
        f"{statistics.median(times) * 1000:.1f} ms (CPU {statistics.median(cpus) * 1000:.1f} "
        f"ms), median of 7 on an open connection; opening the connection and its views "
        f"{connect_s * 1000:.0f} ms ({first_connect * 1000:.0f} ms the first time, with "
        f"duckdb's import)"
    )
    trial = (sys.executable, "-m", "trials")
    q = wrapped(*trial, "query", str(big), SQL)
    print(
        f"  `trial query` as a process: {q['wall_s'] * 1000:.0f} ms wall, CPU "
        f"{q['cpu_s'] * 1000:.0f} ms (interpreter, CLI and duckdb imports included)"
    )
    cq = wrapped(*trial, "campaign", str(big))
    print(
        f"campaign summary on 5,000 runs (floor < 1 s): summarise() {summ_wall * 1000:.0f} ms "
        f"(CPU {summ_cpu * 1000:.0f} ms), {len(summary.groups)} groups; `trial campaign` as "
        f"a process {cq['wall_s'] * 1000:.0f} ms wall, CPU {cq['cpu_s'] * 1000:.0f} ms"
    )


def hour_memory(work: Path, short: Path) -> None:
    from bench.bench_analyse import _blocks, _metadata
    from recorder.writer import write_log

    folder = work / "hour"
    folder.mkdir()
    blocks: Any = _blocks()  # bench_analyse types its generator loosely
    write_log(folder / "hour.mcap", blocks, metadata=_metadata(), plan_text="duration_s = 3600\n")
    os.link(short, folder / short.name)  # two logs, so that the pool (not the parent) runs
    size_mb = (folder / "hour.mcap").stat().st_size / 1e6
    r = batch(folder, work / "hour_store", "--workers", "2")
    print(
        f"one-hour log ({size_mb:.0f} MB) on a pool of 2: largest peak RSS of the batch's "
        f"processes {r['peak_rss_mb']:.0f} MB (floor < 2 GB); {r['wall_s']:.1f} s  "
        f"({_last_line(r)})"
    )


def _cpu_line(label: str, r: dict[str, Any], n: int) -> str:
    return (
        f"{label}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} CPU s in all, "
        f"{r['cpu_s'] / n * 1000:.0f} CPU ms a log"
    )


PARTS = ("overhead", "local", "second", "query", "dask", "hour")


def _halves(work: Path, found: list[Path]) -> tuple[Path, Path]:
    """The logs split in two folders, alternately (each half the same mix)."""
    halves = (work / "half_a", work / "half_b")
    for h in halves:
        h.mkdir(exist_ok=True)
    for i, p in enumerate(found):
        target = halves[i % 2] / p.name
        if not target.exists():
            os.link(p, target)
    return halves


#: A loop of numpy arithmetic on arrays that fit a core's L2 cache (no I/O, no threads,
#: nothing shared): the machine's own two-core scaling, as a batch's stages meet it.
_VECTOR_LOOP = """
import time, numpy as np
a = np.random.rand(20000); b = np.random.rand(20000)
t0 = time.perf_counter()
for _ in range(40000):
    c = a * b + a
print(time.perf_counter() - t0)
"""


def core_scaling() -> float:
    """What two cores give here now: the vector loop alone, then twice side by side;
    2 x alone / the slower of the two (2.00: two busy cores run as two idle ones)."""

    def loop() -> float:
        done = subprocess.run(
            [sys.executable, "-c", _VECTOR_LOOP], capture_output=True, text=True, check=True
        )
        return float(done.stdout)

    alone = loop()
    with ThreadPoolExecutor(max_workers=2) as pool:
        side = [f.result() for f in [pool.submit(loop) for _ in range(2)]]
    return 2 * alone / max(side)


def local_rounds(
    work: Path, found: list[Path], logs: Path, rounds: int
) -> dict[str, dict[str, Any]]:
    """1 and 2 local workers, ``rounds`` times (each round 1, 2, 2, 1), and the machine's
    ceiling: two independent one-worker batches, each over half the logs, run side by side
    (no engine can beat two processes that share nothing: what is left is the cores' own
    slow-down when both are busy). Returns the last round's 1- and 2-worker figures."""
    n = len(found)
    pair = work / "pair"  # two logs: the start of a batch (with a pool of 2: its workers)
    pair.mkdir(exist_ok=True)
    for p in found[:2]:
        if not (pair / p.name).exists():
            os.link(p, pair / p.name)
    half_a, half_b = _halves(work, found)
    speedups, ceilings, scalings, whole_of = [], [], [], {}
    for r in range(rounds):
        before = core_scaling()
        walls: dict[str, list[float]] = {"1": [], "2": []}
        marginals: dict[str, list[float]] = {"1": [], "2": []}
        # 1, 2, 2, 1 workers: a drift of the machine's speed that is linear over the round
        # weighs the same on both means
        for i, workers in enumerate(("1", "2", "2", "1")):
            start = batch(pair, work / f"pair{workers}_{r}_{i}", "--workers", workers)
            last = r == rounds - 1 and i >= 2  # its stores are the parts' below
            store = work / (f"batch{workers}" if last else f"batch{workers}_{r}_{i}")
            whole = batch(logs, store, "--workers", workers)
            marginals[workers].append((whole["cpu_s"] - start["cpu_s"]) / (n - 2))
            walls[workers].append(whole["wall_s"])
            print(
                _cpu_line(f"batch of {n}, {workers} local worker(s)", whole, n)
                + f"; {marginals[workers][-1] * 1000:.0f} CPU ms a log past the start (the "
                f"batch of 2 logs: {start['wall_s']:.1f} s wall, {start['cpu_s']:.1f} CPU s)"
            )
            whole_of[workers] = whole
        marginal = {w: statistics.fmean(m) for w, m in marginals.items()}
        one_s, two_s = statistics.fmean(walls["1"]), statistics.fmean(walls["2"])
        with ThreadPoolExecutor(max_workers=2) as pool:
            runs = [
                pool.submit(batch, h, work / f"{h.name}_store{r}", "--workers", "1")
                for h in (half_a, half_b)
            ]
            side = [f.result() for f in runs]
        side_walls = ", ".join(f"{s['wall_s']:.1f}" for s in side)
        both = max(s["wall_s"] for s in side)
        speedups.append(one_s / two_s)
        ceilings.append(one_s / both)
        after = core_scaling()
        scalings.append((before + after) / 2)
        print(
            f"  speed-up {speedups[-1]:.2f}x (floor >= 1.8x; the mean of the two 1-worker "
            f"batches over the mean of the two 2-worker ones); CPU a log past the start, "
            f"2 workers / 1 worker: {marginal['2'] / marginal['1']:.2f} (1.00: nothing is "
            "serialised or spent twice); the machine's ceiling, two one-worker batches of "
            f"{n // 2} logs side by side: {both:.1f} s wall "
            f"({side_walls}), "
            f"{ceilings[-1]:.2f}x the one-worker batch: the pool reaches "
            f"{speedups[-1] / ceilings[-1]:.0%} of it; the cores' own scaling (a numpy "
            f"loop, 1 process against 2 side by side) {before:.2f}x before the round, "
            f"{after:.2f}x after"
        )
    if rounds > 1:
        print(
            f"  over {rounds} rounds: speed-up median {statistics.median(speedups):.2f}x "
            f"({min(speedups):.2f}-{max(speedups):.2f}), the ceiling median "
            f"{statistics.median(ceilings):.2f}x ({min(ceilings):.2f}-{max(ceilings):.2f}), "
            f"the cores' scaling median {statistics.median(scalings):.2f}x "
            f"({min(scalings):.2f}-{max(scalings):.2f})"
        )
    return whole_of


def dask_batch(logs: Path, store: Path, *, profile: bool) -> dict[str, Any]:
    """``trial batch --dask`` on a LocalCluster of 2 started for it (see _DASK): the
    cluster's start is not timed, its scheduler's and nannies' CPU is counted."""
    cmd = [sys.executable, "-m", "trials", "batch", str(logs), "--store", str(store)]
    env = {**_env(), "BENCH_DASK_PROFILE": "1" if profile else "0"}
    out = subprocess.run(
        [sys.executable, "-c", _DASK, *cmd], capture_output=True, text=True, env=env
    )
    d: dict[str, Any] = json.loads(out.stdout.strip().splitlines()[-1])
    if d["code"] != 0:
        sys.exit(f"dask batch failed:\n{d['stderr']}")
    return d


def dask_rounds(work: Path, logs: Path, n: int, rounds: int, *, profile: bool) -> None:
    """Rounds of a pool of 2, the dask engine twice, a pool of 2 again, each into a new
    store, compared by the means of each round: the machine's speed drifts by tens of
    per cent over minutes here, and a dask batch timed minutes after the pool's it is
    compared with measured the drift as much as the engine."""
    ratios = []
    for r in range(rounds):
        pools, dasks = [], []
        for i, kind in enumerate(("pool", "dask", "dask", "pool")):
            store = work / f"dask_round{r}" / f"{kind}{i}"
            if kind == "pool":
                pools.append(batch(logs, store, "--workers", "2"))
            else:
                dasks.append(dask_batch(logs, store, profile=profile))
        pool_wall = statistics.mean(x["wall_s"] for x in pools)
        dask_wall = statistics.mean(x["wall_s"] for x in dasks)
        pool_cpu = statistics.mean(x["cpu_s"] for x in pools)
        dask_cpu = statistics.mean(x["cpu_s"] for x in dasks)
        ratios.append(dask_wall / pool_wall)
        walls = ", ".join(f"{x['wall_s']:.1f}" for x in (pools[0], *dasks, pools[1]))
        print(
            f"batch, dask LocalCluster of 2 (profiler {'on' if profile else 'off'}) against "
            f"the local pool of 2, round {r + 1} (pool, dask, dask, pool: {walls} s wall): "
            f"dask {dask_wall:.1f} s wall, {dask_cpu / n * 1000:.0f} CPU ms a log with the "
            f"cluster's own; {ratios[-1]:.2f}x the pool's wall (floor <= 1.2x), "
            f"{dask_cpu / pool_cpu:.2f}x its CPU"
        )
    if rounds > 1:
        print(
            f"  over {rounds} rounds: dask / pool median {statistics.median(ratios):.2f}x "
            f"({min(ratios):.2f}-{max(ratios):.2f})"
        )


def compile_bytecode() -> None:
    """Compile the project's modules to bytecode first, as ``pip install .`` does at
    install and as Python does at a module's first import: where PYTHONDONTWRITEBYTECODE
    is set (this sandbox sets it) no ``__pycache__`` is ever written for an editable
    install, and every worker process compiled the pipeline from source (84 modules,
    0.27-0.37 s of CPU a process), a start-up cost no user's install has."""
    import compileall

    for package in ("pipeline", "recorder", "trials"):
        compileall.compile_dir(ROOT / package, quiet=1, workers=1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--logs", type=int, default=200)
    ap.add_argument("--duration-s", type=float, default=30.0)
    ap.add_argument("--keep", type=Path, default=None, help="Keep (and reuse) logs here.")
    ap.add_argument("--overhead-logs", type=int, default=20)
    ap.add_argument("--rounds", type=int, default=1, help="Rounds of the local part.")
    ap.add_argument("--parts", default=",".join(PARTS), help="Comma-separated: " + ",".join(PARTS))
    ap.add_argument("--skip-dask", action="store_true")
    ap.add_argument("--skip-hour", action="store_true")
    ap.add_argument("--dask-profile", action="store_true", help="Keep dask's profiler on.")
    ap.add_argument("--dask-rounds", type=int, default=1, help="Rounds of the dask part.")
    args = ap.parse_args()
    parts = set(args.parts.split(","))
    if unknown := parts - set(PARTS):
        sys.exit(f"--parts: unknown {', '.join(sorted(unknown))} (known: {', '.join(PARTS)})")
    parts -= {"dask"} if args.skip_dask else set()
    parts -= {"hour"} if args.skip_hour else set()
    t_start = time.perf_counter()
    compile_bytecode()
    work = Path(tempfile.mkdtemp(prefix="bench_campaign_"))
    logs = args.keep or work / "logs"
    print(f"{os.cpu_count()} cores; load average at start {os.getloadavg()[0]:.1f}")
    t0 = time.perf_counter()
    make_logs(logs, args.logs, args.duration_s)
    found = sorted((args.keep or work / "logs").glob("run*.mcap"))[: args.logs]
    n = len(found)
    logs = work / "batch_logs"  # exactly these logs, when --keep holds more
    logs.mkdir()
    for p in found:
        os.link(p, logs / p.name)
    print(f"{n} logs of {args.duration_s:g} s ready in {time.perf_counter() - t0:.1f} s")

    if "overhead" in parts:
        o = overhead(found[: args.overhead_logs], work / "overhead" / "store")
        print(
            f"overhead per log (all but load + analysis; floor < 50 ms), {args.overhead_logs} "
            f"logs in-process: {o['wall_ms']:.1f} ms wall, {o['cpu_ms']:.1f} ms CPU; load + "
            f"analysis {o['analysis_wall_s'] * 1000:.0f} ms wall, "
            f"{o['analysis_cpu_s'] * 1000:.0f} ms CPU a log"
        )

    whole_of: dict[str, dict[str, Any]] = {}
    if "local" in parts:
        whole_of = local_rounds(work, found, logs, args.rounds)
    elif parts & {"second", "query"}:
        whole_of["2"] = batch(logs, work / "batch2", "--workers", "2")
        print(_cpu_line(f"batch of {n}, 2 local workers (for the parts below)", whole_of["2"], n))
    if "second" in parts:
        again = batch(logs, work / "batch2", "--workers", "2")
        start = wrapped(sys.executable, "-c", "import trials.cli")
        print(
            f"second run, unchanged (floor < 2 s in all): {again['wall_s']:.2f} s wall, CPU "
            f"{again['cpu_s']:.2f} s, of which the interpreter and `import trials.cli` "
            f"{start['wall_s']:.2f} s wall, CPU {start['cpu_s']:.2f} s  ({_last_line(again)})"
        )
    print(f"load average now {os.getloadavg()[0]:.1f}")

    if "query" in parts:
        synthetic_store(work / ("batch1" if "local" in parts else "batch2"), work / "big", 5000)
        query_figures(work / "big")

    if "dask" in parts:
        dask_rounds(work, logs, n, args.dask_rounds, profile=args.dask_profile)
    if "hour" in parts:
        hour_memory(work, found[0])
    print(
        f"load average at the end {os.getloadavg()[0]:.1f}; bench took "
        f"{time.perf_counter() - t_start:.0f} s"
    )
    shutil.rmtree(work, ignore_errors=True)  # with --keep, the logs are not in here


if __name__ == "__main__":
    main()
