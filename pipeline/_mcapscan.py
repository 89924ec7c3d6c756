"""A record-level scan of an MCAP file: what is where, without decoding messages.

One forward pass over the top-level records (chunk contents are skipped by length)
finds the schemas and channels of the summary, every chunk with the message index
records that follow it, metadata, attachments, and where a damaged or unfinished file
stops being readable. The same pass serves finished and unfinished files: the data
section is the same, an unfinished one just lacks the ``DataEnd``/summary/footer tail.
Format: https://mcap.dev/spec (records are ``opcode u8, length u64, body``).
"""

from __future__ import annotations

import mmap
import struct
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import numpy as np
from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC

from trials.errors import LogFormatError

__all__ = [
    "MAGIC",
    "OP_CHANNEL",
    "OP_MESSAGE",
    "OP_SCHEMA",
    "ChannelRecord",
    "ChunkRef",
    "DamagedChunk",
    "Scan",
    "SchemaRecord",
    "decompress",
    "scan",
]

MAGIC: Final = MCAP0_MAGIC
# Plain ints: compared in the record loop and against numpy arrays.
_OP_HEADER, _OP_FOOTER = int(Opcode.HEADER), int(Opcode.FOOTER)
_OP_SCHEMA, _OP_CHANNEL, _OP_MESSAGE = int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)
_OP_CHUNK, _OP_MESSAGE_INDEX = int(Opcode.CHUNK), int(Opcode.MESSAGE_INDEX)
_OP_ATTACHMENT, _OP_STATISTICS = int(Opcode.ATTACHMENT), int(Opcode.STATISTICS)
_OP_METADATA, _OP_DATA_END = int(Opcode.METADATA), int(Opcode.DATA_END)
OP_MESSAGE, OP_SCHEMA, OP_CHANNEL = _OP_MESSAGE, _OP_SCHEMA, _OP_CHANNEL
_FOOTER_BYTES: Final = 9 + 20
_U16, _U32, _U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
_REC = struct.Struct("<BQ")


class DamagedChunk(LogFormatError):
    """One chunk cannot be read (corrupt data); the loader skips it with a warning."""


@dataclass(frozen=True)
class SchemaRecord:
    id: int
    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    id: int
    schema_id: int
    topic: str
    message_encoding: str


@dataclass
class ChunkRef:
    """A chunk: its compressed records at ``data_offset`` and its message indexes.

    ``indexed`` maps channel id → byte offsets of message records inside the
    uncompressed chunk (from the Message Index records that follow the chunk; empty when
    there are none, e.g. the last chunk of a killed recording).
    """

    file_offset: int
    data_offset: int
    compressed_size: int
    uncompressed_size: int
    compression: str
    start_time_ns: int
    end_time_ns: int
    #: CRC-32 of the uncompressed records; 0 when the writer did not compute one.
    uncompressed_crc: int = 0
    indexed: dict[int, np.ndarray] = field(default_factory=dict)


@dataclass
class Scan:
    """What :func:`scan` found. ``finished``: the file ends with a footer and magic."""

    path: Path
    file_size: int
    mm: mmap.mmap
    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    #: Message records outside any chunk: channel id → file offsets.
    loose: dict[int, list[int]] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    attachments: list[tuple[str, str, bytes]] = field(default_factory=list)
    #: Message counts per channel from the Statistics record (finished files only).
    statistics: dict[int, int] | None = None
    finished: bool = False
    #: Bytes at the end that no complete record covers (0 on a finished file).
    unreadable_bytes: int = 0
    #: Chunks skipped as damaged, with the reason (filled by the loader).
    damaged: list[tuple[ChunkRef, str]] = field(default_factory=list)
    #: Records whose fields could not be read: (file offset, opcode, reason).
    damaged_records: list[tuple[int, int, str]] = field(default_factory=list)

    def close(self) -> None:
        self.mm.close()


def _string(buf: mmap.mmap | bytes, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    return bytes(buf[pos : pos + n]).decode("utf-8", errors="replace"), pos + n


def _string_map(buf: mmap.mmap | bytes, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    end = pos + 4 + n
    pos += 4
    out: dict[str, str] = {}
    while pos < end:
        key, pos = _string(buf, pos)
        value, pos = _string(buf, pos)
        out[key] = value
    return out, end


def parse_schema_record(buf: mmap.mmap | bytes, pos: int) -> SchemaRecord:
    """The Schema record body at ``pos``."""
    (sid,) = _U16.unpack_from(buf, pos)
    name, pos = _string(buf, pos + 2)
    encoding, pos = _string(buf, pos)
    (n,) = _U32.unpack_from(buf, pos)
    return SchemaRecord(sid, name, encoding, bytes(buf[pos + 4 : pos + 4 + n]))


def parse_channel_record(buf: mmap.mmap | bytes, pos: int) -> ChannelRecord:
    """The Channel record body at ``pos``."""
    cid, schema_id = struct.unpack_from("<HH", buf, pos)
    topic, pos = _string(buf, pos + 4)
    encoding, pos = _string(buf, pos)
    return ChannelRecord(cid, schema_id, topic, encoding)


def _open(path: Path) -> tuple[mmap.mmap, int]:
    try:
        size = path.stat().st_size
        if path.is_dir():
            raise LogFormatError(f"{path}: is a folder, not an MCAP log")
        if size == 0:
            raise LogFormatError(f"{path}: empty file, not an MCAP log")
        with path.open("rb") as f:
            mm = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except FileNotFoundError:
        raise LogFormatError(f"{path}: no such file") from None
    except PermissionError:
        raise LogFormatError(f"{path}: permission denied") from None
    return mm, size


def scan(path: str | Path) -> Scan:
    """Scan ``path``; raise :class:`LogFormatError` when it is not a readable MCAP file."""
    path = Path(path)
    mm, size = _open(path)
    if mm[: min(size, 8)] != MAGIC[: min(size, 8)] or size < 8:
        mm.close()
        if size < 8:
            raise LogFormatError(f"{path}: truncated header ({size} bytes), not a whole MCAP log")
        raise LogFormatError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    out = Scan(path, size, mm)
    pos = 8
    if pos + 9 > size or mm[pos] != _OP_HEADER or pos + 9 + _U64.unpack_from(mm, 9)[0] > size:
        mm.close()
        raise LogFormatError(f"{path}: truncated header, the file stops before any data")
    last_chunk: ChunkRef | None = None
    in_summary = False
    while pos + 9 <= size:
        op, length = _REC.unpack_from(mm, pos)
        body = pos + 9
        if body + length > size or op == 0:
            break  # a record cut off by a kill, or zero-filled space: stop here
        try:
            if op == _OP_CHUNK:
                start_t, end_t, usize, crc = struct.unpack_from("<QQQI", mm, body)
                comp, p = _string(mm, body + 28)
                (csize,) = _U64.unpack_from(mm, p)
                last_chunk = ChunkRef(pos, p + 8, csize, usize, comp, start_t, end_t, crc)
                out.chunks.append(last_chunk)
            elif op == _OP_MESSAGE_INDEX:
                (cid,) = _U16.unpack_from(mm, body)
                (nbytes,) = _U32.unpack_from(mm, body + 2)
                if last_chunk is not None and nbytes:
                    pairs = np.frombuffer(mm, dtype="<u8", count=nbytes // 8, offset=body + 6)
                    last_chunk.indexed[cid] = np.sort(pairs[1::2].astype(np.int64))
                    del pairs  # a view into the mmap would keep it from closing
            elif op == _OP_SCHEMA:
                rec = parse_schema_record(mm, body)
                out.schemas.setdefault(rec.id, rec)
            elif op == _OP_CHANNEL:
                ch = parse_channel_record(mm, body)
                out.channels.setdefault(ch.id, ch)
            elif op == _OP_MESSAGE and not in_summary:
                (cid,) = _U16.unpack_from(mm, body)
                out.loose.setdefault(cid, []).append(pos)
                last_chunk = None
            elif op == _OP_METADATA:
                name, p = _string(mm, body)
                values, _ = _string_map(mm, p)
                out.metadata.setdefault(name, {}).update(values)  # a later record wins
            elif op == _OP_ATTACHMENT:
                name, p = _string(mm, body + 16)
                media, p = _string(mm, p)
                (n,) = _U64.unpack_from(mm, p)
                out.attachments.append((name, media, bytes(mm[p + 8 : p + 8 + n])))
            elif op == _OP_STATISTICS:
                out.statistics = _statistics(mm, body)
            elif op == _OP_DATA_END:
                in_summary = True
            elif op == _OP_FOOTER:
                pos = body + length
                out.finished = in_summary and mm[pos : pos + 8] == MAGIC
                if out.finished:
                    pos += 8
                break
        except (struct.error, ValueError, IndexError, OverflowError) as exc:
            # a record whose framing holds but whose fields do not (corrupt bytes): skip
            # it, say so, and read on from the next record
            out.damaged_records.append((pos, op, f"{type(exc).__name__}: {exc}"))
            if op == _OP_CHUNK and out.chunks and out.chunks[-1].file_offset == pos:
                out.chunks.pop()
            last_chunk = None
            pos = body + length
            continue
        if op not in (_OP_CHUNK, _OP_MESSAGE_INDEX):
            last_chunk = None
        pos = body + length
    out.unreadable_bytes = size - pos
    return out


def _statistics(mm: mmap.mmap, body: int) -> dict[int, int]:
    # message_count u64, schema u16, channel u32, attachment u32, metadata u32, chunk u32,
    # start u64, end u64, then the channel → count map.
    (nbytes,) = _U32.unpack_from(mm, body + 42)
    counts = {}
    for p in range(body + 46, body + 46 + nbytes, 10):
        cid, n = struct.unpack_from("<HQ", mm, p)
        counts[cid] = n
    return counts


_local = threading.local()


def _zstd() -> Any:
    # One decompression context per thread, reused: making one per chunk allocates its
    # window buffers thousands of times an hour of log.
    d = getattr(_local, "zstd", None)
    if d is None:
        import zstandard

        d = _local.zstd = zstandard.ZstdDecompressor()
    return d


def decompress(s: Scan, chunk: ChunkRef) -> bytes:
    """The uncompressed records of ``chunk``, their CRC checked when the file has one.

    Raises :class:`DamagedChunk` when the data do not decompress, or decompress to
    bytes whose CRC differs: zstd without a frame checksum turns a corrupt block into
    plausible garbage, which only the chunk's CRC tells from data (5 GB/s, so cheap).
    """
    data = _decompress(s, chunk)
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        raise DamagedChunk("its CRC does not match (corrupt data)")
    if len(data) != chunk.uncompressed_size:
        raise DamagedChunk(f"{len(data)} bytes where the chunk says {chunk.uncompressed_size}")
    return data


def _decompress(s: Scan, chunk: ChunkRef) -> bytes:
    raw = memoryview(s.mm)[chunk.data_offset : chunk.data_offset + chunk.compressed_size]
    try:
        if chunk.compression == "":
            return bytes(raw)
        if chunk.compression == "zstd":
            out: bytes = _zstd().decompress(raw, max_output_size=chunk.uncompressed_size)
            return out
        if chunk.compression == "lz4":
            import lz4.frame

            return bytes(lz4.frame.decompress(raw))
    except Exception as exc:  # a corrupt chunk, whatever the codec raises
        raise DamagedChunk(f"does not decompress ({exc})") from None
    finally:
        raw.release()
    msg = f"{s.path}: chunk at byte {chunk.file_offset} uses compression {chunk.compression!r}"
    raise LogFormatError(msg + ", which this reader does not know")


def walk_records(buf: bytes, start: int, stop: int) -> Iterator[tuple[int, int, int]]:
    """Yield ``(opcode, record_offset, body_length)`` of the records in ``buf[start:stop]``."""
    pos = start
    while pos + 9 <= stop:
        op, length = _REC.unpack_from(buf, pos)
        if pos + 9 + length > stop:
            return
        yield op, pos, length
        pos += 9 + length
