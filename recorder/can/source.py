"""The CAN bus as a trial :class:`~trials.source.Source`.

A reader thread takes every frame off the bus as soon as it arrives (so a slow disk or
a busy writer never backs the adapter's receive queue up) and the generator turns them
into blocks a hundred times a second with :class:`~recorder.can.decoder.RigDecoder`
(short blocks keep the reader, which stamps frames on host-stamped adapters, from waiting
long on the main thread; docs/can.md).

How a recording ends:

- the rig's ``stop`` event, or the end of an in-process emulation: normally;
- bus-off, the adapter failing or vanishing, no frame for ``idle_timeout_s`` (counted
  from the last frame; never before the first, which ``open_source`` waits for): the last
  block carries a ``fault`` event with the reason and the ``bus`` summary, then
  :class:`BusFault` is raised (the recorder finishes the file and exits with
  ``EXIT_FAULT``);
- the consumer closing the generator (Ctrl-C in ``record``): the generator stops the
  reader; :meth:`CanSource.final_block` then gives what was still queued plus the summary.

A signal is never raised inside the generator (``stops_between_blocks``): ``record``
closes it at its next yield, at most a block interval later. Raised at an arbitrary
point, it fell between a part B taken off the queue and the row it completes now and
then, and the rest of the queue, decoded after it, logged that tick as a NaN half tick
(or lost the frames of the block being taken).

Ending by choice (the rig's stop, an interrupt, the emulation's end) leaves out a last
tick that has its part A but not yet its part B: the interrupt falls between a tick's two
frames about every other time, and that is not a frame the bus lost. A fault keeps it as
a partial tick.
"""

from __future__ import annotations

import collections
import contextlib
import threading
import time
from collections.abc import Iterator, Mapping
from typing import Any, Final

import can

from recorder.can._bus import frame_from_message
from recorder.can.codec import RigCodec
from recorder.can.decoder import RigDecoder
from recorder.can.emulator import EmulatorThread
from trials.contract import CAN_END_REASON_KEY
from trials.errors import BusError
from trials.source import Block, TrialEvent

__all__ = ["BusFault", "CanSource"]


class BusFault(BusError):
    """The bus failed while recording; the log holds everything up to the fault."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


#: The media type of the DBC attached to a bus recording (none is registered).
DBC_MEDIA_TYPE: Final = "text/x-dbc"
#: Metadata values that say the rig has not announced the key.
_NOT_ANNOUNCED: Final = frozenset({"unknown", "nan"})


class _Reader(threading.Thread):
    """Moves frames from the bus into a deque; remembers the error that stopped it."""

    def __init__(self, bus: can.BusABC, channel: str) -> None:
        super().__init__(name="can-reader", daemon=True)
        self.bus = bus
        self.channel = channel
        self.queue: collections.deque[Any] = collections.deque()
        self.stop = threading.Event()
        self.error: BaseException | None = None
        #: Monotonic time of the last frame; None until the first (the idle timeout
        #: counts from it: before it the rig may simply not have been started yet).
        self.last_rx: float | None = None

    def run(self) -> None:
        recv, put, convert = self.bus.recv, self.queue.append, frame_from_message
        channel = self.channel
        try:
            while not self.stop.is_set():
                msg = recv(0.05)
                if msg is not None:
                    put(convert(msg, channel))
                    self.last_rx = time.monotonic()
        except Exception as exc:  # the adapter's own error types vary by interface
            if not self.stop.is_set():
                self.error = exc


class CanSource:
    """Records the rig protocol from an open bus. Use :func:`recorder.can.open_source`."""

    #: ``record`` stops it at a yield, never by an exception inside a block (above).
    stops_between_blocks: Final = True

    def __init__(
        self,
        bus: can.BusABC,
        *,
        codec: RigCodec,
        metadata: Mapping[str, str],
        channel: str,
        idle_timeout_s: float = 5.0,
        block_interval_s: float = 0.01,
        expected_ticks: int | None = None,
        emulator: EmulatorThread | None = None,
        reader: _Reader | None = None,
        decoder: RigDecoder | None = None,
    ) -> None:
        self.bus = bus
        self.codec = codec
        self.metadata: dict[str, str] = dict(metadata)
        self.expected_ticks = expected_ticks
        self.idle_timeout_s = idle_timeout_s
        self.block_interval_s = block_interval_s
        self.decoder = decoder if decoder is not None else RigDecoder(codec)
        self.end_reason: str | None = None
        self.fault: str | None = None
        self._emulator = emulator
        self._reader = reader if reader is not None else _Reader(bus, channel)
        if not self._reader.is_alive():
            self._reader.start()
        self._closed = False
        self._summarised = False
        # The keys the rig has not announced yet (it may do so once the recording runs).
        rig = self.decoder.announced_metadata()
        self._unlearned = {k for k, v in rig.items() if self.metadata.get(k, v) in _NOT_ANNOUNCED}
        if self.decoder.controller is None:  # no heartbeat: the rate is the DBC's guess
            self._unlearned.add("sample_rate_hz")
        self._next_look = 0.0

    @property
    def counters(self) -> dict[str, int]:
        return self.decoder.counters.as_dict()

    def _drain(self) -> None:
        q, feed = self._reader.queue, self.decoder.feed
        while q:
            feed(q.popleft())

    def _settle(self, quiet_s: float = 0.2, limit_s: float = 3.0) -> None:
        """Drain until the bus has been quiet for ``quiet_s`` (or ``limit_s`` passed)."""
        end = time.monotonic() + limit_s
        while time.monotonic() < end and time.monotonic() - (self._reader.last_rx or 0) < quiet_s:
            time.sleep(quiet_s / 4)
        self._drain()

    def _fault_reason(self) -> str | None:
        r = self._reader
        if r.error is not None:
            return f"CAN adapter failed ({type(r.error).__name__}: {r.error})"
        if not r.is_alive() and not self._closed:
            return "CAN reader stopped"
        if self.decoder.bus_off:
            return "bus-off (the controller left the bus after too many errors)"
        idle = 0.0 if r.last_rx is None else time.monotonic() - r.last_rx
        if idle > self.idle_timeout_s:
            return (
                f"no traffic on the bus for {idle:.1f} s (idle timeout {self.idle_timeout_s:g} s)"
            )
        return None

    def blocks(self) -> Iterator[Block]:
        """Yield a block about every ``block_interval_s`` until the trial ends."""
        try:
            while True:
                time.sleep(self.block_interval_s)
                self._drain()
                now = time.time_ns()
                if self.decoder.rig_stopped:
                    self._settle()  # frames sent right after the stop
                    yield self._last_block(now, reason="rig sent stop", fault=False)
                    return
                emu = self._emulator
                if emu is not None and not emu.is_alive():
                    self._settle()
                    if emu.error is not None:
                        reason = f"emulator failed ({type(emu.error).__name__}: {emu.error})"
                        yield self._last_block(now, reason=reason, fault=True)
                        raise BusFault(reason)
                    # the stop frame the emulator sent last may arrive only in _settle()
                    reason = "rig sent stop" if self.decoder.rig_stopped else "emulation finished"
                    yield self._last_block(now, reason=reason, fault=False)
                    return
                fault = self._fault_reason()
                if fault is not None:
                    self._stop_reader()
                    self._drain()
                    yield self._last_block(now, reason=fault, fault=True)
                    raise BusFault(fault)
                yield self.decoder.take_block(now)
        finally:
            self._stop_reader()

    def _summary_event(self, now_ns: int, reason: str) -> TrialEvent:
        c = self.decoder.counters
        ids = f" unknown_id_list={','.join(sorted(c.unknown_id_list))}" if c.unknown_id_list else ""
        return TrialEvent(now_ns, "bus", f"summary: {c.summary()}{ids} end={reason!r}")

    def _last_block(self, now_ns: int, *, reason: str, fault: bool) -> Block:
        self.end_reason = reason
        if fault:
            self.fault = reason
        # Only a fault is the bus's doing: a tick we (or the rig's stop) cut after its
        # part A is not a partial tick (docs/can.md, "How a recording ends").
        block = self.decoder.take_block(now_ns, final=True, cut=not fault)
        if fault:
            block.events.append(TrialEvent(now_ns, "fault", reason))
        block.events.append(self._summary_event(now_ns, reason))
        self._summarised = True
        self.metadata.update(self.summary_metadata())
        return block

    def final_block(self, reason: str = "interrupted") -> Block:
        """After the generator was closed early: the frames still queued, decoded, and
        the ``bus`` summary event. Empty if the generator already ended by itself."""
        if self._summarised:
            return Block()
        self._stop_reader()
        self._drain()
        return self._last_block(time.time_ns(), reason=reason, fault=False)

    def metadata_update(self) -> dict[str, str] | None:
        """The ``trial`` keys the rig announced since the recording began (it started after
        the recorder, or announced part of it late), each once; a value it announced
        before is never replaced. Looks twice a second, and at the end."""
        now = time.monotonic()
        if not self._unlearned or (now < self._next_look and not self._summarised):
            return None
        self._next_look = now + 0.5
        heartbeat = self.decoder.controller is not None
        rig = self.decoder.announced_metadata()
        learned = {
            k: rig[k]
            for k in self._unlearned
            if rig[k] not in _NOT_ANNOUNCED and (heartbeat or k != "sample_rate_hz")
        }
        self._unlearned -= learned.keys()
        self.metadata.update(learned)
        return learned or None

    def attachments(self) -> list[tuple[str, str, bytes]]:
        """The DBC the frames are decoded with: a log that carries it can be decoded again
        from ``/can/frames`` whatever becomes of the file."""
        return [(self.codec.path.name, DBC_MEDIA_TYPE, self.codec.path.read_bytes())]

    def summary_metadata(self) -> dict[str, str]:
        """The counters as ``can_*`` metadata strings (for a metadata record at the end)."""
        out = {f"can_{k}": str(v) for k, v in self.counters.items()}
        if (speed := self.decoder.arrival_speed) is not None:  # 1.000: at the rig's pace
            out["can_arrival_speed"] = f"{speed:.3f}"
        if self.end_reason is not None:
            out[CAN_END_REASON_KEY] = self.end_reason
        return out

    def _stop_reader(self) -> None:
        if self._closed:
            return
        self._closed = True
        self._reader.stop.set()
        self._reader.join(timeout=2.0)
        if self._emulator is not None:
            self._emulator.close()
        with contextlib.suppress(Exception):  # a vanished adapter may fail to shut down
            self.bus.shutdown()
