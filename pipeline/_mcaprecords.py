"""The MCAP record bodies that both the linear scan and the summary reader parse.

Format: https://mcap.dev/spec (records are ``opcode u8, length u64, body``; strings a
``u32`` byte count and UTF-8; maps a ``u32`` byte count and their entries). Each parser
takes the buffer and the offset of a record's body and raises ``struct.error`` (or
``ValueError``, ``IndexError``) on bytes that do not hold its fields, which the callers
turn into a warning about that one record.
"""

from __future__ import annotations

import mmap
import struct
from dataclasses import dataclass
from typing import Final

from mcap.opcode import Opcode
from mcap.writer import MCAP0_MAGIC

__all__ = [
    "MAGIC",
    "ChannelRecord",
    "SchemaRecord",
    "parse_attachment",
    "parse_channel_record",
    "parse_metadata",
    "parse_schema_record",
    "parse_statistics",
    "string",
]

MAGIC: Final = MCAP0_MAGIC
# Plain ints: compared in the record loops and against numpy arrays.
OP_HEADER, OP_FOOTER = int(Opcode.HEADER), int(Opcode.FOOTER)
OP_SCHEMA, OP_CHANNEL, OP_MESSAGE = int(Opcode.SCHEMA), int(Opcode.CHANNEL), int(Opcode.MESSAGE)
OP_CHUNK, OP_MESSAGE_INDEX = int(Opcode.CHUNK), int(Opcode.MESSAGE_INDEX)
OP_CHUNK_INDEX, OP_ATTACHMENT_INDEX = int(Opcode.CHUNK_INDEX), int(Opcode.ATTACHMENT_INDEX)
OP_ATTACHMENT, OP_STATISTICS = int(Opcode.ATTACHMENT), int(Opcode.STATISTICS)
OP_METADATA, OP_METADATA_INDEX = int(Opcode.METADATA), int(Opcode.METADATA_INDEX)
OP_DATA_END, OP_SUMMARY_OFFSET = int(Opcode.DATA_END), int(Opcode.SUMMARY_OFFSET)
U16, U32, U64 = struct.Struct("<H"), struct.Struct("<I"), struct.Struct("<Q")
REC = struct.Struct("<BQ")

Buffer = mmap.mmap | bytes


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


def string(buf: Buffer, pos: int) -> tuple[str, int]:
    """The string at ``pos`` and the offset after it."""
    (n,) = U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError(f"a string of {n} bytes runs past the end of the file")
    return bytes(buf[pos : pos + n]).decode("utf-8", errors="replace"), pos + n


def _string_map(buf: Buffer, pos: int) -> tuple[dict[str, str], int]:
    (n,) = U32.unpack_from(buf, pos)
    end = pos + 4 + n
    pos += 4
    out: dict[str, str] = {}
    while pos < end:
        key, pos = string(buf, pos)
        value, pos = string(buf, pos)
        out[key] = value
    return out, end


def parse_schema_record(buf: Buffer, pos: int) -> SchemaRecord:
    """The Schema record body at ``pos``."""
    (sid,) = U16.unpack_from(buf, pos)
    name, pos = string(buf, pos + 2)
    encoding, pos = string(buf, pos)
    (n,) = U32.unpack_from(buf, pos)
    return SchemaRecord(sid, name, encoding, bytes(buf[pos + 4 : pos + 4 + n]))


def parse_channel_record(buf: Buffer, pos: int) -> ChannelRecord:
    """The Channel record body at ``pos``."""
    cid, schema_id = struct.unpack_from("<HH", buf, pos)
    topic, pos = string(buf, pos + 4)
    encoding, pos = string(buf, pos)
    return ChannelRecord(cid, schema_id, topic, encoding)


def parse_metadata(buf: Buffer, pos: int) -> tuple[str, dict[str, str]]:
    """The Metadata record body at ``pos``: its name and values."""
    name, p = string(buf, pos)
    values, _ = _string_map(buf, p)
    return name, values


def parse_attachment(buf: Buffer, pos: int) -> tuple[str, str, bytes]:
    """The Attachment record body at ``pos``: name, media type, data."""
    name, p = string(buf, pos + 16)  # after log_time and create_time
    media, p = string(buf, p)
    (n,) = U64.unpack_from(buf, p)
    if p + 8 + n > len(buf):
        raise ValueError(f"attachment data of {n} bytes runs past the end of the file")
    return name, media, bytes(buf[p + 8 : p + 8 + n])


def parse_statistics(buf: Buffer, pos: int) -> dict[int, int]:
    """Message counts per channel id from the Statistics record body at ``pos``."""
    # message_count u64, schema u16, channel u32, attachment u32, metadata u32, chunk u32,
    # start u64, end u64, then the channel → count map.
    (nbytes,) = U32.unpack_from(buf, pos + 42)
    counts = {}
    for p in range(pos + 46, pos + 46 + nbytes, 10):
        cid, n = struct.unpack_from("<HQ", buf, p)
        counts[cid] = n
    return counts
