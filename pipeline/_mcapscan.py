"""A record-level scan of an MCAP file: what is where, without decoding messages.

One forward pass over the top-level records (chunk contents are skipped by length)
finds the schemas and channels, every chunk with the message index records that follow
it, metadata, attachments, and where a damaged or unfinished file stops being readable.
The same pass serves finished and unfinished files: the data section is the same, an
unfinished one just lacks the ``DataEnd``/summary/footer tail, so the pass cannot rely
on the summary. A finished file's summary (:mod:`pipeline._mcapsummary`) is the fallback
where the pass breaks: where a damaged record stops it, it resumes at the next record
the summary's index lists, and the chunk list, schemas, channels, metadata and
attachments are then taken from what the index lists (a damaged length may have made
the pass skip records or misread bytes as one). Damage read past is described, one
sentence each, in ``Scan.notes``.
Format: https://mcap.dev/spec (records are ``opcode u8, length u64, body``).
"""

from __future__ import annotations

import contextlib
import mmap
import struct
import threading
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final, TypeVar

import numpy as np

from pipeline import _mcaprecords as r
from pipeline._mcaprecords import (
    MAGIC,
    ChannelRecord,
    SchemaRecord,
    parse_channel_record,
    parse_schema_record,
)
from pipeline._mcapsummary import ChunkIndex, Summary, read_summary
from pipeline._printable import printable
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
    "parse_channel_record",
    "parse_schema_record",
    "scan",
    "walk_records",
]

OP_MESSAGE, OP_SCHEMA, OP_CHANNEL = r.OP_MESSAGE, r.OP_SCHEMA, r.OP_CHANNEL
_REC = r.REC
_R = TypeVar("_R", r.SchemaRecord, r.ChannelRecord)
#: No writer makes a record this long (mcap's own reader refuses them); a longer length
#: is damage, not a record a killed recorder was writing.
_MAX_RECORD_BYTES: Final = 1 << 32


class DamagedChunk(LogFormatError):
    """One chunk cannot be read (corrupt data); the loader skips it with a warning."""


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
    #: Found through the summary's chunk index: its own record header is damaged.
    via_index: bool = False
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
    #: Damage read past through the summary, or why the summary was not used (sentences).
    notes: list[str] = field(default_factory=list)
    #: Why a file without a usable summary stops being readable before its end, when
    #: that is damage rather than a recording cut short ("" otherwise).
    stop: str = ""
    #: Why a summary the file has could not be used ("" when used or there is none).
    summary_problem: str = ""

    def close(self) -> None:
        self.mm.close()


#: Called with the path of every scan begun: the counter with which tests and benchmarks
#: see that one command reads a log once (``pipeline.loader.counting_scans``).
SCAN_HOOKS: list[Callable[[Path], None]] = []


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


def _check_start(path: Path, mm: mmap.mmap, size: int) -> int:
    """The offset after the Header record; raises when the file does not start as MCAP."""
    n = min(size, 8)
    if mm[:n] != MAGIC[:n]:
        raise LogFormatError(f"{path}: not an MCAP file (no MCAP magic at the start)")
    if size < 8:
        raise LogFormatError(f"{path}: truncated header ({size} bytes), not a whole MCAP log")
    if size < 17 or mm[8] != r.OP_HEADER or 17 + r.U64.unpack_from(mm, 9)[0] > size:
        raise LogFormatError(f"{path}: truncated header, the file stops before any data")
    return 17 + int(r.U64.unpack_from(mm, 9)[0])


def scan(path: str | Path) -> Scan:
    """Scan ``path``; raise :class:`LogFormatError` when it is not a readable MCAP file.

    A finished file whose summary is whole is also read through the summary's chunk
    index where its records are damaged (:mod:`pipeline._mcapsummary`); the damage read
    past is described in ``Scan.notes``.
    """
    path = Path(path)
    for hook in SCAN_HOOKS:
        hook(path)
    mm, size = _open(path)
    try:
        pos = _check_start(path, mm, size)
    except LogFormatError:
        mm.close()
        raise
    out = Scan(path, size, mm)
    summary, out.summary_problem = read_summary(mm, size)
    if out.summary_problem:
        out.notes.append(f"summary not used: {out.summary_problem}; read front to back")
    if summary is None:
        pos = _walk(out, mm, pos, size)
        if out.summary_problem:
            out.statistics = None  # the counts of a summary that is damaged
        out.unreadable_bytes = size - pos
        if not out.finished:
            out.stop = _why_stopped(mm, pos, size)
        return out
    pos = _walk(out, mm, pos, summary.start)
    known = summary.record_offsets()
    while pos < summary.start:  # a damaged record broke the walk: resume where the index says
        inside = [c for c in summary.chunks if c.offset <= pos < c.offset + c.length]
        if inside:  # the rest of this chunk's record is taken from its index entry
            nxt = inside[0].offset + inside[0].length
        else:
            nxt = next((o for o in known if o > pos), summary.start)
            op = mm[pos]
            out.notes.append(
                f"bytes {pos}-{nxt} hold no readable record (damaged, opcode 0x{op:02x}): "
                "read on where the summary's index lists the next one"
            )
        pos = _walk(out, mm, nxt, summary.start)
    _apply_summary(out, summary)
    return out


def _walk(out: Scan, mm: mmap.mmap, pos: int, stop: int) -> int:
    """Read the records from ``pos`` up to ``stop`` into ``out``; where it stopped."""
    size = out.file_size
    last_chunk: ChunkRef | None = None
    in_summary = False
    while pos + 9 <= stop:
        op, length = _REC.unpack_from(mm, pos)
        body = pos + 9
        if body + length > stop or op == 0:
            break  # a record cut off by a kill, zero-filled space, or a damaged header
        try:
            if op == r.OP_CHUNK:
                start_t, end_t, usize, crc = struct.unpack_from("<QQQI", mm, body)
                comp, p = r.string(mm, body + 28)
                (csize,) = r.U64.unpack_from(mm, p)
                last_chunk = ChunkRef(pos, p + 8, csize, usize, comp, start_t, end_t, crc)
                out.chunks.append(last_chunk)
            elif op == r.OP_MESSAGE_INDEX:
                if last_chunk is not None:
                    _message_index(mm, body, last_chunk)
            elif op == r.OP_SCHEMA:
                rec = r.parse_schema_record(mm, body)
                out.schemas.setdefault(rec.id, rec)
            elif op == r.OP_CHANNEL:
                ch = r.parse_channel_record(mm, body)
                out.channels.setdefault(ch.id, ch)
            elif op == r.OP_MESSAGE and not in_summary:
                (cid,) = r.U16.unpack_from(mm, body)
                out.loose.setdefault(cid, []).append(pos)
                last_chunk = None
            elif op == r.OP_METADATA:
                name, values = r.parse_metadata(mm, body)
                out.metadata.setdefault(name, {}).update(values)  # a later record wins
            elif op == r.OP_ATTACHMENT:
                out.attachments.append(r.parse_attachment(mm, body))
            elif op == r.OP_STATISTICS:
                out.statistics = r.parse_statistics(mm, body)
            elif op == r.OP_DATA_END:
                in_summary = True
            elif op == r.OP_FOOTER:
                pos = body + length
                out.finished = in_summary and mm[pos : pos + 8] == MAGIC
                if out.finished:
                    pos += 8
                break
        except (struct.error, ValueError, IndexError, OverflowError) as exc:
            # a record whose framing holds but whose fields do not (corrupt bytes): skip
            # it, say so, and read on from the next record
            out.damaged_records.append((pos, op, f"{type(exc).__name__}: {exc}"))
            if op == r.OP_CHUNK and out.chunks and out.chunks[-1].file_offset == pos:
                out.chunks.pop()
            last_chunk = None
            pos = body + length
            continue
        if op not in (r.OP_CHUNK, r.OP_MESSAGE_INDEX):
            last_chunk = None
        pos = body + length
    return min(pos, size)


def _message_index(mm: mmap.mmap, body: int, chunk: ChunkRef) -> None:
    """Add the Message Index record body at ``body`` to ``chunk.indexed``."""
    (cid,) = r.U16.unpack_from(mm, body)
    (nbytes,) = r.U32.unpack_from(mm, body + 2)
    if nbytes:
        pairs = np.frombuffer(mm, dtype="<u8", count=nbytes // 8, offset=body + 6)
        chunk.indexed[cid] = np.sort(pairs[1::2].astype(np.int64))
        del pairs  # a view into the mmap would keep it from closing


def _why_stopped(mm: mmap.mmap, pos: int, size: int) -> str:
    """Why a file without a summary stops being readable at ``pos``: ``""`` for what a
    killed recorder leaves (a record cut off, zero-filled space), else the damage."""
    if pos + 9 > size:
        return ""
    op, length = _REC.unpack_from(mm, pos)
    if op == 0:
        rest = np.frombuffer(mm, dtype=np.uint8, offset=pos)
        zeros = not rest.any()
        del rest  # a view into the mmap would keep it from closing
        return "" if zeros else f"a damaged record (opcode 0x00) at byte {pos}"
    if length > _MAX_RECORD_BYTES:  # what no writer makes: a damaged length, not a cut
        return f"a damaged record (opcode 0x{op:02x}, length {length}) at byte {pos}"
    return ""


def _apply_summary(out: Scan, summary: Summary) -> None:
    """Take from a whole summary what the walk could not read, or read wrong."""
    out.finished = True
    out.statistics = summary.statistics
    _prefer(out, out.schemas, summary.schemas, verified=summary.verified, kind="schema")
    _prefer(out, out.channels, summary.channels, verified=summary.verified, kind="channel")
    if summary.chunks:
        out.chunks = _chunks(out, summary)
    if summary.metadata_offsets:
        out.metadata = {}
        for at in sorted(summary.metadata_offsets):
            got = _listed(out, at, r.OP_METADATA, r.parse_metadata, "metadata")
            if got is not None:
                out.metadata.setdefault(got[0], {}).update(got[1])
    if summary.attachment_offsets:
        out.attachments = []
        for at in sorted(summary.attachment_offsets):
            att = _listed(out, at, r.OP_ATTACHMENT, r.parse_attachment, "attachment")
            if att is not None:
                out.attachments.append(att)


def _prefer(
    out: Scan, table: dict[int, _R], listed: dict[int, _R], *, verified: bool, kind: str
) -> None:
    """The summary's schemas or channels over the data section's: where they differ,
    one copy is damaged, and a summary whose CRC matched is not."""
    for key, rec in listed.items():
        if key in table and table[key] != rec and verified:
            out.notes.append(
                f"{kind} {key} in the data section differs from the summary's copy "
                "(damaged): the summary's is used"
            )
        if verified or key not in table:
            table[key] = rec


def _listed(out: Scan, at: int, op: int, parse: Any, kind: str) -> Any:
    """The record the summary lists at ``at``, parsed; ``None`` (with a note) if damaged."""
    try:
        if out.mm[at] != op:
            raise ValueError(f"opcode 0x{out.mm[at]:02x}")
        return parse(out.mm, at + 9)
    except (struct.error, ValueError, IndexError, OverflowError):
        out.notes.append(f"the {kind} record at byte {at} is damaged: skipped")
        return None


def _chunks(out: Scan, summary: Summary) -> list[ChunkRef]:
    """The chunks the summary's index lists, in file order, as the walk found them or
    (where the walk could not read them) as the index describes them."""
    found = {c.file_offset: c for c in out.chunks}
    chunks: list[ChunkRef] = []
    for ci in sorted(summary.chunks, key=lambda c: c.offset):
        c = found.pop(ci.offset, None)
        if c is None:
            c = _chunk_from_index(out.mm, ci)
        # the index's times are covered by the summary's CRC, the chunk header's are not
        c.start_time_ns, c.end_time_ns = ci.start_time_ns, ci.end_time_ns
        if not c.indexed:
            for cid, at in ci.message_index_offsets.items():
                mm = out.mm
                if mm[at] == r.OP_MESSAGE_INDEX and r.U16.unpack_from(mm, at + 9)[0] == cid:
                    # a damaged message index: the chunk is walked instead
                    with contextlib.suppress(struct.error, ValueError):
                        _message_index(mm, at + 9, c)
        chunks.append(c)
    for offset in found:  # what a damaged length made the walk read as a chunk
        out.notes.append(f"bytes at {offset} misread as a chunk the index does not list: ignored")
    return chunks


def _chunk_from_index(mm: mmap.mmap, ci: ChunkIndex) -> ChunkRef:
    body = ci.offset + 9
    # start u64, end u64, uncompressed size u64, crc u32, compression string, size u64
    data = body + 28 + 4 + len(ci.compression.encode()) + 8
    (crc,) = r.U32.unpack_from(mm, body + 24)
    return ChunkRef(
        ci.offset,
        data,
        min(ci.compressed_size, max(0, len(mm) - data)),
        ci.uncompressed_size,
        ci.compression,
        ci.start_time_ns,
        ci.end_time_ns,
        crc,
        via_index=True,
    )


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
    what = printable(chunk.compression)
    msg = f"{s.path}: chunk at byte {chunk.file_offset} uses compression {what}"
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
