"""The rig emulator: a source's trial played onto a CAN bus in real time.

The frames are those :class:`~recorder.can.codec.RigEncoder` builds, sent at the
source's own times scaled by ``speed`` against a monotonic clock (a late frame is sent at
once; lateness is measured, not hidden). A trial that does not end with a ``stop`` event
gets one, so that a recorder on the bus ends normally.

SIGINT and SIGTERM (:class:`StopRequest`, main thread only) stop an emulation between
two instants of the trial, never between a tick's part A and part B: the ``stop`` event
follows the last whole tick, and the summary counts only ticks whose frames went out.
"""

from __future__ import annotations

import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from types import FrameType
from typing import Any, Final, Protocol

import can

from recorder.can._bus import BusOpenError, message_from_frame
from recorder.can.codec import RigCodec, RigEncoder
from trials.errors import BusError
from trials.source import Block, CanFrame, Source

__all__ = [
    "EmulateSummary",
    "EmulatorThread",
    "StopFlag",
    "StopRequest",
    "run_emulation",
    "send_frame",
]

#: How long a full transmit queue may hold a frame back before the send fails.
_SEND_RETRY_S = 0.5
#: The longest single sleep while waiting for a frame's due time: how soon a stop
#: request is seen during a long pause (a slow ``speed``, a silence in a replayed log).
_SLEEP_SLICE_S: Final = 0.05
_STOP_SIGNALS: Final = (signal.SIGINT, signal.SIGTERM)


@dataclass(frozen=True)
class EmulateSummary:
    """What an emulation put on the bus."""

    frames_sent: int
    #: Ticks whose state frames (part A and part B) all went out.
    ticks: int
    duration_s: float
    #: The latest any frame went out after its due time (scheduling jitter).
    max_late_s: float
    #: State values outside the DBC range, sent clamped.
    clipped_values: int
    stopped_early: bool
    #: ``SIGINT`` or ``SIGTERM`` when a signal stopped it, else None.
    stopped_by: str | None = None


class StopFlag(Protocol):
    """Anything that says whether to stop (``threading.Event`` is one)."""

    def is_set(self) -> bool: ...


class StopRequest:
    """A caller's stop flag, plus SIGINT and SIGTERM while used as a context manager.

    The handlers are installed only in the main thread (Python runs handlers nowhere
    else) and replace whatever was there, ``SIG_IGN`` included: a process started with
    ``&`` from a non-interactive shell inherits SIGINT ignored, and ``kill -INT`` must
    still stop it, as it stops ``trial record``. The handler only records the signal: it
    does not raise (that could cut a tick between its two frames) and takes no lock (the
    interrupted code may hold it, as ``threading.Event.set`` would need).
    """

    def __init__(self, flag: StopFlag | None = None) -> None:
        self.flag = flag
        self.signal_name: str | None = None
        self._previous: dict[int, Any] = {}

    def is_set(self) -> bool:
        return self.signal_name is not None or (self.flag is not None and self.flag.is_set())

    def sleep_until(self, due_monotonic_s: float) -> None:
        """Sleep until ``due_monotonic_s`` (``time.monotonic``), or until a stop request."""
        while not self.is_set() and (left_s := due_monotonic_s - time.monotonic()) > 0:
            time.sleep(min(left_s, _SLEEP_SLICE_S))

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        if self.signal_name is None:
            self.signal_name = signal.Signals(signum).name

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for signum in _STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *_exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)
        self._previous.clear()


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


class _Transmitter:
    """Sends frames at their due times and counts what actually went out."""

    def __init__(
        self, bus: can.BusABC, *, codec: RigCodec, speed: float, stop: StopRequest
    ) -> None:
        self.bus, self.speed, self.stop = bus, speed, stop
        self._part_b = (codec.ids["ControllerStateB"], codec.extended("ControllerStateB"))
        self.frames = self.ticks = 0
        self.last_tick = -1
        self.last_ns = 0
        self.max_late_s = 0.0
        self.saw_stop = False
        self._t0: tuple[float, int] | None = None  # (monotonic s, source ns) of frame 0

    def _wait(self, due_ns: int) -> None:
        if self._t0 is None:
            self._t0 = (time.monotonic(), due_ns)
        t0_wall, t0_ns = self._t0
        due = t0_wall + (due_ns - t0_ns) * 1e-9 / self.speed
        late_s = time.monotonic() - due
        if late_s < 0:
            self.stop.sleep_until(due)
        else:
            self.max_late_s = max(self.max_late_s, late_s)

    def send_block(self, block: Block, frames: Sequence[CanFrame]) -> bool:
        """Send one block's frames; False if a stop request cut it short.

        A stop is honoured only where the due time changes, so the frames of one instant
        (heartbeat, event, a tick's part A and B) go out together or not at all.
        """
        ticks = block.state["tick"]
        rows_sent = 0
        due_ns: int | None = None
        for frame in frames:
            if frame.time_ns != due_ns:
                if self.stop.is_set():
                    return False
                due_ns = frame.time_ns
                self._wait(due_ns)
                if self.stop.is_set():
                    return False
            send_frame(self.bus, frame)
            self.frames += 1
            self.last_ns = frame.time_ns
            if (frame.arbitration_id, frame.is_extended_id) == self._part_b:
                # part B follows part A: the tick is on the bus once its B is
                self.last_tick = int(ticks[rows_sent])
                rows_sent += 1
                self.ticks += 1
        self.saw_stop = self.saw_stop or any(ev.kind == "stop" for ev in block.events)
        return not self.stop.is_set()


def run_emulation(
    source: Source,
    bus: can.BusABC,
    *,
    codec: RigCodec,
    speed: float = 1.0,
    stop: StopFlag | None = None,
    sample_rate_hz: float = 1000.0,
    progress: Callable[[int, int | None], None] | None = None,
) -> EmulateSummary:
    """Play ``source`` onto ``bus`` until it ends, ``stop`` is set, or (in the main
    thread) SIGINT or SIGTERM comes; an early end still puts a ``stop`` event on the bus.
    ``progress`` is called after each block with (ticks sent, ticks expected or None).

    Raises :class:`BusError` if the bus refuses frames.
    """
    if not speed > 0:
        raise BusOpenError(f"speed must be > 0, got {speed!r}")
    encoder = RigEncoder(
        codec, metadata=source.metadata, sample_rate_hz=_rate(source.metadata, sample_rate_hz)
    )
    started = time.monotonic()
    stopped = False
    with StopRequest(stop) as request:
        tx = _Transmitter(bus, codec=codec, speed=speed, stop=request)
        blocks = source.blocks()
        try:
            for block in blocks:
                if not tx.send_block(block, encoder.frames(block)):
                    stopped = True
                    break
                if progress is not None:
                    progress(tx.ticks, getattr(source, "expected_ticks", None))
        except KeyboardInterrupt:  # SIGINT outside the main thread's handler (a caller's)
            stopped = True
            request.signal_name = request.signal_name or "SIGINT"
        finally:
            close = getattr(blocks, "close", None)
            if close is not None:
                close()
        if not tx.saw_stop:
            detail = "emulation interrupted" if stopped else "end of emulated trial"
            for frame in encoder.event_frames(tx.last_ns, tx.last_tick + 1, "stop", detail):
                send_frame(bus, frame)
                tx.frames += 1
    return EmulateSummary(
        frames_sent=tx.frames,
        ticks=tx.ticks,
        duration_s=time.monotonic() - started,
        max_late_s=tx.max_late_s,
        clipped_values=encoder.clipped_values,
        stopped_early=stopped,
        stopped_by=request.signal_name if stopped else None,
    )
