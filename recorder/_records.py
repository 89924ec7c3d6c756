"""Vectorised MCAP message records with CDR bodies, for :mod:`recorder.writer`.

A fixed-layout topic's block of rows becomes MCAP message records in a few numpy array
assignments (one packed structured dtype lays out record head and CDR body together);
variable-size messages (events, CAN frames) are packed one by one with :mod:`struct`.
"""

from __future__ import annotations

import struct
from typing import Final

import numpy as np

from trials.contract import CDR_HEADER
from trials.source import CanFrame, TrialEvent

__all__ = ["FixedLayout", "Group", "Ragged", "event_cdr", "frame_cdr", "merge", "message_records"]

_NS_PER_S: Final = 1_000_000_000
#: Bytes of a message record before its data: opcode u8, length u64, channel u16,
#: sequence u32, log_time u64, publish_time u64.
MSG_HEAD_BYTES: Final = 1 + 8 + 2 + 4 + 8 + 8
_CDR_HEADER_U32: Final = int.from_bytes(CDR_HEADER, "little")
#: The MCAP opcode of a Message record (this module leaves mcap to the writer).
_OP_MESSAGE: Final = 0x05


class FixedLayout:
    """The packed record dtype of one fixed-size topic: MCAP message record + CDR body.

    CDR aligns each primitive to its own size, counted from the end of the 4-byte
    encapsulation header; the stamp (int32 sec, uint32 nanosec) comes first.
    """

    def __init__(self, source_dtype: np.dtype, *, channel_id: int) -> None:
        names = ["op", "length", "channel", "sequence", "log_time", "publish_time", "cdr"]
        formats: list[str | np.dtype] = ["u1", "<u8", "<u2", "<u4", "<u8", "<u8", "<u4"]
        offsets = [0, 1, 9, 11, 15, 23, 31]
        body_start = MSG_HEAD_BYTES + 4
        names += ["sec", "nanosec"]
        formats += ["<i4", "<u4"]
        offsets += [body_start, body_start + 4]
        body = 8
        self.fields: tuple[str, ...] = tuple(n for n in source_dtype.names or () if n != "time_ns")
        for name in self.fields:
            ftype = source_dtype.fields[name][0].newbyteorder("<")  # type: ignore[index]
            align = min(ftype.itemsize, 8)
            body += -body % align
            names.append(name)
            formats.append(ftype)
            offsets.append(body_start + body)
            body += ftype.itemsize
        self.itemsize = body_start + body
        self.dtype = np.dtype(
            {"names": names, "formats": formats, "offsets": offsets, "itemsize": self.itemsize}
        )
        self.channel_id = channel_id
        self.length = self.itemsize - 9

    def rows(self, data: np.ndarray, times: np.ndarray, *, first_sequence: int) -> np.ndarray:
        """Records for ``data`` as a ``(n, itemsize)`` uint8 array."""
        out = np.empty(len(data), dtype=self.dtype)
        out["op"] = _OP_MESSAGE
        out["length"] = self.length
        out["channel"] = self.channel_id
        out["sequence"] = (first_sequence + np.arange(len(data), dtype=np.uint64)) & 0xFFFFFFFF
        out["log_time"] = times
        out["publish_time"] = times
        out["cdr"] = _CDR_HEADER_U32
        sec, nanosec = np.divmod(times, np.uint64(_NS_PER_S))
        out["sec"] = sec
        out["nanosec"] = nanosec
        for name in self.fields:
            out[name] = data[name]
        return out.view(np.uint8).reshape(len(data), self.itemsize)


def _cdr_string(value: str, offset: int) -> tuple[bytes, int]:
    """A CDR string at body ``offset``: padding to 4, uint32 length incl. NUL, bytes, NUL."""
    pad = -offset % 4
    raw = value.encode("utf-8")
    out = b"\0" * pad + struct.pack("<I", len(raw) + 1) + raw + b"\0"
    return out, offset + len(out)


def _stamp(time_ns: int) -> bytes:
    sec, nanosec = divmod(time_ns, _NS_PER_S)
    return struct.pack("<iI", sec, nanosec)


def event_cdr(event: TrialEvent) -> bytes:
    kind, offset = _cdr_string(event.kind, 8)
    detail, _ = _cdr_string(event.detail, offset)
    return CDR_HEADER + _stamp(event.time_ns) + kind + detail


def frame_cdr(frame: CanFrame) -> bytes:
    data = bytes(frame.data)
    head = struct.pack(
        "<I???B",
        frame.arbitration_id,
        frame.is_extended_id,
        frame.is_error_frame,
        frame.is_remote_frame,
        frame.dlc,
    )
    # uint8[] at body offset 16: uint32 count, then the bytes.
    seq = struct.pack("<I", len(data)) + data
    channel, _ = _cdr_string(frame.channel, 16 + len(seq))
    return CDR_HEADER + _stamp(frame.time_ns) + head + seq + channel


class Ragged:
    """Variable-size records laid end to end: ``flat`` bytes and each record's size."""

    def __init__(self, flat: np.ndarray, sizes: np.ndarray) -> None:
        self.flat = flat
        self.sizes = sizes

    def __len__(self) -> int:
        return len(self.sizes)


#: One topic's share of a block: log times, records (rows or ragged), channel ids.
Group = tuple[np.ndarray, "np.ndarray | Ragged", np.ndarray]


def message_records(
    times: np.ndarray, payloads: list[bytes], *, channel_id: int, first_sequence: int
) -> Ragged:
    """Message records (one by one: these topics are sparse) for CDR ``payloads``."""
    records = [
        struct.pack(
            "<BQHIQQ", _OP_MESSAGE, 22 + len(p), channel_id, (first_sequence + i) & 0xFFFFFFFF, t, t
        )
        + p
        for i, (t, p) in enumerate(zip(times.tolist(), payloads, strict=True))
    ]
    sizes = np.array([len(r) for r in records], dtype=np.int64)
    return Ragged(np.frombuffer(b"".join(records), dtype=np.uint8), sizes)


def merge(
    groups: list[Group],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Interleave the topics' records in time order (stable: ties keep topic order).

    Returns the record bytes (uint8), each record's start offset, log times and channels.
    """
    times = np.concatenate([g[0] for g in groups])
    chans = np.concatenate([g[2] for g in groups])
    order = np.argsort(times, kind="stable")
    fixed = [g[1] for g in groups if not isinstance(g[1], Ragged)]
    if len(fixed) == len(groups) and len({r.shape[1] for r in fixed}) == 1:
        rows = np.concatenate(fixed)
        if len(groups) > 1:
            rows = rows[order]
        size = rows.shape[1]
        starts = np.arange(len(rows), dtype=np.int64) * size
        return rows.reshape(-1), starts, times[order], chans[order]
    flats: list[np.ndarray] = []
    sizes: list[np.ndarray] = []
    for _, recs, _ in groups:
        if isinstance(recs, Ragged):
            flats.append(recs.flat)
            sizes.append(recs.sizes)
        else:
            flats.append(recs.reshape(-1))
            sizes.append(np.full(recs.shape[0], recs.shape[1], dtype=np.int64))
    flat = np.concatenate(flats)
    size = np.concatenate(sizes)
    src_start = np.concatenate(([0], np.cumsum(size)[:-1]))
    size_sorted = size[order]
    dst_start = np.concatenate(([0], np.cumsum(size_sorted)[:-1]))
    # Byte j of sorted record r comes from src_start[r] + j: one gather for all bytes.
    gather = np.repeat(src_start[order] - dst_start, size_sorted) + np.arange(len(flat))
    return flat[gather], dst_start.astype(np.int64), times[order], chans[order]
