"""The rig's DBC codec: trial :class:`~trials.source.Block` ↔ CAN frames.

The layout comes from the DBC (``trials/rig.dbc`` unless another is given); this module
knows only the message and signal *names*, so a rig DBC with other ids, bit positions or
scales works unchanged. cantools does the bit packing. Scaled state signals reserve one
raw value for "not available" (NaN): the most negative raw value of a signed signal, the
largest of an unsigned one; values outside the range are sent clamped (and counted by
the decoder as saturated).

:class:`RigEncoder` turns the blocks of a source (the simulator) into the frames the rig
would send, stamped with the source's own times; :class:`RigDecoder` (in ``decoder``)
does the reverse.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any, Final

import cantools
import numpy as np
from cantools.database.can import Database, Message

from trials.contract import designed_value
from trials.errors import TrialError
from trials.source import Block, CanFrame

__all__ = [
    "CONFIG_PARAMS",
    "CONTROLLER_KINDS",
    "DBC_VERSION",
    "STATE_SIGNALS",
    "BusLoad",
    "DbcError",
    "RigCodec",
    "RigEncoder",
    "ScaledSignal",
    "default_dbc_path",
    "frame_bits",
    "rig_bus_load",
]

#: The layout version this code writes in ``RigStatus.DbcVersion``.
DBC_VERSION: Final = 1

#: State field → (message name, signal name).
STATE_SIGNALS: Final = {
    "pressure_bar": ("ControllerStateA", "Pressure"),
    "setpoint_bar": ("ControllerStateA", "Setpoint"),
    "voltage_v": ("ControllerStateA", "Voltage"),
    "angle_est_deg": ("ControllerStateB", "AngleEst"),
    "angle_meas_deg": ("ControllerStateB", "AngleMeas"),
    "sliding_deg": ("ControllerStateB", "Sliding"),
}
#: ``RigConfig`` multiplexer value → (metadata key, signal name).
CONFIG_PARAMS: Final = (
    ("E", "E"),
    ("a", "A"),
    ("h_hat_s", "HHat"),
    ("u_d_deg_s", "Ud"),
    ("Km_deg_per_vs", "Km"),
    ("c0_v", "C0"),
    ("c1_v", "C1"),
    ("h_min_s", "HMin"),
    ("h_max_s", "HMax"),
)
#: ``RigStatus.ControllerKind`` codes.
CONTROLLER_KINDS: Final = ("smc", "pid", "open_loop")
_UNKNOWN_CODE: Final = 255
#: ``EventHeader.EventKind`` codes (the text always carries the exact kind).
EVENT_KIND_CODES: Final = {
    "start": 0,
    "stop": 1,
    "setpoint": 2,
    "nozzles": 3,
    "pump": 4,
    "annotation": 5,
    "fault": 6,
    "bus": 7,
}
TEXT_CHUNK_BYTES: Final = 6
MAX_TEXT_BYTES: Final = 255 * TEXT_CHUNK_BYTES

_REQUIRED: Final = {
    "ControllerStateA": ("TickLow16", "Pressure", "Setpoint", "Voltage"),
    "ControllerStateB": ("TickLow8", "AngleEst", "AngleMeas", "Sliding"),
    "NozzleState": ("OpenMask", "Sections"),
    "EventHeader": ("EventSeq", "EventKind", "TextLength", "EventTick"),
    "EventText": ("EventSeq", "ChunkIndex", "TextBytes"),
    "RigStatus": ("Tick", "SampleRate", "DbcVersion", "ControllerKind"),
    "RigConfig": ("ParamId", *(s for _, s in CONFIG_PARAMS)),
}


class DbcError(TrialError, ValueError):
    """The DBC cannot be read, or lacks a message or signal the rig protocol needs."""


def default_dbc_path() -> Path:
    """The rig DBC shipped with the package (``trials/rig.dbc``)."""
    return Path(str(resources.files("trials") / "rig.dbc"))


@dataclass(frozen=True)
class ScaledSignal:
    """A scaled integer signal: physical = raw · scale + offset; ``nan_raw`` = not available."""

    name: str
    scale: float
    offset: float
    raw_min: int
    raw_max: int
    nan_raw: int

    def to_raw(self, values: np.ndarray) -> np.ndarray:
        """Quantise (round to nearest), clamp to the range, NaN → ``nan_raw``; int64."""
        x = np.asarray(values, dtype=np.float64)
        nan = np.isnan(x)
        scaled = np.rint((np.where(nan, 0.0, x) - self.offset) / self.scale)
        raw = np.clip(
            np.nan_to_num(scaled, posinf=self.raw_max, neginf=self.raw_min),
            self.raw_min,
            self.raw_max,
        ).astype(np.int64)
        raw[nan] = self.nan_raw
        out: np.ndarray = raw
        return out

    def to_physical(self, raw: int) -> float:
        return math.nan if raw == self.nan_raw else raw * self.scale + self.offset

    @property
    def resolution(self) -> float:
        """One raw step in physical units (the quantisation error is at most half of it)."""
        return abs(self.scale)


def _scaled(signal: Any) -> ScaledSignal:
    n = int(signal.length)
    if signal.is_signed:
        nan_raw, lo, hi = -(1 << (n - 1)), -(1 << (n - 1)) + 1, (1 << (n - 1)) - 1
    else:
        nan_raw, lo, hi = (1 << n) - 1, 0, (1 << n) - 2
    return ScaledSignal(
        name=signal.name,
        scale=float(signal.scale),
        offset=float(signal.offset),
        raw_min=lo,
        raw_max=hi,
        nan_raw=nan_raw,
    )


class RigCodec:
    """The rig protocol as read from a DBC file. Raises :class:`DbcError`."""

    def __init__(self, dbc: str | Path | None = None) -> None:
        path = Path(dbc) if dbc is not None else default_dbc_path()
        try:
            db = cantools.database.load_file(str(path), strict=True)
        except FileNotFoundError:
            raise DbcError(f"{path}: no such DBC file") from None
        except (OSError, UnicodeDecodeError) as exc:
            raise DbcError(f"{path}: cannot read DBC ({exc})") from None
        except Exception as exc:  # cantools raises its own ParseError and plain errors
            raise DbcError(f"{path}: not a valid DBC ({exc})") from None
        if not isinstance(db, Database):
            raise DbcError(f"{path}: not a CAN database")
        self.path = path
        self.db = db
        self.messages: dict[str, Message] = {}
        for name, signals in _REQUIRED.items():
            try:
                msg = db.get_message_by_name(name)
            except KeyError:
                raise DbcError(f"{path}: no message {name} (the rig protocol needs it)") from None
            have = {s.name for s in msg.signals}
            missing = [s for s in signals if s not in have]
            if missing:
                raise DbcError(f"{path}: message {name} lacks signal {missing[0]}")
            if msg.is_extended_frame and msg.frame_id > 0x1FFFFFFF:
                raise DbcError(f"{path}: message {name} has an invalid id")
            self.messages[name] = msg
        self.state: dict[str, ScaledSignal] = {
            field: _scaled(self.messages[m].get_signal_by_name(s))
            for field, (m, s) in STATE_SIGNALS.items()
        }
        #: RigStatus.SampleRate with the DBC's own scale (a user DBC may scale it otherwise).
        self.sample_rate = _scaled(self.messages["RigStatus"].get_signal_by_name("SampleRate"))
        self.ids: dict[str, int] = {n: m.frame_id for n, m in self.messages.items()}
        self.by_id: dict[int, str] = {m.frame_id: n for n, m in self.messages.items()}
        ids = list(self.ids.values())
        if len(set(ids)) != len(ids):
            raise DbcError(f"{path}: two rig messages share one id")

    def extended(self, name: str) -> bool:
        return bool(self.messages[name].is_extended_frame)

    def length(self, name: str) -> int:
        return int(self.messages[name].length)

    def encode(self, name: str, raw: Mapping[str, Any]) -> bytes:
        """Pack raw (unscaled) signal values; floats for float signals."""
        return bytes(self.messages[name].encode(dict(raw), scaling=False, strict=False))

    def decode(self, name: str, data: bytes) -> dict[str, Any]:
        """Unpack raw values; raises cantools' DecodeError on a wrong length."""
        out = self.messages[name].decode(
            data, decode_choices=False, scaling=False, allow_truncated=False
        )
        return dict(out)  # type: ignore[arg-type]


def _param_value(metadata: Mapping[str, str], key: str) -> float:
    """``key`` as the rig's controller is configured: of u_d, Km, c0, c1 the values the
    simulated controller was designed with (``controller_design_KEY``), not the plant's."""
    try:
        return float(designed_value(metadata, key) or "nan")
    except ValueError:
        return math.nan


class RigEncoder:
    """What the rig's controller puts on the bus, built from a source's blocks.

    Per tick: ``ControllerStateA`` then ``ControllerStateB``; at the first tick and once
    a second before them: ``RigStatus``, all ``RigConfig`` parameters, ``NozzleState``;
    an event as ``EventHeader`` + ``EventText`` frames at its time; a nozzle change as a
    ``NozzleState`` frame at its time. Frames carry the source's own ``time_ns``.
    """

    def __init__(
        self,
        codec: RigCodec,
        *,
        metadata: Mapping[str, str],
        sample_rate_hz: float,
        channel: str = "",
    ) -> None:
        self.codec = codec
        self.channel = channel
        self.rate_hz = float(sample_rate_hz)
        self.ticks_per_status = max(1, round(self.rate_hz))
        kind = metadata.get("controller", "")
        self.kind_code = CONTROLLER_KINDS.index(kind) if kind in CONTROLLER_KINDS else _UNKNOWN_CODE
        self.params = [
            (i, sig, _param_value(metadata, key)) for i, (key, sig) in enumerate(CONFIG_PARAMS)
        ]
        self.nozzles: tuple[int, int] | None = None
        self.event_seq = 0
        self.clipped_values = 0
        self._started = False

    def _frame(self, time_ns: int, name: str, data: bytes) -> CanFrame:
        return CanFrame(
            time_ns=int(time_ns),
            arbitration_id=self.codec.ids[name],
            is_extended_id=self.codec.extended(name),
            is_error_frame=False,
            is_remote_frame=False,
            dlc=len(data),
            data=data,
            channel=self.channel,
        )

    def _periodic(self, time_ns: int, tick: int) -> list[CanFrame]:
        c = self.codec
        out = [
            self._frame(
                time_ns,
                "RigStatus",
                c.encode(
                    "RigStatus",
                    {
                        "Tick": tick & 0xFFFFFFFF,
                        "SampleRate": int(c.sample_rate.to_raw(np.array([self.rate_hz]))[0]),
                        "DbcVersion": DBC_VERSION,
                        "ControllerKind": self.kind_code,
                    },
                ),
            )
        ]
        for param_id, sig, value in self.params:
            out.append(
                self._frame(
                    time_ns, "RigConfig", c.encode("RigConfig", {"ParamId": param_id, sig: value})
                )
            )
        if self.nozzles is not None:
            out.append(self._nozzle_frame(time_ns, *self.nozzles))
        return out

    def _nozzle_frame(self, time_ns: int, mask: int, sections: int) -> CanFrame:
        data = self.codec.encode("NozzleState", {"OpenMask": mask, "Sections": sections})
        return self._frame(time_ns, "NozzleState", data)

    def event_frames(self, time_ns: int, tick: int, kind: str, detail: str) -> list[CanFrame]:
        """The frames of one event (text = kind LF detail, cut to 1530 bytes)."""
        text = f"{kind}\n{detail}".encode()[:MAX_TEXT_BYTES]
        seq = self.event_seq
        self.event_seq = (seq + 1) & 0xFF
        c = self.codec
        header = c.encode(
            "EventHeader",
            {
                "EventSeq": seq,
                "EventKind": EVENT_KIND_CODES.get(kind, _UNKNOWN_CODE),
                "TextLength": len(text),
                "EventTick": max(0, tick) & 0xFFFFFFFF,
            },
        )
        out = [self._frame(time_ns, "EventHeader", header)]
        for index, start in enumerate(range(0, len(text), TEXT_CHUNK_BYTES)):
            chunk = text[start : start + TEXT_CHUNK_BYTES].ljust(TEXT_CHUNK_BYTES, b"\0")
            data = c.encode(
                "EventText",
                {
                    "EventSeq": seq,
                    "ChunkIndex": index,
                    "TextBytes": int.from_bytes(chunk, "little"),
                },
            )
            out.append(self._frame(time_ns, "EventText", data))
        return out

    def frames(self, block: Block) -> list[CanFrame]:
        """All frames for one block, in send order (time, then the rig's order)."""
        state = block.state
        n = len(state)
        times = state["time_ns"].astype(np.int64)
        ticks = state["tick"].astype(np.int64)
        raw = {}
        for field, sig in self.codec.state.items():
            values = state[field]
            r = sig.to_raw(values)
            finite = np.isfinite(values)
            self.clipped_values += int(
                np.count_nonzero(finite & ((r == sig.raw_min) | (r == sig.raw_max)))
            )
            raw[field] = r.tolist()
        # Sparse items, each with the index of the first tick at or after its time: they
        # are sent before that tick's state frames, as the rig's controller would.
        sparse: list[tuple[int, int, list[CanFrame]]] = []
        order = 0
        for ev in block.events:
            i = int(np.searchsorted(times, ev.time_ns, side="left"))
            tick = int(ticks[i]) if i < n else (int(ticks[-1]) + 1 if n else 0)
            sparse.append((i, order, self.event_frames(ev.time_ns, tick, ev.kind, ev.detail)))
            order += 1
        for row in block.nozzles:
            i = int(np.searchsorted(times, row["time_ns"], side="left"))
            mask, sections = int(row["open_mask"]), int(row["sections"])
            self.nozzles = (mask, sections)
            sparse.append((i, order, [self._nozzle_frame(int(row["time_ns"]), mask, sections)]))
            order += 1
        sparse.sort(key=lambda item: (item[0], item[1]))
        c = self.codec
        enc_a, enc_b = c.messages["ControllerStateA"], c.messages["ControllerStateB"]
        out: list[CanFrame] = []
        k = 0
        tick_list, time_list = ticks.tolist(), times.tolist()
        p, sp, v = raw["pressure_bar"], raw["setpoint_bar"], raw["voltage_v"]
        ae, am, s = raw["angle_est_deg"], raw["angle_meas_deg"], raw["sliding_deg"]
        for i in range(n):
            tick, t = tick_list[i], time_list[i]
            while k < len(sparse) and sparse[k][0] <= i:
                out.extend(sparse[k][2])
                k += 1
            if tick % self.ticks_per_status == 0 or not self._started:
                self._started = True
                out.extend(self._periodic(t, tick))
            a = enc_a.encode(
                {"TickLow16": tick & 0xFFFF, "Pressure": p[i], "Setpoint": sp[i], "Voltage": v[i]},
                scaling=False,
                strict=False,
            )
            b = enc_b.encode(
                {"TickLow8": tick & 0xFF, "AngleEst": ae[i], "AngleMeas": am[i], "Sliding": s[i]},
                scaling=False,
                strict=False,
            )
            out.append(self._frame(t, "ControllerStateA", bytes(a)))
            out.append(self._frame(t, "ControllerStateB", bytes(b)))
        for item in sparse[k:]:
            out.extend(item[2])
        return out


def frame_bits(data_bytes: int, *, extended: bool = False, worst_case: bool = True) -> int:
    """Bits one classic CAN data frame occupies on the wire, inter-frame space included.

    Nominal: 47 + 8·n bits (standard id) or 67 + 8·n (extended). Worst case adds a stuff
    bit for every 4 bits of the stuffed span after the first (SOF … CRC: 34 + 8·n bits,
    resp. 54 + 8·n): 135 bits for 8 bytes with a standard id (Tindell & Burns, 1994;
    Davis et al., 2007).
    """
    if not 0 <= data_bytes <= 8:
        raise ValueError(f"classic CAN carries 0..8 data bytes, got {data_bytes}")
    stuffed = (54 if extended else 34) + 8 * data_bytes
    bits = stuffed + 13  # CRC delimiter, ACK slot + delimiter, EOF, 3 bits of IFS
    return bits + ((stuffed - 1) // 4 if worst_case else 0)


@dataclass(frozen=True)
class BusLoad:
    """The rig stream's share of a bus: frames and bits a second."""

    frames_per_s: float
    bits_per_s_nominal: float
    bits_per_s_worst: float
    bitrate: int

    @property
    def nominal(self) -> float:
        return self.bits_per_s_nominal / self.bitrate

    @property
    def worst(self) -> float:
        return self.bits_per_s_worst / self.bitrate


def rig_bus_load(
    codec: RigCodec, *, sample_rate_hz: float = 1000.0, bitrate: int = 500_000
) -> BusLoad:
    """Load of the rig's cyclic traffic: parts A and B every tick; once a second
    ``RigStatus``, every ``RigConfig`` parameter and ``NozzleState`` (events are sparse
    and left out)."""
    per_s = [
        ("ControllerStateA", sample_rate_hz),
        ("ControllerStateB", sample_rate_hz),
        ("RigStatus", 1.0),
        ("RigConfig", float(len(CONFIG_PARAMS))),
        ("NozzleState", 1.0),
    ]
    frames = nominal = worst = 0.0
    for name, rate in per_s:
        n, ext = codec.length(name), codec.extended(name)
        frames += rate
        nominal += rate * frame_bits(n, extended=ext, worst_case=False)
        worst += rate * frame_bits(n, extended=ext, worst_case=True)
    return BusLoad(frames, nominal, worst, bitrate)
