"""The rig emulator: a source's trial played onto a CAN bus in real time.

The frames are those :class:`~recorder.can.codec.RigEncoder` builds, sent at the
source's own times scaled by ``speed`` against a monotonic clock (a late frame is sent at
once; lateness is measured, not hidden). A trial that does not end with a ``stop`` event
gets one, so that a recorder on the bus ends normally.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping
from dataclasses import dataclass

import can

from recorder.can._bus import message_from_frame
from recorder.can.codec import RigCodec, RigEncoder
from trials.errors import BusError
from trials.source import CanFrame, Source

__all__ = ["EmulateSummary", "EmulatorThread", "run_emulation", "send_frame"]

#: How long a full transmit queue may hold a frame back before the send fails.
_SEND_RETRY_S = 0.5


@dataclass(frozen=True)
class EmulateSummary:
    """What an emulation put on the bus."""

    frames_sent: int
    ticks: int
    duration_s: float
    #: The latest any frame went out after its due time (scheduling jitter).
    max_late_s: float
    #: State values outside the DBC range, sent clamped.
    clipped_values: int
    stopped_early: bool


def send_frame(bus: can.BusABC, frame: CanFrame) -> None:
    """Send one frame, retrying briefly while the adapter's transmit queue is full."""
    msg = message_from_frame(frame)
    deadline = time.monotonic() + _SEND_RETRY_S
    while True:
        try:
            bus.send(msg, timeout=_SEND_RETRY_S)
            return
        except can.CanOperationError as exc:
            if time.monotonic() > deadline:
                raise BusError(f"cannot send on the CAN bus: {exc}") from None
            time.sleep(0.001)


def _rate(metadata: Mapping[str, str], fallback: float) -> float:
    try:
        rate = float(metadata.get("sample_rate_hz", fallback))
    except ValueError:
        return fallback
    return rate if rate > 0 else fallback


class EmulatorThread(threading.Thread):
    """:func:`run_emulation` in a thread (in-process emulation); keeps its error."""

    def __init__(
        self, source: Source, bus: can.BusABC, *, codec: RigCodec, speed: float = 1.0
    ) -> None:
        super().__init__(name="can-emulator", daemon=True)
        self.source, self.bus, self.codec, self.speed = source, bus, codec, speed
        self.stop_event = threading.Event()
        self.error: BaseException | None = None
        self.summary: EmulateSummary | None = None

    def run(self) -> None:
        try:
            self.summary = run_emulation(
                self.source, self.bus, codec=self.codec, speed=self.speed, stop=self.stop_event
            )
        except Exception as exc:  # reported by the recording source as a fault
            self.error = exc

    def close(self) -> None:
        self.stop_event.set()
        self.join(timeout=5.0)
        self.bus.shutdown()


def run_emulation(
    source: Source,
    bus: can.BusABC,
    *,
    codec: RigCodec,
    speed: float = 1.0,
    stop: threading.Event | None = None,
    sample_rate_hz: float = 1000.0,
) -> EmulateSummary:
    """Play ``source`` onto ``bus`` until it ends (or ``stop`` is set).

    Raises :class:`BusError` if the bus refuses frames.
    """
    if not speed > 0:
        raise BusError(f"speed must be > 0, got {speed!r}")
    encoder = RigEncoder(
        codec, metadata=source.metadata, sample_rate_hz=_rate(source.metadata, sample_rate_hz)
    )
    sent = ticks = 0
    max_late_s = 0.0
    t0_wall: float | None = None
    t0_src = 0
    last_ns = 0
    last_tick = -1
    saw_stop = False
    stopped = False
    started = time.monotonic()
    blocks = source.blocks()
    try:
        for block in blocks:
            frames = encoder.frames(block)
            ticks += len(block.state)
            if len(block.state):
                last_tick = int(block.state["tick"][-1])
            saw_stop = saw_stop or any(ev.kind == "stop" for ev in block.events)
            due_ns = None
            for frame in frames:
                if t0_wall is None:
                    t0_wall, t0_src = time.monotonic(), frame.time_ns
                if frame.time_ns != due_ns:
                    due_ns = frame.time_ns
                    due = t0_wall + (due_ns - t0_src) * 1e-9 / speed
                    wait = due - time.monotonic()
                    if wait > 0:
                        time.sleep(wait)
                    else:
                        max_late_s = max(max_late_s, -wait)
                send_frame(bus, frame)
                sent += 1
                last_ns = frame.time_ns
            if stop is not None and stop.is_set():
                stopped = True
                break
    except KeyboardInterrupt:  # Ctrl-C in `trial emulate`: tell the bus the trial ended
        stopped = True
    finally:
        close = getattr(blocks, "close", None)
        if close is not None:
            close()
    if not saw_stop:
        detail = "emulation interrupted" if stopped else "end of emulated trial"
        for frame in encoder.event_frames(last_ns, last_tick + 1, "stop", detail):
            send_frame(bus, frame)
            sent += 1
    return EmulateSummary(
        frames_sent=sent,
        ticks=ticks,
        duration_s=time.monotonic() - started,
        max_late_s=max_late_s,
        clipped_values=encoder.clipped_values,
        stopped_early=stopped,
    )
