"""Decoding the messages of one channel into columns (the loader's inner loop).

:class:`Channel` holds a topic's parsed schema and its growing output columns. Its fast
path gathers a whole chunk's messages of a fixed-size layout with numpy; its general path
decodes one message at a time through the schema (see :mod:`pipeline.loader`).
"""

from __future__ import annotations

import mmap
import struct
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from pipeline import _mcapscan as mc
from pipeline._printable import plain
from pipeline._ros2msg import PRIMITIVES, MessageDef, compile_decoder, fixed_dtype, parse_schema
from trials.errors import LogFormatError

__all__ = ["STAMP", "Channel", "lengths", "log_times", "windows"]

#: Columns at least this large (bytes, all fields of a channel) go in one mapping.
_ARENA_MIN_BYTES = 1 << 22
_MSG_HEAD = 31  # opcode u8, length u64, channel u16, sequence u32, log_time u64, publish u64
STAMP = ("stamp.sec", "stamp.nanosec")
#: The part of a Message record the fast path checks, up to the CDR encapsulation byte.
_HEAD = np.dtype(
    {
        "names": ["op", "len", "ch", "log_time", "enc"],
        "formats": ["u1", "<u8", "<u2", "<i8", "u1"],
        "offsets": [0, 1, 9, 15, _MSG_HEAD + 1],
        "itemsize": _MSG_HEAD + 2,
    }
)


@dataclass
class Columns:
    """Growable output columns of one channel (filled chunk by chunk)."""

    dtypes: dict[str, Any]
    capacity: int
    n: int = 0
    arrays: dict[str, np.ndarray] = field(default_factory=dict)

    def append(self, block: Mapping[str, np.ndarray]) -> None:
        m = len(block["time_ns"])
        if not self.arrays:
            self.arrays = _allocate(
                {k: (np.dtype(self.dtypes[k]), np.shape(v)[1:]) for k, v in block.items()},
                max(self.capacity, m),
            )
        if self.n + m > len(self.arrays["time_ns"]):
            # messages the index did not list (a chunk without its index): grow once
            new = max(2 * len(self.arrays["time_ns"]), self.n + m)
            for k, a in self.arrays.items():
                grown = np.empty((new, *a.shape[1:]), dtype=a.dtype)
                grown[: self.n] = a[: self.n]
                self.arrays[k] = grown
        for k, a in self.arrays.items():
            a[self.n : self.n + m] = block[k]
        self.n += m

    def finish(self) -> dict[str, np.ndarray]:
        return {k: a[: self.n] for k, a in self.arrays.items()}


def _allocate(fields: Mapping[str, tuple[np.dtype, tuple[int, ...]]], n: int) -> dict:
    """Empty columns of ``n`` rows; numeric ones share one pre-faulted anonymous mapping.

    Why: on a VM the first touch of fresh memory costs a page fault per 4 KiB, which for
    the ~0.5 GB of an hour's columns took longer than decoding them; MAP_POPULATE maps it
    in one call (measured 0.55 s against 1.05 s for 460 MB). The columns keep the mapping
    alive; it is freed with the last of them.
    """
    numeric = {k: v for k, v in fields.items() if v[0] != np.dtype(object)}
    sizes = {
        k: dt.itemsize * int(np.prod(shape, dtype=np.int64)) * n
        for k, (dt, shape) in numeric.items()
    }
    out: dict[str, np.ndarray] = {}
    total = sum(-(-size // 64) * 64 for size in sizes.values())
    arena: mmap.mmap | None = None
    # Small logs: plain numpy, nothing to gain; no anonymous mappings (Windows): the same.
    if total >= _ARENA_MIN_BYTES and hasattr(mmap, "MAP_ANONYMOUS"):
        flags = mmap.MAP_PRIVATE | mmap.MAP_ANONYMOUS | getattr(mmap, "MAP_POPULATE", 0)
        arena = mmap.mmap(-1, total, flags=flags)
    offset = 0
    for k, (dt, shape) in fields.items():
        if arena is not None and k in numeric:
            count = n * int(np.prod(shape, dtype=np.int64))
            flat = np.frombuffer(arena, dtype=dt, count=count, offset=offset)
            out[k] = flat.reshape((n, *shape))
            offset += -(-sizes[k] // 64) * 64
        else:
            out[k] = np.empty((n, *shape), dtype=dt)
    return out


class Channel:
    """Decodes the messages of one channel into :class:`Columns`."""

    def __init__(self, s: mc.Scan, ch: mc.ChannelRecord, *, fast: bool, capacity: int) -> None:
        where = f"{s.path}: topic {plain(ch.topic)}"
        schema = s.schemas.get(ch.schema_id)
        if schema is None:
            raise LogFormatError(f"{where} has no schema (schema id {ch.schema_id})")
        if schema.encoding != "ros2msg" or ch.message_encoding != "cdr":
            raise LogFormatError(
                f"{where} is {plain(schema.encoding or 'schemaless')}/"
                f"{plain(ch.message_encoding)}; "
                "this reader reads ros2msg/cdr"
            )
        text = schema.data.decode("utf-8", errors="replace")
        self.topic = ch.topic
        self.msg: MessageDef = parse_schema(schema.name, text, where=where)
        self.decoder = compile_decoder(self.msg)
        self.where = where
        lay = fixed_dtype(self.msg)
        self.payload: np.dtype | None = lay if fast else None
        dtypes: dict[str, Any] = {"time_ns": np.int64}
        for f in self.msg.fields:
            self._dtypes(f.name, f.type_name, f.array_len, f.sequence, dtypes)
        # The contract's stamp equals log_time: it is checked here, not kept as columns.
        self.has_stamp = all(k in dtypes for k in STAMP)
        if self.has_stamp:
            for k in STAMP:
                del dtypes[k]
        self.stamp_mismatches = 0
        self.dtypes = dtypes
        self.cols = Columns(dtypes, capacity)
        self.body = 22 + 4 + (lay.itemsize if lay is not None else 0)

    def _dtypes(self, name: str, tname: str, alen: int | None, seq: bool, out: dict) -> None:
        if tname in PRIMITIVES and not seq:
            out[name] = np.dtype(PRIMITIVES[tname][0])
        elif tname in PRIMITIVES or tname in ("string", "wstring") or seq or alen:
            out[name] = object
        else:
            for f in self.msg.types[tname]:
                self._dtypes(f"{name}.{f.name}", f.type_name, f.array_len, f.sequence, out)

    def add(self, buf: bytes | Any, u8: np.ndarray, offs: np.ndarray, cid: int) -> int:
        """Decode the messages at ``offs``; return the bytes their records cover."""
        if len(offs) == 0:
            return 0
        if self.payload is not None and self._add_fast(buf, u8, offs, cid):
            return len(offs) * (9 + self.body)
        return self._add_general(buf, offs)

    def _add_fast(self, buf: bytes | Any, u8: np.ndarray, offs: np.ndarray, cid: int) -> bool:
        assert self.payload is not None
        size = self.payload.itemsize
        if int(offs[-1]) + _MSG_HEAD + 4 + size > len(u8):
            return False  # shorter than the schema says: the general path will say why
        head = windows(buf, len(u8), _HEAD.itemsize)[offs].view(_HEAD).reshape(-1)
        # Every gathered row must be a message of this channel, little endian, of exactly
        # the size of the fixed layout; anything else goes through the general decoder.
        if not (
            np.all(head["op"] == mc.OP_MESSAGE)
            and np.all(head["ch"] == cid)
            and np.all(head["len"] == self.body)
            and np.all(head["enc"] & 1 == 1)
        ):
            return False
        # The payload gathered on its own lands 8-byte aligned (its fields are aligned
        # within it), which makes the column copies below several times faster.
        rows = windows(buf, len(u8), size)[offs + (_MSG_HEAD + 4)]
        rec = rows.view(self.payload).reshape(-1)
        block = {"time_ns": head["log_time"]}
        for n in self.dtypes:
            if n != "time_ns":
                block[n] = rec[n]
        if self.has_stamp:
            stamp_ns = rec["stamp.sec"].astype(np.int64) * 1_000_000_000 + rec["stamp.nanosec"]
            self.stamp_mismatches += int(np.count_nonzero(stamp_ns != block["time_ns"]))
        self.cols.append(block)
        return True

    def _add_general(self, buf: bytes | Any, offs: np.ndarray) -> int:
        names = [k for k in self.dtypes if k != "time_ns"]
        lists: dict[str, list[Any]] = {k: [] for k in names}
        times: list[int] = []
        covered = 0
        for off in offs.tolist():
            (length,) = struct.unpack_from("<Q", buf, off + 1)
            covered += 9 + length
            (t,) = struct.unpack_from("<q", buf, off + 15)
            try:
                d = self.decoder(buf, off + _MSG_HEAD, off + 9 + length)
            except LogFormatError as exc:
                raise mc.DamagedChunk(f"{plain(self.topic)} message at {t} ns: {exc}") from None
            times.append(t)
            if self.has_stamp and d["stamp.sec"] * 1_000_000_000 + d["stamp.nanosec"] != t:
                self.stamp_mismatches += 1
            for k in names:
                lists[k].append(d[k])
        block: dict[str, np.ndarray] = {"time_ns": np.asarray(times, dtype=np.int64)}
        for k in names:
            if self.dtypes[k] is object:
                arr = np.empty(len(times), dtype=object)
                for i, v in enumerate(lists[k]):
                    arr[i] = v  # element-wise: a list of equal-length arrays must stay 1-D
                block[k] = arr
            else:
                block[k] = np.asarray(lists[k], dtype=self.dtypes[k])
        self.cols.append(block)
        return covered


def windows(buf: bytes | Any, n: int, width: int) -> np.ndarray:
    """Every ``width``-byte window of ``buf`` as rows (a view: gathering rows copies)."""
    return np.ndarray((n - width + 1, width), dtype=np.uint8, buffer=buf, strides=(1, 1))


def lengths(buf: Any, n: int, offs: np.ndarray) -> np.ndarray:
    """The body lengths of the records at ``offs`` (int64)."""
    if len(offs) == 0:
        return np.zeros(0, dtype=np.int64)
    if int(offs.max()) + 9 > n:
        raise mc.DamagedChunk("a message index points past the end of its chunk")
    raw = windows(buf, n, 8)[offs + 1]
    lengths: np.ndarray = raw.view("<u8").reshape(-1).astype(np.int64)
    return lengths


def log_times(buf: Any, n: int, offs: np.ndarray) -> np.ndarray:
    """The ``log_time`` (int64 ns) of the Message records at ``offs``."""
    if len(offs) == 0:
        return np.zeros(0, dtype=np.int64)
    if int(offs.max()) + 23 > n:
        raise mc.DamagedChunk("a message index points past the end of its chunk")
    times: np.ndarray = windows(buf, n, 8)[offs + 15].view("<i8").reshape(-1)
    return times
