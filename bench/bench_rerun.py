"""Benchmark: the Rerun viewer. Prints its figures; not a timed test.

    python bench/bench_rerun.py [--duration 3600] [--live-duration 600]
                                               [--paced-duration 30] [--reps 4] [--flat-reps 10]
                                               [--keep DIR]

1. An hour of 1 kHz log: the simulator runs the paper-fig2 plan for ``--duration`` s
   through the project's recorder (3.6 M ticks on ``/sprayer/state`` and on
   ``/sprayer/plant``); the log is loaded and analysed, then ``show_analysis`` writes
   the .rrd. Figures: the wall time of ``show_analysis`` (budget 15 s) and the .rrd size
   against the MCAP's (budget 1.5×).
2. Live view while recording: the recorder's CPU time (``time.process_time``, every
   thread of the process, rerun's encoder threads included) recording ``--live-duration``
   s, without a sink and with a ``LiveSink`` streaming to a headless Rerun server in
   another process (``rerun --save``, which also shows that every row arrived). The
   simulator runs as fast as it can, as in ``trial record --view``. Best of
   ``--flat-reps`` (10) each, run in pairs whose order alternates (with first, then
   without first) so that a drift in the machine's speed falls on both; every pair's own
   difference and their median are listed.
   The live view's own child process (``pipeline.viewer._child``) is reported apart.
   The same for the whole ``trial record`` command (its CPU from ``getrusage``, every
   process it ran included: interpreter start, imports, numba cache load, the viewer's
   child), with and without ``--connect URL``.
3. The same at the pace of a real trial (a rig logs in real time): the simulator's
   blocks handed over on a 1× wall-clock schedule for ``--paced-duration`` s, best of
   ``--reps`` (4) pairs.
"""

from __future__ import annotations

import argparse
import contextlib
import resource
import shutil
import signal
import socket
import statistics
import subprocess
import sys
import tempfile
import time
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

from rerun.chunk import RrdReader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout: tests.support

from pipeline.analyse import analyse
from pipeline.loader import load
from pipeline.viewer import LiveSink, show_analysis
from recorder.record import record
from recorder.sim import SimSource
from tests.support.processes import free_port
from trials.plans import load_plan
from trials.source import Block

PLAN = "paper-fig2"


def _plan(duration_s: float) -> Any:
    return load_plan(PLAN, [f"duration_s={duration_s}"])


def hour_to_rrd(tmp: Path, duration_s: float) -> dict[str, float]:
    mcap = tmp / "hour.mcap"
    t = time.perf_counter()
    record(SimSource(_plan(duration_s)), mcap, force=True)
    record_s = time.perf_counter() - t
    t = time.perf_counter()
    log = load(mcap)
    load_s = time.perf_counter() - t
    t = time.perf_counter()
    report = analyse(log)
    analyse_s = time.perf_counter() - t
    rrd = tmp / "hour.rrd"
    t = time.perf_counter()
    show_analysis(log, report, rrd=rrd)
    show_s = time.perf_counter() - t
    rows = sum(c.num_rows for c in RrdReader(rrd).stream().to_chunks()
               if c.entity_path == "/sprayer/state")  # fmt: skip
    assert rows == len(log.state), (rows, len(log.state))
    return {
        "ticks": float(len(log.state)),
        "record_s": record_s,
        "load_s": load_s,
        "analyse_s": analyse_s,
        "show_analysis_s": show_s,
        "mcap_mb": mcap.stat().st_size / 1e6,
        "rrd_mb": rrd.stat().st_size / 1e6,
        "rrd_over_mcap": rrd.stat().st_size / mcap.stat().st_size,
    }


@contextlib.contextmanager
def headless_server(path: Path) -> Iterator[str]:
    """A Rerun server in another process that saves what it receives to ``path``."""
    import rerun_cli

    port = free_port()
    # The binary itself: the ``rerun`` script is a Python wrapper whose child would
    # outlive a signal sent to the wrapper.
    exe = Path(rerun_cli.__file__).with_name("rerun")
    proc = subprocess.Popen(
        [exe, "--save", str(path), "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 20
        while True:  # wait until it listens
            with socket.socket() as s:
                if s.connect_ex(("127.0.0.1", port)) == 0:
                    break
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("the headless rerun server did not start")
            time.sleep(0.1)
        yield f"rerun+http://127.0.0.1:{port}/proxy"
        time.sleep(1.0)  # let it write what it got
    finally:
        proc.send_signal(signal.SIGTERM)  # it ignores SIGINT; what it got is on disk
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


class Paced:
    """A Source handing over the simulator's blocks on a 1× wall-clock schedule."""

    def __init__(self, inner: SimSource) -> None:
        self._inner = inner
        self.metadata = inner.metadata
        self.expected_ticks = inner.expected_ticks

    def blocks(self) -> Iterator[Block]:
        wall0 = time.monotonic()
        t0: int | None = None
        for block in self._inner.blocks():
            if block.state.shape[0]:
                last = int(block.state["time_ns"][-1])
                t0 = int(block.state["time_ns"][0]) if t0 is None else t0
                wait = wall0 + (last - t0) * 1e-9 - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
            yield block


def _children_cpu() -> float:
    r = resource.getrusage(resource.RUSAGE_CHILDREN)
    return r.ru_utime + r.ru_stime


def _cpu_of_record(source: Any, out: Path, sinks: list[Any]) -> tuple[float, float]:
    """CPU of this process (the recorder) and of children it waited for meanwhile (the
    live view's child process)."""
    cpu, children = time.process_time(), _children_cpu()
    record(source, out, force=True, sinks=sinks)
    return time.process_time() - cpu, _children_cpu() - children


def live_overhead(tmp: Path, duration_s: float, *, paced: bool, reps: int) -> dict[str, float]:
    def source() -> Any:
        sim = SimSource(_plan(duration_s))
        return Paced(sim) if paced else sim

    plain: list[float] = []
    live: list[float] = []
    child: list[float] = []
    rows_ok = True
    for k in range(reps):
        if k % 2 == 0:
            plain.append(_cpu_of_record(source(), tmp / "plain.mcap", [])[0])
        received = tmp / f"received-{paced}-{k}.rrd"
        with headless_server(received) as url:
            src = source()
            sink = LiveSink(metadata=src.metadata, connect=url)
            own, viewer = _cpu_of_record(src, tmp / "live.mcap", [sink])
            live.append(own)
            child.append(viewer)
        if k % 2 == 1:
            plain.append(_cpu_of_record(source(), tmp / "plain.mcap", [])[0])
        rows = sum(c.num_rows for c in RrdReader(received).stream().to_chunks()
                   if c.entity_path == "/sprayer/state")  # fmt: skip
        rows_ok &= rows == sink.state_rows == round(duration_s * 1000)
    best_plain, best_live = min(plain), min(live)
    pairs = sorted(100.0 * (b - a) / a for a, b in zip(plain, live, strict=True))
    return {
        "log_s": duration_s,
        "recorder_cpu_s": best_plain,
        "recorder_with_live_cpu_s": best_live,
        "added_pct": 100.0 * (best_live - best_plain) / best_plain,
        "pair_pcts": pairs,
        "median_pair_pct": statistics.median(pairs),
        "viewer_process_cpu_s": min(child),
        "all_rows_received": float(rows_ok),
    }


def _child_cpu(cmd: list[str]) -> float:
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def cli_overhead(tmp: Path, duration_s: float, *, reps: int) -> dict[str, float]:
    base = [sys.executable, "-m", "trials", "record", "--plan", PLAN,
            "--duration", str(duration_s), "-o", str(tmp / "cli.mcap"), "--force"]  # fmt: skip
    plain: list[float] = []
    live: list[float] = []
    for k in range(reps):
        plain.append(_child_cpu(base))
        with headless_server(tmp / f"received-cli-{k}.rrd") as url:
            live.append(_child_cpu([*base, "--connect", url]))
    best_plain, best_live = min(plain), min(live)
    return {
        "recorder_cpu_s": best_plain,
        "recorder_with_live_cpu_s": best_live,
        "added_pct": 100.0 * (best_live - best_plain) / best_plain,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3600.0)
    ap.add_argument("--live-duration", type=float, default=600.0)
    ap.add_argument("--paced-duration", type=float, default=30.0)
    ap.add_argument("--reps", type=int, default=4, help="pairs of runs at 1× pace")
    ap.add_argument("--flat-reps", type=int, default=10, help="pairs of runs flat out")
    ap.add_argument("--keep", type=Path, default=None, help="keep the files in this folder")
    args = ap.parse_args()
    # The headless server's .rrd has no footer; reading it streams, which is all we need.
    warnings.filterwarnings("ignore", message="RRD file has no footer")
    tmp = args.keep or Path(tempfile.mkdtemp(prefix="bench-rerun-"))
    tmp.mkdir(parents=True, exist_ok=True)
    record(SimSource(_plan(1.0)), tmp / "warmup.mcap", force=True)  # numba cache, imports
    try:
        hour = hour_to_rrd(tmp, args.duration)
        print(f"hour to .rrd: {hour['ticks']:.0f} ticks; show_analysis "
              f"{hour['show_analysis_s']:.2f} s (budget 15 s; load {hour['load_s']:.2f} s, "
              f"analyse {hour['analyse_s']:.2f} s, record {hour['record_s']:.1f} s); "
              f".rrd {hour['rrd_mb']:.1f} MB = {hour['rrd_over_mcap']:.3f} × the MCAP "
              f"({hour['mcap_mb']:.1f} MB; budget 1.5×)")  # fmt: skip
        for paced, dur, reps in ((False, args.live_duration, args.flat_reps),
                                 (True, args.paced_duration, args.reps)):  # fmt: skip
            res = live_overhead(tmp, dur, paced=paced, reps=reps)
            kind = "paced at 1×" if paced else "as fast as the simulator runs"
            pairs = ", ".join(f"{p:+.1f}" for p in res["pair_pcts"])
            print(f"live view, {kind}, {dur:.0f} s of log: recorder CPU "
                  f"{res['recorder_cpu_s']:.3f} s, with LiveSink → headless server "
                  f"{res['recorder_with_live_cpu_s']:.3f} s: {res['added_pct']:+.1f} % best "
                  f"of {reps} (budget 10 %; pair by pair {pairs}"
                  f" %, median {res['median_pair_pct']:+.1f} %); the viewer's child process "
                  f"{res['viewer_process_cpu_s']:.3f}"
                  f" s; all rows arrived: {bool(res['all_rows_received'])}")  # fmt: skip
        res = cli_overhead(tmp, args.live_duration, reps=2)
        print(f"the `trial record` command, {args.live_duration:.0f} s of log: CPU "
              f"{res['recorder_cpu_s']:.2f} s; with --connect, all its processes (the "
              f"viewer's child included) {res['recorder_with_live_cpu_s']:.2f} s "
              f"(+{res['added_pct']:.1f} %)")  # fmt: skip
    finally:
        if args.keep is None:
            shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
