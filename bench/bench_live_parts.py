"""Benchmark: what the live view's CPU cost is made of, flat out. Prints its
figures; not a timed test.

    python bench/bench_live_parts.py [--duration 600] [--reps 6] [--pin]

The recorder's CPU (``time.process_time``) recording ``--duration`` s of paper-fig2 as
fast as the simulator runs, in interleaved rounds of:

- ``none``: no sink;
- ``ring``: the blocks copied into a :class:`pipeline.viewer._ring.RingWriter` (one
  ``put`` a block) whose read position is moved up by hand: the copy, no child;
- ``take``: the live view's :class:`pipeline.viewer._child.ChildSink` with a child that
  only takes the blocks out of the ring (this script run with ``--take-child``): the
  hand-over without rerun;
- ``server``: the real ``LiveSink`` streaming to a headless ``rerun --save`` server.

``--pin`` keeps this process on CPU 0 and the child on CPU 1. Best of ``--reps`` each,
against ``none``'s best, and the medians.
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from bench_rerun import _plan, headless_server  # this script's own folder

import pipeline.viewer._child as child_module
from pipeline.viewer import LiveSink
from pipeline.viewer._ring import RingReader, RingWriter
from recorder.record import record
from recorder.sim import SimSource
from trials.source import Block


class _RingOnly:
    """A sink that copies every block into a ring nobody reads."""

    def __init__(self) -> None:
        self._ring = RingWriter()

    def on_block(self, block: Block) -> None:
        self._ring.put([block])
        self._ring.read_pos = self._ring.write_pos

    def close(self) -> None:
        self._ring.close()


def _take_child(ring_fd: int, ring_bytes: int) -> int:
    """The ``take`` child: the live view's protocol, the blocks dropped once taken."""
    stdin = sys.stdin.fileno()
    ring = RingReader(ring_fd, ring_bytes)
    child_module._read_start(stdin)
    for pos in child_module._positions(stdin, child_module._PERIOD_S):
        if pos == child_module._STOP:
            break
        for _ in ring.take(pos):
            pass
    ring.close()
    return 0


def _cpu(duration_s: float, out: Path, sinks: Callable[[Any], list[Any]]) -> float:
    src = SimSource(_plan(duration_s))
    cpu = time.process_time()
    record(src, out, force=True, sinks=sinks(src))
    return time.process_time() - cpu


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--reps", type=int, default=6)
    ap.add_argument("--pin", action="store_true", help="this process on CPU 0, the child on 1")
    ap.add_argument(
        "--take-child", nargs=2, type=int, metavar=("FD", "BYTES"), help=argparse.SUPPRESS
    )
    args = ap.parse_args()
    if args.take_child:
        sys.exit(_take_child(*args.take_child))
    if args.pin:
        os.sched_setaffinity(0, {0})
        child_module._keep_off_this_cpu = lambda pid: os.sched_setaffinity(pid, {1})
    tmp = Path(tempfile.mkdtemp(prefix="bench-live-parts-"))
    out = tmp / "run.mcap"
    record(SimSource(_plan(1.0)), out, force=True)  # numba cache, imports
    real_popen = subprocess.Popen

    def take_popen(cmd: list[str], **kw: Any) -> Any:
        fd, size = cmd[cmd.index("--ring-fd") + 1], cmd[cmd.index("--ring-bytes") + 1]
        return real_popen([sys.executable, __file__, "--take-child", fd, size], **kw)

    def take(src: Any) -> list[Any]:
        child_module.subprocess.Popen = take_popen  # type: ignore[assignment,misc]
        try:
            return [LiveSink(metadata=src.metadata, rrd=tmp / "unused.rrd")]
        finally:
            child_module.subprocess.Popen = real_popen  # type: ignore[misc]

    kinds: dict[str, Callable[[], float]] = {
        "none": lambda: _cpu(args.duration, out, lambda src: []),
        "ring": lambda: _cpu(args.duration, out, lambda src: [_RingOnly()]),
        "take": lambda: _cpu(args.duration, out, take),
    }

    def server() -> float:
        with headless_server(tmp / "received.rrd") as url:
            return _cpu(args.duration, out, lambda s: [LiveSink(metadata=s.metadata, connect=url)])

    kinds["server"] = server
    runs: dict[str, list[float]] = {k: [] for k in kinds}
    for _ in range(args.reps):
        for name, run in kinds.items():
            runs[name].append(run())
    best, median = min(runs["none"]), statistics.median(runs["none"])
    print(f"{args.duration:.0f} s of log flat out, best of {args.reps}, pinned: {args.pin}")
    for name, cpu in runs.items():
        print(
            f"  {name:7s} best {min(cpu):.3f} s ({100 * (min(cpu) - best) / best:+.1f} %), "
            f"median {statistics.median(cpu):.3f} s "
            f"({100 * (statistics.median(cpu) - median) / median:+.1f} %); "
            + " ".join(f"{c:.3f}" for c in cpu)
        )


if __name__ == "__main__":
    main()
