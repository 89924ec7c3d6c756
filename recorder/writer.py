"""Write trial blocks to an MCAP log that holds the contract of ``docs/log-format.md``.

The fixed-layout topics (``/sprayer/state``, ``/sprayer/plant``, ``/sprayer/nozzles``) are
serialised a whole block at a time with numpy: one packed structured dtype per topic lays
out the MCAP message record (opcode, length, channel, sequence, log and publish time) and
its CDR body together, so a block of rows becomes bytes in a handful of array
assignments. mcap's own Python ``Writer`` took 4.2 s for the 1.2 M messages of a 600 s
plan even with the payloads already encoded; this module, which builds the chunk,
message-index and chunk-index records itself, takes 0.8 s in all (``bench/README.md``),
well inside the 10 s budget of ``trial record``. Its files are standard MCAP (checked in
the tests by mcap's seeking and streaming readers, mcap-ros2-support and Rerun); it
borrows ``mcap.records`` for the rare records (header, schema, channel, metadata,
attachment, summary, footer).

Durability: a chunk never spans ``flush_interval_s`` of log time and never exceeds
``chunk_size_bytes`` uncompressed; every closed chunk is written and flushed to the OS
at once, and the file is also flushed when ``flush_interval_s`` of wall time has passed
(checked on every :meth:`LogWriter.write`, so a source that goes quiet should still hand
over empty blocks). A recorder killed with SIGKILL therefore loses at most about one
second; what precedes is readable by a streaming reader. ``os.fsync`` runs at most once
per ``flush_interval_s`` of wall time, so a power cut loses little more.
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import struct
import time
import zlib
from collections.abc import Iterable, Mapping
from pathlib import Path
from types import TracebackType
from typing import IO, Final

import numpy as np
import zstandard
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    McapRecord,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

import trials
from recorder._records import FixedLayout, Group, event_cdr, frame_cdr, merge, message_records
from trials.contract import (
    FIXED_TOPICS,
    METADATA_NAME,
    MSGDEF,
    PLAN_ATTACHMENT_MEDIA_TYPE,
    SCHEMA_VERSION_TEXT,
    TOPIC_CAN_FRAMES,
    TOPIC_EVENTS,
    TOPIC_SPECS,
    TopicSpec,
)
from trials.errors import OutputExistsError, TrialError
from trials.output import remove_own
from trials.source import Block

__all__ = ["LogWriter", "write_log"]

_MAGIC: Final = b"\x89MCAP0\r\n"
_PROFILE: Final = "ros2"
_COMPRESSION: Final = "zstd"
#: Measured on the 600 s paper-fig2 chunks (113 MiB of records): level 1 took 0.26 s for a
#: ratio of 2.31, level 3 (the library default) 0.50 s for 2.28, level 5 1.18 s for 2.29.
#: Noisy float64s leave little for the higher levels to find.
_ZSTD_LEVEL: Final = 1
_NS_PER_S: Final = 1_000_000_000
_INDEX_ENTRY: Final = np.dtype([("log_time", "<u8"), ("offset", "<u8")])


def _record_bytes(record: McapRecord) -> bytes:
    builder = RecordBuilder()
    record.write(builder)
    return bytes(builder.end())  # type: ignore[no-untyped-call]


#: The stamp's ``int32 sec`` ends here (2038-01-19 on the Unix epoch).
_MAX_TIME_NS: Final = 2**31 * _NS_PER_S - 1


def _check_times(topic: str, times: np.ndarray) -> np.ndarray:
    if len(times):
        lo, hi = int(times.min()), int(times.max())
        if lo < 0:
            raise ValueError(f"{topic}: negative time_ns {lo} (log times are >= 0)")
        if hi > _MAX_TIME_NS:
            raise ValueError(f"{topic}: time_ns {hi} does not fit the stamp's int32 seconds")
    return times.astype(np.uint64)


class LogWriter:
    """Writes :class:`~trials.source.Block` objects to a new MCAP trial log.

    Use as a context manager (the file is finished on exit, also after an exception) or
    call :meth:`close`. ``metadata`` becomes the ``trial`` metadata record; missing
    ``schema_version``, ``software_version`` and ``started_at`` are filled in. The plan,
    when given, is attached as ``plan_filename`` (``application/toml``).

    ``unique``: never fail on an existing ``path``; take the first free name of
    ``path``, ``<stem>-2.mcap``, ``<stem>-3.mcap``, … (each tried with O_EXCL, so two
    processes never get the same file); :attr:`path` is the one created.

    A write that fails (a full disk) is final: :attr:`write_error` holds it, the file
    stays as it was (readable up to its last whole chunk; a summary written after a
    half-written chunk would point at the wrong bytes), and :meth:`close` writes nothing
    more. When even the first records fail, the file this writer created is removed
    and the ``OSError`` raised.

    Raises :class:`OutputExistsError` if ``path`` exists and neither ``force`` nor
    ``unique`` is given, and :class:`TrialError` if the file cannot be created.
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        *,
        metadata: Mapping[str, str],
        plan_text: str | None = None,
        plan_filename: str = "plan.toml",
        force: bool = False,
        unique: bool = False,
        chunk_size_bytes: int = 256 * 1024,
        flush_interval_s: float = 1.0,
    ) -> None:
        if chunk_size_bytes <= 0:
            raise ValueError(f"chunk_size_bytes must be > 0, got {chunk_size_bytes}")
        if not flush_interval_s > 0:
            raise ValueError(f"flush_interval_s must be > 0, got {flush_interval_s}")
        self.path = Path(path)
        self._chunk_size_bytes = chunk_size_bytes
        self._flush_interval_s = flush_interval_s
        self._flush_interval_ns = round(flush_interval_s * _NS_PER_S)
        self._file: IO[bytes] = self._create(force=force, unique=unique)
        self._created = os.fstat(self._file.fileno())
        self.write_error: OSError | None = None
        self._chunks_on_disk = 0
        self._closed = False
        self._pos = 0
        self._data_crc = 0
        self._compressor = zstandard.ZstdCompressor(level=_ZSTD_LEVEL)

        self._schemas: dict[str, Schema] = {}
        self._channels: dict[str, Channel] = {}
        self._layouts: dict[str, FixedLayout] = {}
        self._sequence: dict[int, int] = {}
        self._channel_counts: dict[int, int] = {}
        self._chunk_indexes: list[ChunkIndex] = []
        self._attachment_indexes: list[AttachmentIndex] = []
        self._metadata_indexes: list[MetadataIndex] = []
        self._message_count = 0
        self._start_ns: int | None = None
        self._end_ns = 0
        self._last_flush_wall = time.monotonic()
        self._last_fsync_wall = self._last_flush_wall
        self._reset_chunk()

        meta = {str(k): str(v) for k, v in metadata.items()}
        meta.setdefault("schema_version", SCHEMA_VERSION_TEXT)
        meta.setdefault("software_version", trials.__version__)
        meta.setdefault("started_at", _dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"))
        self.metadata: Mapping[str, str] = meta
        try:
            self._write(_MAGIC)
            self._write(
                _record_bytes(Header(profile=_PROFILE, library=f"trial {trials.__version__}"))
            )
            self._add_metadata(METADATA_NAME, meta)
            if plan_text is not None:
                self._add_attachment(plan_filename, PLAN_ATTACHMENT_MEDIA_TYPE, plan_text.encode())
            self._flush_file()
        except BaseException as exc:
            if isinstance(exc, OSError):
                self.discard()  # nothing but a header: not a log anyone can use
            with contextlib.suppress(OSError):  # closing flushes what the disk refused
                self._file.close()
            raise

    def _create(self, *, force: bool, unique: bool) -> IO[bytes]:
        base = self.path
        for n in range(1, 10_000):
            if n > 1:
                self.path = base.with_name(f"{base.stem}-{n}{base.suffix}")
            try:
                # "x" makes the existence check and the creation one atomic step.
                return open(self.path, "wb" if force and not unique else "xb")
            except FileExistsError:
                if not unique:
                    msg = f"{self.path}: exists; pass --force to overwrite it"
                    raise OutputExistsError(msg) from None
            except OSError as exc:
                raise TrialError(f"{self.path}: cannot create ({exc.strerror})") from None
        raise TrialError(f"{base}: no free name beside it (tried {base.stem}-2 … -9999)")

    # -- public ----------------------------------------------------------------------

    @property
    def message_count(self) -> int:
        """Messages written so far (including those in the chunk not yet closed)."""
        return self._message_count

    @property
    def closed(self) -> bool:
        return self._closed

    @property
    def chunks_on_disk(self) -> int:
        """Whole chunks in the file: what a streaming reader finds. After a failed write,
        the file's size says which bytes got there (a buffer may have reached the disk
        in part, or a chunk before its message index)."""
        if self.write_error is None or self._closed:
            return self._chunks_on_disk
        try:
            size = os.fstat(self._file.fileno()).st_size
        except OSError:
            return self._chunks_on_disk
        ends = (c.chunk_start_offset + c.chunk_length for c in self._chunk_indexes)
        return max(self._chunks_on_disk, sum(1 for end in ends if end <= size))

    def discard(self) -> bool:
        """Stop writing and remove the file, if it is still the regular file this writer
        created (:func:`trials.output.remove_own`, asked while this writer's descriptor
        keeps the inode from being reused); for a file that holds nothing worth keeping."""
        removed = remove_own(self.path, self._created)
        self._closed = True
        with contextlib.suppress(OSError):  # closing flushes what the disk refused
            self._file.close()
        return removed

    def _usable(self, what: str) -> None:
        if self._closed:
            raise ValueError(f"{self.path}: {what} to a closed LogWriter")
        if self.write_error is not None:
            raise self.write_error

    def write(self, block: Block) -> None:
        """Add every message of ``block``; closes and flushes chunks as they fill."""
        self._usable("write")
        # Every check and every encoding first, so that a bad block leaves no trace.
        fixed: list[tuple[TopicSpec, np.dtype, np.ndarray, np.ndarray]] = []
        for spec in FIXED_TOPICS:
            data = getattr(block, spec.block_field)
            if spec.dtype is not None and len(data):
                times = _check_times(spec.name, np.asarray(data["time_ns"]))
                fixed.append((spec, spec.dtype, data, times))
        sparse: list[tuple[TopicSpec, np.ndarray, list[bytes]]] = []
        # the variable-size topics, each with its own encoder
        for spec, encode in (
            (TOPIC_SPECS[TOPIC_EVENTS], event_cdr),
            (TOPIC_SPECS[TOPIC_CAN_FRAMES], frame_cdr),
        ):
            messages = getattr(block, spec.block_field)
            if messages:
                times = _check_times(spec.name, np.array([m.time_ns for m in messages]))
                sparse.append((spec, times, [encode(m) for m in messages]))

        groups: list[Group] = []  # times, records, channel ids
        for spec, dtype, data, times in fixed:
            layout = self._layouts.get(spec.name)
            if layout is None:
                cid = self._channel(spec.name, spec.schema)
                layout = self._layouts[spec.name] = FixedLayout(dtype, channel_id=cid)
            seq0 = self._sequence[layout.channel_id]
            rows = layout.rows(data, times, first_sequence=seq0)
            self._count(layout.channel_id, len(rows))
            groups.append((times, rows, np.full(len(rows), layout.channel_id, np.uint16)))
        for spec, times, payloads in sparse:
            cid = self._channel(spec.name, spec.schema)
            seq0 = self._sequence[cid]
            records = message_records(times, payloads, channel_id=cid, first_sequence=seq0)
            self._count(cid, len(records))
            groups.append((times, records, np.full(len(records), cid, np.uint16)))
        if groups:
            self._add_batch(*merge(groups))
        if time.monotonic() - self._last_flush_wall >= self._flush_interval_s:
            self.flush()

    def add_attachment(self, name: str, media_type: str, payload: bytes) -> None:
        """Attach a file (e.g. the DBC a bus recording was decoded with)."""
        self._usable("add_attachment")
        self._add_attachment(name, media_type, payload)

    def add_metadata(self, name: str, metadata: Mapping[str, str]) -> None:
        """Write one more metadata record (e.g. what is known only at the end)."""
        self._usable("add_metadata")
        self._add_metadata(name, {str(k): str(v) for k, v in metadata.items()})

    def flush(self) -> None:
        """Close the open chunk (if it holds messages) and flush the file to the OS."""
        if self._closed:
            return
        self._usable("flush")
        self._close_chunk()
        self._flush_file()
        now = time.monotonic()
        self._last_flush_wall = now
        if now - self._last_fsync_wall >= self._flush_interval_s:
            # Pipes and some network file systems refuse fsync: flushing is what we can do.
            with contextlib.suppress(OSError):
                os.fsync(self._file.fileno())
            self._last_fsync_wall = now

    def close(self) -> None:
        """Finish the file: last chunk, data end, summary, footer. Idempotent."""
        if self._closed:
            return
        try:
            if self.write_error is None:
                self._close_chunk()
                self._write(_record_bytes(DataEnd(data_section_crc=self._data_crc)))
                self._write_summary()
                self._flush_file()
        finally:
            self._closed = True
            if self.write_error is None:
                self._file.close()
            else:
                with contextlib.suppress(OSError):  # it would only fail again
                    self._file.close()

    def __enter__(self) -> LogWriter:
        return self

    def __exit__(
        self,
        exc_type: type[BaseException] | None,
        exc: BaseException | None,
        tb: TracebackType | None,
    ) -> None:
        self.close()

    # -- records outside chunks ------------------------------------------------------

    def _flush_file(self) -> None:
        try:
            self._file.flush()
        except OSError as exc:
            self.write_error = exc
            raise
        self._chunks_on_disk = len(self._chunk_indexes)

    def _write(self, data: bytes | memoryview) -> None:
        try:
            self._file.write(data)
        except OSError as exc:
            self.write_error = exc
            raise
        self._data_crc = zlib.crc32(data, self._data_crc)
        self._pos += len(data)

    def _add_metadata(self, name: str, meta: dict[str, str]) -> None:
        data = _record_bytes(Metadata(name=name, metadata=meta))
        self._metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(data), name=name))
        self._write(data)

    def _add_attachment(self, name: str, media_type: str, payload: bytes) -> None:
        now_ns = time.time_ns()
        record = Attachment(
            create_time=now_ns, log_time=now_ns, name=name, media_type=media_type, data=payload
        )
        data = _record_bytes(record)
        self._attachment_indexes.append(
            AttachmentIndex(
                offset=self._pos,
                length=len(data),
                log_time=now_ns,
                create_time=now_ns,
                data_size=len(payload),
                name=name,
                media_type=media_type,
            )
        )
        self._write(data)

    def _channel(self, topic: str, schema_name: str) -> int:
        channel = self._channels.get(topic)
        if channel is not None:
            return channel.id
        schema = self._schemas.get(schema_name)
        if schema is None:
            schema = Schema(
                id=len(self._schemas) + 1,
                name=schema_name,
                encoding="ros2msg",
                data=MSGDEF[schema_name].encode(),
            )
            self._schemas[schema_name] = schema
            self._write(_record_bytes(schema))
        channel = Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding="cdr",
            schema_id=schema.id,
            metadata={},
        )
        self._channels[topic] = channel
        self._sequence[channel.id] = 0
        self._channel_counts[channel.id] = 0
        # Written to the data section now, so it precedes the chunk holding its messages.
        self._write(_record_bytes(channel))
        return channel.id

    def _count(self, channel_id: int, count: int) -> None:
        self._sequence[channel_id] += count
        self._channel_counts[channel_id] += count
        self._message_count += count

    # -- chunks ----------------------------------------------------------------------

    def _reset_chunk(self) -> None:
        self._parts: list[bytes] = []
        self._chunk_bytes = 0
        self._chunk_messages = 0
        self._chunk_t0 = 0
        self._chunk_start = 0
        self._chunk_end = 0
        self._index_times: dict[int, list[np.ndarray]] = {}
        self._index_offsets: dict[int, list[np.ndarray]] = {}

    def _add_batch(
        self, data: np.ndarray, starts: np.ndarray, times: np.ndarray, chans: np.ndarray
    ) -> None:
        """Append time-sorted records, closing chunks at the size and log-time limits."""
        n = len(times)
        ends = np.empty(n, dtype=np.int64)
        ends[:-1] = starts[1:]
        ends[-1] = len(data)
        i = 0
        while i < n:
            if self._chunk_messages == 0:
                self._chunk_t0 = int(times[i])
            room = self._chunk_size_bytes - self._chunk_bytes + int(starts[i])
            k_size = int(np.searchsorted(ends, room, side="right"))
            k_time = int(np.searchsorted(times, self._chunk_t0 + self._flush_interval_ns))
            k = min(k_size, k_time, n)
            if k <= i:
                if self._chunk_messages:
                    self._close_chunk()
                    continue
                k = i + 1  # one record larger than a chunk: it gets a chunk of its own
            self._append(data, starts, times, chans, i, k)
            i = k
            if i < n:
                self._close_chunk()

    def _append(
        self,
        data: np.ndarray,
        starts: np.ndarray,
        times: np.ndarray,
        chans: np.ndarray,
        i: int,
        k: int,
    ) -> None:
        lo = int(starts[i])
        hi = int(starts[k]) if k < len(starts) else len(data)
        offsets = starts[i:k] - lo + self._chunk_bytes
        t = times[i:k]
        c = chans[i:k]
        for cid in np.unique(c).tolist():
            sel = c == cid
            self._index_times.setdefault(cid, []).append(t[sel])
            self._index_offsets.setdefault(cid, []).append(offsets[sel])
        t_min, t_max = int(t.min()), int(t.max())
        if self._chunk_messages == 0:
            self._chunk_start, self._chunk_end = t_min, t_max
        else:
            self._chunk_start = min(self._chunk_start, t_min)
            self._chunk_end = max(self._chunk_end, t_max)
        self._parts.append(data[lo:hi].tobytes())
        self._chunk_bytes += hi - lo
        self._chunk_messages += k - i

    def _close_chunk(self) -> None:
        if self._chunk_messages == 0:
            return
        raw = b"".join(self._parts)
        compressed = self._compressor.compress(raw)
        head = struct.pack("<QQQI", self._chunk_start, self._chunk_end, len(raw), zlib.crc32(raw))
        comp_name = _COMPRESSION.encode()
        body_len = len(head) + 4 + len(comp_name) + 8 + len(compressed)
        chunk_start_offset = self._pos
        self._write(
            struct.pack("<BQ", Opcode.CHUNK, body_len)
            + head
            + struct.pack("<I", len(comp_name))
            + comp_name
            + struct.pack("<Q", len(compressed))
        )
        self._write(compressed)
        chunk_length = self._pos - chunk_start_offset

        index_offsets: dict[int, int] = {}
        index_start = self._pos
        for cid in sorted(self._index_times):
            entries = np.empty(sum(len(a) for a in self._index_times[cid]), dtype=_INDEX_ENTRY)
            entries["log_time"] = np.concatenate(self._index_times[cid])
            entries["offset"] = np.concatenate(self._index_offsets[cid])
            payload = entries.tobytes()
            index_offsets[cid] = self._pos
            self._write(
                struct.pack("<BQHI", Opcode.MESSAGE_INDEX, 2 + 4 + len(payload), cid, len(payload))
                + payload
            )
        self._chunk_indexes.append(
            ChunkIndex(
                message_start_time=self._chunk_start,
                message_end_time=self._chunk_end,
                chunk_start_offset=chunk_start_offset,
                chunk_length=chunk_length,
                message_index_offsets=index_offsets,
                message_index_length=self._pos - index_start,
                compression=_COMPRESSION,
                compressed_size=len(compressed),
                uncompressed_size=len(raw),
            )
        )
        if self._start_ns is None:
            self._start_ns = self._chunk_start
        self._start_ns = min(self._start_ns, self._chunk_start)
        self._end_ns = max(self._end_ns, self._chunk_end)
        self._reset_chunk()
        self._flush_file()
        self._last_flush_wall = time.monotonic()

    # -- summary ---------------------------------------------------------------------

    def _write_summary(self) -> None:
        summary_start = self._pos
        groups: list[tuple[int, list[McapRecord]]] = [
            (Opcode.SCHEMA, list(self._schemas.values())),
            (Opcode.CHANNEL, list(self._channels.values())),
            (
                Opcode.STATISTICS,
                [
                    Statistics(
                        message_count=self._message_count,
                        schema_count=len(self._schemas),
                        channel_count=len(self._channels),
                        attachment_count=len(self._attachment_indexes),
                        metadata_count=len(self._metadata_indexes),
                        chunk_count=len(self._chunk_indexes),
                        message_start_time=self._start_ns or 0,
                        message_end_time=self._end_ns,
                        channel_message_counts=dict(self._channel_counts),
                    )
                ],
            ),
            (Opcode.CHUNK_INDEX, list(self._chunk_indexes)),
            (Opcode.ATTACHMENT_INDEX, list(self._attachment_indexes)),
            (Opcode.METADATA_INDEX, list(self._metadata_indexes)),
        ]
        summary = bytearray()
        offsets: list[SummaryOffset] = []
        for opcode, records in groups:
            if not records:
                continue
            group_start = summary_start + len(summary)
            for record in records:
                summary += _record_bytes(record)
            offsets.append(
                SummaryOffset(
                    group_opcode=opcode,
                    group_start=group_start,
                    group_length=summary_start + len(summary) - group_start,
                )
            )
        summary_offset_start = summary_start + len(summary)
        for offset in offsets:
            summary += _record_bytes(offset)
        footer_head = struct.pack(
            "<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start
        )
        summary_crc = zlib.crc32(footer_head, zlib.crc32(summary))
        self._write(bytes(summary))
        self._write(
            _record_bytes(
                Footer(
                    summary_start=summary_start,
                    summary_offset_start=summary_offset_start,
                    summary_crc=summary_crc,
                )
            )
        )
        self._write(_MAGIC)


def write_log(
    path: str | os.PathLike[str],
    blocks: Iterable[Block],
    *,
    metadata: Mapping[str, str],
    plan_text: str | None = None,
    force: bool = False,
) -> Path:
    """Write ``blocks`` to a finished log at ``path`` and return the path."""
    with LogWriter(path, metadata=metadata, plan_text=plan_text, force=force) as writer:
        for block in blocks:
            writer.write(block)
    return writer.path
