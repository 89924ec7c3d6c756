"""Replay a loaded log into any block sink on a wall-clock schedule (no rerun here), and
the CAN frames of a log for a bus (``trial replay --to can``; the bus is the recorder's).

``trial replay`` cuts a :class:`~pipeline.log.TrialLog` back into the
:class:`~trials.source.Block` objects a live source would have produced and hands them
to a :class:`~trials.source.BlockSink` (the live viewer, or later a CAN bus) at the
time they would have arrived, scaled by ``speed``. The schedule is absolute (block k is
due at start + t_k / speed), so a slow sink makes the replay late without drifting.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.loader import load_topic
from pipeline.log import Series, TrialLog, frames_from_series
from trials.contract import FIXED_DTYPES, NOZZLE_DTYPE, TOPIC_CAN_FRAMES
from trials.errors import TrialError
from trials.source import Block, BlockSink, CanFrame, TrialEvent

__all__ = ["ReplayStats", "can_frame_window", "log_blocks", "play", "replay_window"]


def replay_window(log: TrialLog, *, from_s: float | None, to_s: float | None) -> tuple[int, int]:
    """The [start, end) of a replay in log nanoseconds; ``*_s`` are seconds from the start.

    Raises :class:`TrialError` for an empty or inverted window.
    """
    if len(log.state) == 0:
        raise TrialError(f"{log.path}: the log has no /sprayer/state samples to replay.")
    if from_s is not None and from_s < 0:
        raise TrialError(f"--from {from_s:g}: the replay window starts at 0 s at the earliest.")
    if to_s is not None and to_s <= 0:
        raise TrialError(f"--to {to_s:g}: the replay window ends after 0 s.")
    first, last = int(log.state.time_ns[0]), int(log.state.time_ns[-1])
    span_s = (last - first) * 1e-9  # compared in seconds first: 1e300 s has no int64 ns
    start = first if from_s is None else first + round(min(from_s, span_s + 1.0) * 1e9)
    end = last + 1 if to_s is None or to_s > span_s else first + round(to_s * 1e9)
    if end <= start or start > last:
        until = "the end" if to_s is None else f"{to_s:g} s"
        msg = (
            f"{log.path}: nothing to replay from {from_s or 0.0:g} s to {until} "
            f"(the log lasts {log.duration_s:.3f} s)."
        )
        raise TrialError(msg)
    return start, end


def _structured(series: Series | None, dtype: np.dtype, a: int, b: int) -> np.ndarray:
    out = np.zeros(b - a, dtype=dtype)
    if series is None:
        return out
    out["time_ns"] = series.time_ns[a:b]
    for name in dtype.names or ():
        if name == "time_ns":
            continue
        if name in series.columns:
            out[name] = series.columns[name][a:b]
        elif dtype[name].kind == "f":
            out[name] = np.nan  # a field this log lacks: unknown, not zero
    return out


def log_blocks(
    log: TrialLog, *, start_ns: int, end_ns: int, block_s: float = 0.025
) -> Iterator[Block]:
    """The log's messages in [start_ns, end_ns) as blocks of ``block_s`` of log time."""
    step_ns = max(1, round(block_s * 1e9))
    ev_t = np.array([e.time_ns for e in log.events], dtype=np.int64)
    topics = [(getattr(log, name), dtype) for name, dtype in FIXED_DTYPES.items()]
    # The nozzle state in force at the start of the window is sent with the first block.
    if log.nozzles is not None and len(log.nozzles):
        k = int(np.searchsorted(log.nozzles.time_ns, start_ns, side="right")) - 1
        nozzle_floor = log.nozzles.time_ns[max(k, 0)]
    else:
        nozzle_floor = start_ns
    for lo in range(start_ns, end_ns, step_ns):
        hi = min(lo + step_ns, end_ns)
        arrays = []
        for series, dtype in topics:
            if series is None or len(series) == 0:
                arrays.append(np.zeros(0, dtype=dtype))
                continue
            lo_t = nozzle_floor if dtype is NOZZLE_DTYPE and lo == start_ns else lo
            a, b = np.searchsorted(series.time_ns, [lo_t, hi])
            arrays.append(_structured(series, dtype, int(a), int(b)))
        ea, eb = np.searchsorted(ev_t, [lo, hi])
        events = [TrialEvent(*log.events[i]) for i in range(int(ea), int(eb))]
        yield Block(state=arrays[0], plant=arrays[1], nozzles=arrays[2], events=events)


@dataclass(frozen=True)
class ReplayStats:
    """How a replay went: blocks sent, wall time taken, the largest lateness."""

    blocks: int
    wall_s: float
    log_s: float
    max_late_s: float
    #: ``SIGINT`` when Ctrl-C ended it early (what was sent stays sent), else None.
    stopped_by: str | None = None


def play(
    blocks: Iterator[Block],
    sink: BlockSink,
    *,
    speed: float,
    start_ns: int,
    clock: Callable[[], float] = time.monotonic,
    sleep: Callable[[float], None] = time.sleep,
    progress: Callable[[int], None] | None = None,
) -> ReplayStats:
    """Hand each block to ``sink`` when its last sample is due; close the sink at the end.

    ``progress`` is called after each block with the ticks sent so far. Ctrl-C ends the
    replay as the log's end would: the sink is closed with what it had, and the stats
    say ``stopped_by="SIGINT"``.
    """
    if not speed > 0:
        raise TrialError(f"replay speed must be > 0 (got {speed}).")
    wall0 = clock()
    count, late, last_ns, ticks = 0, 0.0, start_ns, 0
    stopped_by: str | None = None
    try:
        for block in blocks:
            times = [a["time_ns"][-1] for a in (block.state, block.plant) if a.shape[0]]
            last_ns = int(max(times)) if times else last_ns
            due = wall0 + (last_ns - start_ns) * 1e-9 / speed
            now = clock()
            if due > now:
                sleep(due - now)
            else:
                late = max(late, now - due)
            sink.on_block(block)
            count += 1
            ticks += block.state.shape[0]
            if progress is not None:
                progress(ticks)
    except KeyboardInterrupt:
        stopped_by = "SIGINT"
    finally:
        sink.close()
    return ReplayStats(count, clock() - wall0, (last_ns - start_ns) * 1e-9, late, stopped_by)


def can_frame_window(
    log_path: str | Path, *, start_ns: int | None = None, end_ns: int | None = None
) -> tuple[Iterator[CanFrame], int]:
    """The log's ``/can/frames`` in [start_ns, end_ns) (``None``: unbounded), in log order,
    and how many of them a bus can carry (error frames cannot be sent: a replay skips
    them). Raises ``LogFormatError`` when the log has no frames (a simulator log)."""
    series = load_topic(log_path, TOPIC_CAN_FRAMES)
    t = series.time_ns
    sent = ~np.asarray(series.columns["is_error_frame"], dtype=bool)
    if start_ns is not None:
        sent &= t >= start_ns
    if end_ns is not None:
        sent &= t < end_ns
    return frames_from_series(series, start_ns=start_ns, end_ns=end_ns), int(sent.sum())
