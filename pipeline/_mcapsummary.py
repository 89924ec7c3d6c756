"""The summary of a finished MCAP file: where every chunk is, for when the scan cannot tell.

The loader reads a file front to back (:mod:`pipeline._mcapscan`), because an unfinished
file has nothing else to go by. A finished file also ends with a summary: the schemas
and channels again, and a Chunk Index for every chunk (its offset and length, the time
range of its messages, where its message indexes are), then a footer that says where the
summary starts and holds a CRC of it. Where a damaged record breaks the linear scan
(a zeroed record header, garbage before a chunk), this index says where the next record
starts, so a damaged record costs that record, not the rest of the file; and a chunk
whose own header is damaged is still found, with the time range it holds.

A summary is used only when its footer is whole and its CRC (when the writer wrote one)
matches: an index that is itself damaged would point the scan at garbage.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field

from pipeline import _mcaprecords as r

__all__ = ["ChunkIndex", "Summary", "read_summary"]

_FOOTER_BYTES = 9 + 20  # opcode, length, summary_start u64, summary_offset_start u64, crc u32
#: A Chunk record up to its data, less the compression name: opcode u8, length u64, start
#: and end time u64, uncompressed size u64, CRC u32, name length u32, data length u64.
_CHUNK_HEAD = 9 + 8 + 8 + 8 + 4 + 4 + 8


@dataclass(frozen=True)
class ChunkIndex:
    """One Chunk Index record: a chunk's place, size and the time range of its messages."""

    start_time_ns: int
    end_time_ns: int
    offset: int
    length: int
    #: channel id → file offset of that channel's Message Index record for this chunk
    message_index_offsets: dict[int, int]
    compression: str
    compressed_size: int
    uncompressed_size: int


@dataclass
class Summary:
    """What the summary section says. ``verified``: its CRC was written and matches."""

    start: int
    verified: bool
    schemas: dict[int, r.SchemaRecord] = field(default_factory=dict)
    channels: dict[int, r.ChannelRecord] = field(default_factory=dict)
    chunks: list[ChunkIndex] = field(default_factory=list)
    metadata_offsets: list[int] = field(default_factory=list)
    attachment_offsets: list[int] = field(default_factory=list)
    statistics: dict[int, int] | None = None

    def record_offsets(self) -> list[int]:
        """Sorted file offsets of the data-section records the summary lists."""
        out = {c.offset for c in self.chunks}
        for c in self.chunks:
            out.update(c.message_index_offsets.values())
        out.update(self.metadata_offsets)
        out.update(self.attachment_offsets)
        return sorted(o for o in out if o < self.start)


def read_summary(mm: r.Buffer, size: int) -> tuple[Summary | None, str]:
    """The summary of a finished file, or ``None`` and why not.

    The reason is ``""`` when the file has no footer (unfinished) or a footer without a
    summary (valid MCAP, nothing to use); otherwise it names the damage.
    """
    if size < 8 + 9 + _FOOTER_BYTES + 8 or mm[size - 8 : size] != r.MAGIC:
        return None, ""
    foot = size - 8 - _FOOTER_BYTES
    op, length = r.REC.unpack_from(mm, foot)
    if op != r.OP_FOOTER or length != 20:
        return None, "" if op == 0 else "the footer is damaged"
    start, offsets_start, crc = struct.unpack_from("<QQI", mm, foot + 9)
    if start == 0:
        return None, ""
    if not 8 < start <= foot or not (offsets_start == 0 or start <= offsets_start <= foot):
        return None, "the footer points outside the file"
    if crc and zlib.crc32(memoryview(mm)[start : foot + 9 + 16]) != crc:
        return None, "the summary's CRC does not match"
    out = Summary(start=start, verified=crc != 0)
    pos = start
    while pos < foot:
        op, length = r.REC.unpack_from(mm, pos)
        body = pos + 9
        if body + length > foot:
            return None, f"a summary record is cut off at byte {pos}"
        try:
            _record(out, mm, op, body)
        except (struct.error, ValueError, IndexError, OverflowError):
            return None, f"the summary record (opcode 0x{op:02x}) at byte {pos} is damaged"
        pos = body + length
    listed = out.record_offsets() + [c.offset + c.length - 1 for c in out.chunks]
    if any(not 8 < o < start for o in [*listed, *out.metadata_offsets, *out.attachment_offsets]):
        return None, "the summary's index points outside the data section"
    head = _CHUNK_HEAD
    if any(head + len(c.compression.encode()) + c.compressed_size > c.length for c in out.chunks):
        return None, "the summary's chunk index gives chunks more bytes than they hold"
    return out, ""


def _record(out: Summary, mm: r.Buffer, op: int, body: int) -> None:
    if op == r.OP_SCHEMA:
        rec = r.parse_schema_record(mm, body)
        out.schemas[rec.id] = rec
    elif op == r.OP_CHANNEL:
        ch = r.parse_channel_record(mm, body)
        out.channels[ch.id] = ch
    elif op == r.OP_CHUNK_INDEX:
        out.chunks.append(_chunk_index(mm, body))
    elif op == r.OP_METADATA_INDEX:
        out.metadata_offsets.append(r.U64.unpack_from(mm, body)[0])
    elif op == r.OP_ATTACHMENT_INDEX:
        out.attachment_offsets.append(r.U64.unpack_from(mm, body)[0])
    elif op == r.OP_STATISTICS:
        out.statistics = r.parse_statistics(mm, body)


def _chunk_index(mm: r.Buffer, body: int) -> ChunkIndex:
    start_t, end_t, offset, length = struct.unpack_from("<QQQQ", mm, body)
    (nbytes,) = r.U32.unpack_from(mm, body + 32)
    indexes: dict[int, int] = {}
    p = body + 36
    for q in range(p, p + nbytes, 10):
        cid, at = struct.unpack_from("<HQ", mm, q)
        indexes[cid] = at
    p += nbytes + 8  # then message_index_length u64
    compression, p = r.string(mm, p)
    csize, usize = struct.unpack_from("<QQ", mm, p)
    return ChunkIndex(start_t, end_t, offset, length, indexes, compression, csize, usize)
