"""Frames → trial blocks: the recorder's side of the rig protocol.

:class:`RigDecoder` is fed every frame the bus gave (in arrival order, with the bus's
timestamps) and hands out :class:`~trials.source.Block` objects: decoded state, nozzle
changes and events, plus every raw frame. Nothing is fatal: frames it cannot use are
counted (:class:`BusCounters`) and reported as ``/sprayer/events`` of kind ``bus``, at
most one event per category a second so that a flood cannot swamp the log.

Ticks: part A carries the tick modulo 2**16, part B modulo 2**8. The decoder unwraps them
forward, using the arrival times to count whole wraps across long silences, and anchors
the absolute value on the ``RigStatus`` heartbeat (once a second). Rows are held back
until the first heartbeat (at most ``hold_s``) so that a recorder that joins a running
rig still logs the rig's own tick numbers.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from typing import Final

import numpy as np

from recorder.can._timebase import (
    PACE_TOLERANCE,
    WATCH_EDGE_TICKS,
    WATCH_WINDOW_TICKS,
    SampleClock,
    arrival_speed,
)
from recorder.can.codec import (
    CONFIG_PARAMS,
    CONTROLLER_KINDS,
    TEXT_CHUNK_BYTES,
    RigCodec,
)
from trials.contract import NOZZLE_DTYPE, STATE_DTYPE, STATE_FIELDS
from trials.source import Block, CanFrame, TrialEvent

__all__ = ["CAN_ERR_BUSOFF", "BusCounters", "RigDecoder"]


def _fmt(value: float) -> str:
    # float32 on the bus: 7 significant digits say all it holds
    return "nan" if math.isnan(value) else f"{value:.7g}"


#: Linux/python-can error-frame class bit for bus-off (linux/can/error.h).
CAN_ERR_BUSOFF: Final = 0x40
_ERR_CLASSES: Final = (
    (0x01, "tx-timeout"),
    (0x02, "lost-arbitration"),
    (0x04, "controller"),
    (0x08, "protocol"),
    (0x10, "transceiver"),
    (0x20, "no-ack"),
    (0x40, "bus-off"),
    (0x80, "bus-error"),
    (0x100, "restarted"),
)
_NAN: Final = math.nan
_FIELDS: Final = STATE_FIELDS[1:]  # the float fields, without tick


_LIST: Final = "list[str]"


@dataclass
class BusCounters:
    """What the decoder counted; every field is a count since the start."""

    frames: int = 0
    rig_frames: int = 0
    unknown_frames: int = 0
    unknown_ids: int = 0
    error_frames: int = 0
    remote_frames: int = 0
    malformed_frames: int = 0
    ticks: int = 0
    lost_ticks: int = 0
    partial_ticks: int = 0
    duplicate_ticks: int = 0
    tick_jumps: int = 0
    saturated_values: int = 0
    events: int = 0

    def as_dict(self) -> dict[str, int]:
        return {f.name: int(getattr(self, f.name)) for f in fields(self) if f.type != _LIST}

    def summary(self) -> str:
        return " ".join(f"{k}={v}" for k, v in self.as_dict().items())

    #: Up to 32 of the unknown ids seen, as ``0x1A3`` (``x`` suffix: extended), sorted.
    unknown_id_list: list[str] = field(default_factory=list)


def describe_error(arbitration_id: int) -> str:
    """Names of the error classes set in an error frame's id (python-can/SocketCAN)."""
    names = [name for bit, name in _ERR_CLASSES if arbitration_id & bit]
    return ",".join(names) if names else f"0x{arbitration_id:X}"


@dataclass
class _Pending:
    """Notes waiting for their once-a-second ``bus`` event."""

    first_seen: set[str] = field(default_factory=set)
    counts: dict[str, int] = field(default_factory=dict)
    last_detail: dict[str, str] = field(default_factory=dict)
    last_emit_ns: dict[str, int] = field(default_factory=dict)


class RigDecoder:
    """Stateful decoder of one recording. Feed frames in arrival order, take blocks."""

    def __init__(
        self,
        codec: RigCodec,
        *,
        default_rate_hz: float = 1000.0,
        hold_s: float = 1.5,
        pace_hold_s: float = 2.0,
        note_interval_s: float = 1.0,
    ) -> None:
        self.codec = codec
        self.counters = BusCounters()
        self.rate_hz = default_rate_hz
        self.hold_ns = int(hold_s * 1e9)
        self.pace_hold_ns = int(pace_hold_s * 1e9)
        #: How many times as fast as the declared rate the ticks arrive (``_timebase``);
        #: None until measured on the first rows.
        self.arrival_speed: float | None = None
        self._pace_since_ns: int | None = None
        self._watch: tuple[list[int], list[int]] = ([], [])  # ticks, arrivals
        self.note_ns = int(note_interval_s * 1e9)
        self.controller: str | None = None
        self.params: dict[str, float] = {}
        self.dbc_version: int | None = None
        self.bus_off = False
        self.rig_stopped = False
        self._ids = codec.ids
        self._a, self._b = self._ids["ControllerStateA"], self._ids["ControllerStateB"]
        self._len = {name: codec.length(name) for name in codec.ids}
        self._extended = {codec.ids[n]: codec.extended(n) for n in codec.ids}
        self._sig = codec.state
        self._unknown: set[tuple[int, bool]] = set()
        # rows as [tick, time_ns, then the six fields]: ints stay Python ints (exact ns)
        self._rows: list[list[float]] = []
        self._open: list[float] | None = None  # row with part A, waiting for part B
        self._prev_taken: int | None = None
        self._last_tick: int | None = None
        self._last_time_ns = 0
        self._synced = False
        self._first_row_ns: int | None = None
        self._nozzles: list[tuple[int, int, int]] = []
        self._nozzle_ticks: list[int | None] = []  # the tick each change came with
        self._last_nozzles: tuple[int, int] | None = None
        self._events: list[TrialEvent] = []
        # (index in _events, the event's tick, the tick it arrived with)
        self._event_ticks: list[tuple[int, int, int | None]] = []
        self.clock = SampleClock()
        self._frames: list[CanFrame] = []
        self._text: dict[str, object] | None = None
        self._pending = _Pending()

    # -- notes ---------------------------------------------------------------------------
    def note(self, time_ns: int, category: str, detail: str) -> None:
        """Count a ``bus`` finding; the first of a category is logged at once, the rest
        once a second as a count."""
        p = self._pending
        if category not in p.first_seen:
            p.first_seen.add(category)
            p.last_emit_ns[category] = time_ns
            self._events.append(TrialEvent(time_ns, "bus", f"{category}: {detail}"))
            return
        p.counts[category] = p.counts.get(category, 0) + 1
        p.last_detail[category] = detail

    def _flush_notes(self, now_ns: int, *, force: bool = False) -> None:
        p = self._pending
        for category in list(p.counts):
            if force or now_ns - p.last_emit_ns.get(category, 0) >= self.note_ns:
                n = p.counts.pop(category)
                last = p.last_detail.pop(category)
                p.last_emit_ns[category] = now_ns
                self._events.append(
                    TrialEvent(now_ns, "bus", f"{category}: {n} more (last: {last})")
                )

    # -- frames --------------------------------------------------------------------------
    @property
    def announced(self) -> bool:
        """Whether the rig's heartbeat (controller kind) and every parameter have come."""
        return self.controller is not None and len(self.params) == len(CONFIG_PARAMS)

    def announced_metadata(self) -> dict[str, str]:
        """What the rig announced, as ``trial`` metadata strings (``nan``/``unknown``
        for what it has not): ``controller``, the parameters, ``sample_rate_hz`` (the
        DBC's cycle until a heartbeat gives it) and ``can_dbc_version``."""
        meta = {"controller": self.controller or "unknown"}
        for key, _ in CONFIG_PARAMS:
            meta[key] = _fmt(self.params.get(key, math.nan))
        meta["sample_rate_hz"] = _fmt(self.rate_hz)
        meta["can_dbc_version"] = str(self.dbc_version) if self.dbc_version else "unknown"
        return meta

    def feed(self, frame: CanFrame) -> None:
        c = self.counters
        c.frames += 1
        self._frames.append(frame)
        t = frame.time_ns
        if frame.is_error_frame:
            c.error_frames += 1
            what = describe_error(frame.arbitration_id)
            if frame.arbitration_id & CAN_ERR_BUSOFF:
                self.bus_off = True
            self.note(t, "error frame", what)
            return
        name = self.codec.by_id.get(frame.arbitration_id)
        if name is None or self._extended[frame.arbitration_id] != frame.is_extended_id:
            c.unknown_frames += 1
            key = (frame.arbitration_id, frame.is_extended_id)
            if key not in self._unknown:
                self._unknown.add(key)
                c.unknown_ids += 1
                if len(c.unknown_id_list) < 32:
                    c.unknown_id_list.append(
                        f"0x{frame.arbitration_id:X}{'x' if frame.is_extended_id else ''}"
                    )
            self.note(t, "unknown id", f"0x{frame.arbitration_id:X}")
            return
        if frame.is_remote_frame:
            c.remote_frames += 1
            self.note(t, "remote frame", f"{name} (0x{frame.arbitration_id:X})")
            return
        if len(frame.data) != self._len[name]:
            c.malformed_frames += 1
            self.note(
                t,
                "malformed frame",
                f"{name} with {len(frame.data)} bytes, expected {self._len[name]}",
            )
            return
        c.rig_frames += 1
        raw = self.codec.decode(name, frame.data)
        if frame.arbitration_id == self._a:
            self._on_a(t, raw)
        elif frame.arbitration_id == self._b:
            self._on_b(t, raw)
        elif name == "RigStatus":
            self._on_status(t, raw)
        elif name == "RigConfig":
            self._on_config(t, raw)
        elif name == "NozzleState":
            self._on_nozzles(t, raw)
        elif name == "EventHeader":
            self._on_event_header(t, raw)
        elif name == "EventText":
            self._on_event_text(t, raw)

    def _phys(self, field_name: str, raw: int) -> float:
        sig = self._sig[field_name]
        if raw == sig.raw_min or raw == sig.raw_max:
            self.counters.saturated_values += 1
        return sig.to_physical(int(raw))

    def _unwrap(self, t: int, low: int, modulus: int) -> int:
        """The tick ≡ ``low`` (mod ``modulus``) nearest to the one expected at time ``t``."""
        if self._last_tick is None:
            return low
        elapsed = max(1, round((t - self._last_time_ns) * 1e-9 * self.rate_hz))
        expected = self._last_tick + elapsed
        tick = expected - ((expected - low) % modulus)
        if expected - tick > modulus // 2:
            tick += modulus
        while tick <= self._last_tick:
            tick += modulus
        return tick

    def _on_a(self, t: int, raw: Mapping[str, int]) -> None:
        if self._open is not None:  # part B of the previous tick never came
            self._finish(self._open, partial=True)
        low = int(raw["TickLow16"])
        if self._last_tick is not None and (low - self._last_tick) % 65536 == 0:
            self.counters.duplicate_ticks += 1
            self.note(t, "duplicate tick", str(self._last_tick))
            self._open = None
            return
        tick = self._unwrap(t, low, 65536)
        self._open = [
            tick,
            t,
            self._phys("pressure_bar", raw["Pressure"]),
            self._phys("setpoint_bar", raw["Setpoint"]),
            self._phys("voltage_v", raw["Voltage"]),
            _NAN,
            _NAN,
            _NAN,
        ]
        self._last_tick, self._last_time_ns = tick, t

    def _on_b(self, t: int, raw: Mapping[str, int]) -> None:
        low = int(raw["TickLow8"])
        row = self._open
        if row is None or int(row[0]) % 256 != low:
            if row is not None:
                self._finish(row, partial=True)
                self._open = None
            if self._last_tick is not None and (low - self._last_tick) % 256 == 0:
                # part B of a tick whose part A was already finished without it: late B
                self.counters.duplicate_ticks += 1
                self.note(t, "duplicate tick", f"part B of {self._last_tick}")
                return
            tick = self._unwrap(t, low, 256)
            row = [tick, t, _NAN, _NAN, _NAN, _NAN, _NAN, _NAN]
            self._last_tick, self._last_time_ns = tick, t
            partial = True
        else:
            partial = False
        row[5] = self._phys("angle_est_deg", raw["AngleEst"])
        row[6] = self._phys("angle_meas_deg", raw["AngleMeas"])
        row[7] = self._phys("sliding_deg", raw["Sliding"])
        self._open = None
        self._finish(row, partial=partial)

    def _finish(self, row: list[float], *, partial: bool) -> None:
        c = self.counters
        tick = int(row[0])
        if partial:
            c.partial_ticks += 1
            self.note(int(row[1]), "partial tick", f"tick {tick} lacks part A or B")
        prev = int(self._rows[-1][0]) if self._rows else self._prev_taken
        if prev is not None and tick > prev + 1:
            c.lost_ticks += tick - prev - 1
            self.note(int(row[1]), "lost ticks", f"{tick - prev - 1} after tick {prev}")
        c.ticks += 1
        if self._first_row_ns is None:
            self._first_row_ns = int(row[1])
        self._rows.append(row)

    def _on_status(self, t: int, raw: Mapping[str, int]) -> None:
        rate = self.codec.sample_rate.to_physical(int(raw["SampleRate"]))
        if rate > 0:
            self.rate_hz = rate
        self.dbc_version = int(raw["DbcVersion"])
        code = int(raw["ControllerKind"])
        self.controller = CONTROLLER_KINDS[code] if code < len(CONTROLLER_KINDS) else "unknown"
        abs_tick = int(raw["Tick"])
        if self._last_tick is None:
            self._synced = True
            self._last_tick, self._last_time_ns = abs_tick - 1, t
            return
        # The heartbeat of tick H comes just before part A of tick H: predict H from the
        # last tick and the time since (lost ticks included).
        elapsed = max(1, round((t - self._last_time_ns) * 1e-9 * self.rate_hz))
        predicted = self._last_tick + elapsed
        if not self._synced:
            self._synced = True
            shift = 65536 * round((abs_tick - predicted) / 65536)
            if shift:
                self._shift_ticks(shift)
            return
        if abs(abs_tick - predicted) > max(1000.0, self.rate_hz):
            self.counters.tick_jumps += 1
            self.note(t, "tick jump", f"heartbeat says {abs_tick}, expected {predicted}")
            self._last_tick, self._last_time_ns = abs_tick - 1, t

    def _tick_now(self) -> int | None:
        """The tick a frame arriving now belongs to: the open one, else the next (the
        rig sends a tick's other frames just before its part A)."""
        if self._last_tick is None:
            return None
        return self._last_tick if self._open is not None else self._last_tick + 1

    def _shift_ticks(self, shift: int) -> None:
        self._nozzle_ticks = [t if t is None else t + shift for t in self._nozzle_ticks]
        self._event_ticks = [(i, k, t if t is None else t + shift) for i, k, t in self._event_ticks]
        for row in self._rows:
            row[0] += shift
        if self._open is not None:
            self._open[0] += shift
        if self._last_tick is not None:
            self._last_tick += shift

    def _on_config(self, t: int, raw: Mapping[str, float]) -> None:
        pid = int(raw["ParamId"])
        if pid < len(CONFIG_PARAMS):
            key, sig = CONFIG_PARAMS[pid]
            if sig in raw:
                self.params[key] = float(raw[sig])

    def _on_nozzles(self, t: int, raw: Mapping[str, int]) -> None:
        state = (int(raw["OpenMask"]), int(raw["Sections"]))
        if state != self._last_nozzles:
            self._last_nozzles = state
            self._nozzles.append((t, *state))
            self._nozzle_ticks.append(self._tick_now())

    def _on_event_header(self, t: int, raw: Mapping[str, int]) -> None:
        if self._text is not None:
            self._drop_text(t, "a new event began before the text of the last one ended")
        length = int(raw["TextLength"])
        self._text = {
            "seq": int(raw["EventSeq"]),
            "time_ns": t,
            "length": length,
            "tick": int(raw["EventTick"]),
            "near": self._tick_now(),
            "chunks": {},
        }
        if length == 0:
            self._emit_text()

    def _on_event_text(self, t: int, raw: Mapping[str, int]) -> None:
        txt = self._text
        if txt is None or int(raw["EventSeq"]) != txt["seq"]:
            self.counters.malformed_frames += 1
            self.note(t, "malformed frame", "EventText without its EventHeader")
            return
        chunks = txt["chunks"]
        assert isinstance(chunks, dict)
        chunks[int(raw["ChunkIndex"])] = int(raw["TextBytes"]).to_bytes(TEXT_CHUNK_BYTES, "little")
        length = txt["length"]
        assert isinstance(length, int)
        if len(chunks) * TEXT_CHUNK_BYTES >= length:
            self._emit_text()

    def _drop_text(self, t: int, why: str) -> None:
        self.counters.malformed_frames += 1
        self.note(t, "malformed event", why)
        self._text = None

    def _emit_text(self) -> None:
        txt = self._text
        assert txt is not None
        self._text = None
        chunks = txt["chunks"]
        length, time_ns = txt["length"], txt["time_ns"]
        assert isinstance(chunks, dict) and isinstance(length, int) and isinstance(time_ns, int)
        n = -(-length // TEXT_CHUNK_BYTES)
        if sorted(chunks) != list(range(n)):
            self._drop_text(time_ns, "text chunks missing or out of range")
            return
        data = b"".join(chunks[i] for i in range(n))[:length]
        kind, sep, detail = data.decode("utf-8", errors="replace").partition("\n")
        if not sep or not kind:
            self.counters.malformed_frames += 1
            self.note(time_ns, "malformed event", "text is not kind LF detail")
        self.counters.events += 1
        tick, near = txt["tick"], txt["near"]
        assert isinstance(tick, int) and (near is None or isinstance(near, int))
        self._event_ticks.append((len(self._events), tick, near))
        self._events.append(TrialEvent(time_ns, kind or "other", detail))
        if kind == "stop":
            self.rig_stopped = True

    # -- blocks --------------------------------------------------------------------------
    def take_block(self, now_ns: int, *, final: bool = False, cut: bool = False) -> Block:
        """Everything decoded since the last call. ``final`` also closes open state.

        ``cut`` (with ``final``): the recording ends by the recorder's or the rig's choice
        (an interrupt, the rig's stop), not because the bus failed. A last tick still
        waiting for its part B is then one the end cut in two, not one the bus lost: it is
        left out of the state and of ``partial_ticks`` (its frame is in ``frames``).
        Without ``cut`` (a fault) it is logged as a partial tick, as one mid-recording is.
        """
        if final and self._open is not None:
            if not cut:
                self._finish(self._open, partial=True)
            self._open = None
        hold = (
            not final
            and not self._synced
            and self._first_row_ns is not None
            and now_ns - self._first_row_ns < self.hold_ns
        )
        if not self._synced and self._first_row_ns is not None and (final or not hold):
            self._synced = True
            self.note(
                now_ns,
                "no heartbeat",
                "no RigStatus frame: ticks unwrapped from the first 16-bit counter",
            )
        period_ns = round(1e9 / self.rate_hz)
        waiting = self._rows or self._event_ticks or self._nozzles  # stamped in rig time
        if not hold and waiting and self.arrival_speed is None:
            hold = not self._check_pace(now_ns, period_ns, final=final)
        block = Block(frames=self._frames)
        self._frames = []
        if hold:  # rows, and what is stamped like them, wait for the time base
            return block
        self._flush_notes(now_ns, force=final)
        block.events = self._events
        event_ticks, nozzle_ticks = self._event_ticks, self._nozzle_ticks
        self._events, self._event_ticks, self._nozzle_ticks = [], [], []
        stamped: dict[int, int] = {}
        if self._rows:
            rows = self._rows
            ticks, arrivals = [int(r[0]) for r in rows], [int(r[1]) for r in rows]
            off_speed = (
                None if self.clock.rig_time else self._watch_pace(ticks, arrivals, period_ns)
            )
            times = self.clock.stamp(ticks, arrivals, period_ns)
            if off_speed is not None:
                block.events.append(self._time_base_note(off_speed, times[0], period_ns))
            stamped = dict(zip(ticks, times, strict=True))
            state = np.zeros(len(rows), dtype=STATE_DTYPE)
            state["tick"] = np.array(ticks, dtype=np.int64).astype(np.uint64)
            state["time_ns"] = np.array(times, dtype=np.int64)
            values = np.array([r[2:] for r in rows], dtype=np.float64)
            for i, name in enumerate(_FIELDS):
                state[name] = values[:, i]
            self._prev_taken = int(rows[-1][0])
            self._rows = []
            block.state = state
        # A rig event carries its tick, a nozzle change comes with one: stamped like that
        # tick's state row (in the rig's time), unless the event's tick is not in the
        # numbering of the ticks around it (more than a second of ticks off).
        offset = self.clock.offset_ns

        def rig_time(tick: int | None) -> int | None:
            if tick is None:
                return None
            return stamped.get(tick, tick * period_ns + offset if offset is not None else None)

        if self._nozzles:
            nozzles = np.array(self._nozzles, dtype=NOZZLE_DTYPE)
            for i, tick in enumerate(nozzle_ticks):
                if (t := rig_time(tick)) is not None:
                    nozzles["time_ns"][i] = t
            block.nozzles = nozzles
            self._nozzles = []
        first_tick = min(stamped, default=self.clock.last_tick)
        for index, tick, arrived_near in event_ticks:
            # came before any tick was known (before the heartbeat): the first row's tick
            near = arrived_near if arrived_near is not None else first_tick
            t = rig_time(tick)
            if t is not None and near is not None and abs(tick - near) < self.rate_hz:
                block.events[index] = block.events[index]._replace(time_ns=t)
        return block

    def _check_pace(self, now_ns: int, period_ns: int, *, final: bool) -> bool:
        """Measure the pace of the held rows (``_timebase``); whether it is known now."""
        if self._pace_since_ns is None:
            self._pace_since_ns = now_ns
        waited = now_ns - self._pace_since_ns >= self.pace_hold_ns
        ticks, arrivals = [int(r[0]) for r in self._rows], [int(r[1]) for r in self._rows]
        speed = arrival_speed(ticks, arrivals, period_ns, final=final or waited)
        if speed is None:
            return False
        self.arrival_speed = speed
        if abs(speed - 1.0) > PACE_TOLERANCE:
            self.clock.rig_time = True  # the first row is stamped at its arrival, so is this
            self._events.append(
                self._time_base_note(speed, arrivals[0] if arrivals else now_ns, period_ns)
            )
        return True

    def _watch_pace(self, ticks: list[int], arrivals: list[int], period_ns: int) -> float | None:
        """The pace of the rows since the last window (``_timebase``): off, the clock
        keeps the rig's time from these rows on, and the speed is returned."""
        w_ticks, w_arrivals = self._watch
        if w_ticks and ticks and ticks[0] <= w_ticks[-1]:  # the rig restarted: start anew
            w_ticks.clear()
            w_arrivals.clear()
        w_ticks += ticks
        w_arrivals += arrivals
        if not w_ticks or w_ticks[-1] - w_ticks[0] < WATCH_WINDOW_TICKS:
            return None
        speed = arrival_speed(
            w_ticks,
            w_arrivals,
            period_ns,
            window_ticks=WATCH_WINDOW_TICKS,
            edge_ticks=WATCH_EDGE_TICKS,
        )
        w_ticks.clear()
        w_arrivals.clear()
        if speed is None or abs(speed - 1.0) <= PACE_TOLERANCE:
            return None
        self.arrival_speed = speed
        self.clock.rig_time = True
        return speed

    def _time_base_note(self, speed: float, at_ns: int, period_ns: int) -> TrialEvent:
        return TrialEvent(
            at_ns,
            "bus",
            f"time base: the ticks arrive {speed:.2g}× as fast as the rig's declared "
            f"{self.rate_hz:g} Hz (a replay or an emulation at another speed?): "
            f"/sprayer/state is stamped in the rig's time from here on, tick × {period_ns} "
            "ns; /can/frames keep the arrival times",
        )
