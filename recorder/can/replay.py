"""Recorded frames back onto a bus, with their original timing.

Frame k is due at ``t0 + (time_ns[k] − time_ns[0]) / speed`` on a monotonic clock. The
replayer sleeps until shortly before that and spins the rest (``spin_s``), because a
plain ``sleep`` oversleeps by 50–100 µs on Linux and more under load; on Linux it also
asks for 1 ns timer slack (with the default 50 µs a 0.4 ms sleep overshot by 72 µs at the
median here, with 1 ns by 34 µs). Error frames are what a controller *reports*, not
something one can transmit: they are skipped and counted.

SIGINT and SIGTERM (in the main thread) stop a replay after the frame being sent; the
summary says which signal and counts what went out. Nothing is added to the log's frames
(no ``stop`` event of the replayer's own: a replay sends what was recorded, or less).
"""

from __future__ import annotations

import contextlib
import ctypes
import sys
import time
from collections.abc import Callable, Iterable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Final

import can

from recorder.can._bus import BusOpenError, open_bus
from recorder.can.emulator import StopFlag, StopRequest, send_frame
from trials.source import CanFrame

__all__ = ["LATE_S", "ReplaySummary", "replay_frames", "replay_onto"]


@dataclass(frozen=True)
class ReplaySummary:
    """What a replay did."""

    frames_sent: int
    error_frames_skipped: int
    duration_s: float
    #: The latest any frame went out after its due time.
    max_late_s: float
    #: Frames that went out more than ``LATE_S`` after their due time.
    late_frames: int = 0
    #: ``SIGINT`` or ``SIGTERM`` when a signal stopped it before the last frame, else None.
    stopped_by: str | None = None


#: A frame sent later than this after its due time counts as late (1 ms: a 1 kHz rig's tick).
LATE_S: Final = 0.001
_PR_SET_TIMERSLACK: Final = 29
_PR_GET_TIMERSLACK: Final = 30


@contextlib.contextmanager
def _fine_timer_slack() -> Iterator[None]:
    """This thread's timer slack at 1 ns while replaying (Linux; elsewhere nothing)."""
    if not sys.platform.startswith("linux"):
        yield
        return
    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
        before = int(prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0))
    except (OSError, AttributeError):
        yield
        return
    if before <= 0 or prctl(_PR_SET_TIMERSLACK, 1, 0, 0, 0) != 0:
        yield
        return
    try:
        yield
    finally:
        prctl(_PR_SET_TIMERSLACK, before, 0, 0, 0)


def replay_onto(
    bus: can.BusABC,
    frames: Iterable[CanFrame],
    *,
    speed: float = 1.0,
    spin_s: float = 0.0003,
    stop: StopFlag | None = None,
    progress: Callable[[int], None] | None = None,
) -> ReplaySummary:
    """Send ``frames`` (in the order given) onto an open ``bus`` at their recorded times,
    until the last one, ``stop`` is set, or (in the main thread) SIGINT or SIGTERM comes.
    ``progress`` is called after each frame sent with the count so far."""
    if not speed > 0:
        raise BusOpenError(f"speed must be > 0, got {speed!r}")
    sent = skipped = late = 0
    stopped_by: str | None = None
    max_late_s = 0.0
    t0_wall: float | None = None
    t0_ns = 0
    started = time.monotonic()
    with StopRequest(stop) as request, _fine_timer_slack():
        for frame in frames:
            if frame.is_error_frame:
                skipped += 1
                continue
            if t0_wall is None:
                t0_wall, t0_ns = time.monotonic(), frame.time_ns
            due = t0_wall + (frame.time_ns - t0_ns) * 1e-9 / speed
            request.sleep_until(due - spin_s)
            if request.is_set():
                stopped_by = request.signal_name
                break
            while (now := time.monotonic()) < due:
                pass
            max_late_s = max(max_late_s, now - due)
            late += now - due > LATE_S
            send_frame(bus, frame)
            sent += 1
            if progress is not None:
                progress(sent)
    return ReplaySummary(
        frames_sent=sent,
        error_frames_skipped=skipped,
        duration_s=time.monotonic() - started,
        max_late_s=max_late_s,
        late_frames=late,
        stopped_by=stopped_by,
    )


def replay_frames(
    frames: Iterable[CanFrame],
    *,
    interface: str,
    channel: str,
    bitrate: int = 500_000,
    speed: float = 1.0,
    bus_options: Mapping[str, Any] | None = None,
    stop: StopFlag | None = None,
    progress: Callable[[int], None] | None = None,
) -> ReplaySummary:
    """Open the bus, put ``frames`` on it with their original timing, close it.

    ``frames`` are :class:`~trials.source.CanFrame` in log order (``/can/frames``);
    ``bus_options`` go to python-can; ``stop`` (and SIGINT/SIGTERM) end it early. Raises
    :class:`BusOpenError` (exit 2) if the bus cannot be opened, :class:`BusError` (exit 3)
    if it refuses frames.
    """
    bus = open_bus(interface=interface, channel=channel, bitrate=bitrate, **dict(bus_options or {}))
    try:
        return replay_onto(bus, frames, speed=speed, stop=stop, progress=progress)
    finally:
        bus.shutdown()
