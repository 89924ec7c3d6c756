"""Read a trial log (MCAP, ros2msg schemas, CDR messages) into a :class:`TrialLog`.

Data convention (the one of :mod:`pipeline.log`): each topic becomes a
:class:`~pipeline.log.Series` — ``time_ns`` (int64 nanoseconds, the message's
``log_time``, unshifted) and one 1-D numpy array per field, named as in the schema, so the
unit is in every name (``pressure_bar``). Nested fields are dotted (``stamp.sec``); the
contract's ``stamp`` is dropped from the columns (it equals ``time_ns``, which the data
quality checks). ``tick`` is int64; float fields are float64 as logged.

Fields are found by name in the schema embedded in the log, never by position: another
field order, extra fields and extra topics load. Two ways to decode:

* the fast path, for any schema whose fields are all fixed-size (the contract's state,
  plant and nozzle messages): the message index gives every message's offset inside its
  decompressed chunk, and one numpy gather per chunk decodes them all;
* the general path, for everything else (strings, sequences: events, CAN frames), or when
  ``fast=False``: one message at a time through the parsed schema.

Both give the same arrays (``tests/pipeline/test_loader.py`` proves it). :func:`open_log` scans a
file once and gives everything from that scan (the log, its topics, attachments,
metadata records and ending); every other public function here is one such scan.

An unfinished file (the recorder was killed, so no summary) loads up to its last
complete chunk, with a warning in ``log.quality.warnings`` saying how much is missing; a
damaged chunk (bad CRC, does not decompress or parse) is skipped with a warning naming
its time range, and its ticks show as a gap. Where damage breaks the scan of a finished
file, the summary's chunk index takes over (:mod:`pipeline._mcapscan`), so the damage
costs the damaged chunk only. Anything that is not a trial log this version reads raises
:class:`~trials.errors.LogFormatError` with one line naming the file and the problem.
"""

from __future__ import annotations

import contextlib
import struct
import tomllib
from collections import deque
from collections.abc import Callable, Iterable, Iterator, Mapping
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Final

import numpy as np

from pipeline import _mcapscan as mc
from pipeline._columns import Channel, lengths, log_times
from pipeline._printable import plain, printable
from pipeline.log import LoggedEvent, Series, TrialLog
from pipeline.quality import assess
from trials.contract import (
    END_METADATA_NAME,
    METADATA_NAME,
    PLAN_ATTACHMENT_MEDIA_TYPE,
    PLANT_FIELDS,
    SCHEMA_VERSION,
    STATE_FIELDS,
    TOPIC_EVENTS,
    TOPIC_NOZZLES,
    TOPIC_PLANT,
    TOPIC_STATE,
    TOPICS,
    UPDATE_METADATA_NAME,
    TrialEnd,
)
from trials.errors import LogFormatError
from trials.wording import count

__all__ = [
    "LOSS_WARNINGS",
    "OpenLog",
    "attachments",
    "counting_scans",
    "load",
    "load_topic",
    "metadata_records",
    "open_log",
    "topics",
    "use_read_ahead",
]

#: Whether chunks are decompressed on a helper thread ahead of their decoding (see
#: :func:`_decompressed`). The thread pays where a core is idle (a one-worker batch of 200
#: logs of 30 s on 2 cores: 40.3 s, against 44.7 s inline); in a pool with a process on
#: every core there is none to use, and it only costs (the same logs on 2 workers: 2.5 %
#: more wall, 1.2 s more CPU).
_read_ahead = True


def use_read_ahead(on: bool) -> None:
    """Decompress on a helper thread (``True``, the default) or inline, for the rest of
    the process: a campaign worker with a sibling on every core turns it off."""
    global _read_ahead
    _read_ahead = on


#: Fields a topic must have for the analysis to read it (by name, any order, extras ok).
REQUIRED_FIELDS: dict[str, tuple[str, ...]] = {t.name: t.required for t in TOPICS if t.loaded}


#: How the warnings about data lost to damage start (``trial repair`` carries them over).
LOST_CHUNK: Final = "damaged chunk at byte"
LOST_MESSAGES: Final = "messages lost to the damage"
LOST_TAIL: Final = "the file stops being readable at"
LOSS_WARNINGS: Final = (LOST_CHUNK, LOST_MESSAGES, LOST_TAIL)


@dataclass
class _Read:
    """The result of one pass: decoded channels and message counts per channel."""

    scan: mc.Scan
    decoded: dict[int, Channel]
    counts: dict[int, int]
    #: channel id → (first, last) log_time in ns of its messages, when asked for
    spans: dict[int, tuple[int, int]]


def _unindexed(
    s: mc.Scan, buf: bytes, u8: np.ndarray, indexed: Mapping[int, np.ndarray]
) -> dict[int, np.ndarray]:
    """Messages of a chunk its index does not list; registers schemas and channels found.

    Walks only the byte ranges the indexed messages do not cover (normally just the
    schema and channel records at the start of the first chunk), so a chunk with a full
    index costs one vectorised length lookup, and one without an index is walked whole.
    """
    found: dict[int, list[int]] = {}
    starts: Iterable[int]
    stops: Iterable[int]
    if indexed:
        allo = np.sort(np.concatenate(list(indexed.values())))
        if int(allo[-1]) + 9 > len(buf) or np.any(u8[allo] != mc.OP_MESSAGE):
            raise mc.DamagedChunk("a message index points outside its chunk's messages")
        ends = allo + 9 + lengths(buf, len(buf), allo)
        starts = np.concatenate([[0], ends]).tolist()
        stops = np.concatenate([allo, [len(buf)]]).tolist()
    else:
        starts, stops = [0], [len(buf)]
    for a, b in zip(starts, stops, strict=True):
        if b <= a:
            continue
        for op, pos, _length in mc.walk_records(buf, a, b):
            if op == mc.OP_MESSAGE:
                (cid,) = struct.unpack_from("<H", buf, pos + 9)
                found.setdefault(cid, []).append(pos)
            elif op == mc.OP_SCHEMA:
                rec = mc.parse_schema_record(buf, pos + 9)
                s.schemas.setdefault(rec.id, rec)
            elif op == mc.OP_CHANNEL:
                ch = mc.parse_channel_record(buf, pos + 9)
                s.channels.setdefault(ch.id, ch)
    return {k: np.asarray(v, dtype=np.int64) for k, v in found.items()}


def _decompressed(s: mc.Scan, *, ahead: int = 4) -> Iterator[tuple[mc.ChunkRef, bytes | None, str]]:
    """The chunks in file order, decompressed by a worker thread a few chunks ahead
    (inline after ``use_read_ahead(False)``).

    zstd releases the GIL, so decompression overlaps the numpy gathers of the chunk
    before; a bounded look-ahead keeps memory at a few chunks, not the whole file.
    A chunk that does not decompress comes back as ``None`` with the reason.
    """

    def job(c: mc.ChunkRef) -> tuple[bytes | None, str]:
        try:
            return mc.decompress(s, c), ""
        except mc.DamagedChunk as exc:
            return None, str(exc)

    if not _read_ahead:
        for c in s.chunks:
            yield c, *job(c)
        return
    with ThreadPoolExecutor(max_workers=1) as pool:
        pending: deque[tuple[mc.ChunkRef, Future[tuple[bytes | None, str]]]] = deque()
        it = iter(s.chunks)
        for c in it:
            pending.append((c, pool.submit(job, c)))
            if len(pending) >= ahead:
                break
        while pending:
            c, fut = pending.popleft()
            nxt = next(it, None)
            if nxt is not None:
                pending.append((nxt, pool.submit(job, nxt)))
            try:
                buf, damage = fut.result()
            except BaseException:
                for _c, f in pending:
                    f.cancel()
                raise
            yield c, buf, damage


def read(s: mc.Scan, topics: set[str], *, fast: bool, spans: bool = False) -> _Read:
    """Decode the channels of ``topics`` from every chunk of ``s`` and count the messages of
    all channels; ``spans`` also finds each channel's first and last ``log_time``. A
    damaged chunk is added to ``s.damaged`` and skipped."""
    capacity: dict[int, int] = {}
    for c in s.chunks:
        for cid, offs in c.indexed.items():
            capacity[cid] = capacity.get(cid, 0) + len(offs)
    decoded: dict[int, Channel] = {}
    counts: dict[int, int] = {}
    first_last: dict[int, tuple[int, int]] = {}

    def feed(buf: Any, u8: np.ndarray, per_channel: Mapping[int, np.ndarray]) -> int:
        covered = 0
        for cid, offs in per_channel.items():
            ch = s.channels.get(cid)
            if ch is None or ch.topic not in topics:
                covered += int(lengths(buf, len(u8), offs).sum()) + 9 * len(offs)
            else:
                if cid not in decoded:
                    decoded[cid] = Channel(s, ch, fast=fast, capacity=capacity.get(cid, 0))
                covered += decoded[cid].add(buf, u8, offs, cid)
            counts[cid] = counts.get(cid, 0) + len(offs)  # once read: a damaged one is not
            if spans and len(offs):
                t = log_times(buf, len(u8), offs)
                lo, hi = first_last.get(cid, (int(t.min()), int(t.max())))
                first_last[cid] = (min(lo, int(t.min())), max(hi, int(t.max())))
        return covered

    for chunk, buf, damage in _decompressed(s):
        if buf is None:
            s.damaged.append((chunk, damage))
            continue
        try:
            _feed_chunk(s, chunk, buf, feed)
        except mc.DamagedChunk as exc:
            # Corrupt data inside one chunk: skip it (its ticks become a gap), keep the rest.
            s.damaged.append((chunk, str(exc)))
    if s.loose:
        mm_u8 = np.frombuffer(s.mm, dtype=np.uint8)
        feed(s.mm, mm_u8, {k: np.asarray(v, dtype=np.int64) for k, v in s.loose.items()})
        del mm_u8
    return _Read(s, decoded, counts, first_last)


def _index_fits(buf: bytes, u8: np.ndarray, indexed: Mapping[int, np.ndarray]) -> bool:
    """Every offset of a chunk's message index starts a whole message of its channel."""
    n = len(buf)
    for cid, offs in indexed.items():
        if len(offs) == 0:
            continue
        o = np.asarray(offs, dtype=np.int64)
        if int(o.min()) < 0 or int(o.max()) + 11 > n:
            return False
        if np.any(u8[o] != mc.OP_MESSAGE):
            return False
        ch = u8[o + 9].astype(np.int64) | (u8[o + 10].astype(np.int64) << 8)
        if np.any(ch != cid):
            return False
        if int((o + 9 + lengths(buf, n, o)).max()) > n:
            return False
    return True


def _feed_chunk(
    s: mc.Scan,
    chunk: mc.ChunkRef,
    buf: bytes,
    feed: Callable[[Any, np.ndarray, Mapping[int, np.ndarray]], int],
) -> None:
    u8 = np.frombuffer(buf, dtype=np.uint8)
    if chunk.indexed and not _index_fits(buf, u8, chunk.indexed):
        # the message index (which has no CRC) is damaged, the chunk itself is not: walk it
        feed(buf, u8, _unindexed(s, buf, u8, {}))
        return
    if chunk.indexed and all(cid in s.channels for cid in chunk.indexed):
        # The usual case: decode what the index lists; walk the chunk only if those
        # messages do not account for all its bytes (schema or channel records, or
        # messages the index misses).
        if feed(buf, u8, chunk.indexed) != len(buf):
            feed(buf, u8, _unindexed(s, buf, u8, chunk.indexed))
    else:  # no index (a killed recording's last chunk), or channels defined inside
        extra = _unindexed(s, buf, u8, chunk.indexed)
        per: dict[int, np.ndarray] = dict(chunk.indexed)
        for cid, offs in extra.items():
            per[cid] = np.sort(np.concatenate([per[cid], offs])) if cid in per else offs
        feed(buf, u8, per)


def _series(r: _Read, topic: str) -> Series | None:
    chans = [c for cid, c in sorted(r.decoded.items()) if c.topic == topic]
    if not chans:
        return None
    parts = [c.cols.finish() for c in chans if c.cols.n]
    if not parts:
        parts = [{k: np.zeros(0, dtype=v) for k, v in chans[0].dtypes.items()}]
    if len(parts) == 1:
        cols = parts[0]
    else:  # one topic recorded on several channels: merge in time order
        common = set.intersection(*(set(p) for p in parts))
        cols = {k: np.concatenate([p[k] for p in parts]) for k in parts[0] if k in common}
        order = np.argsort(cols["time_ns"], kind="stable")
        cols = {k: v[order] for k, v in cols.items()}
    time_ns = cols.pop("time_ns")
    return Series(time_ns=time_ns, columns=cols)


def _check_fields(path: Path, topic: str, series: Series) -> None:
    missing = [f for f in REQUIRED_FIELDS.get(topic, ()) if f not in series]
    if missing:
        raise LogFormatError(
            f"{path}: {topic} schema lacks the contract fields {', '.join(missing)}"
        )


def _metadata(path: Path, s: mc.Scan) -> tuple[dict[str, str], list[str]]:
    meta = dict(s.metadata.get(METADATA_NAME, {}))
    meta.update(s.metadata.get(UPDATE_METADATA_NAME, {}))  # learned after the start
    warnings: list[str] = []
    if not meta:
        warnings.append(f"no '{METADATA_NAME}' metadata record: design checks are skipped")
        return meta, warnings
    raw = meta.get("schema_version")
    if raw is None:
        warnings.append("metadata has no schema_version; read as version 1")
        return meta, warnings
    try:
        version = int(raw)
    except ValueError:
        msg = f"{path}: schema_version {printable(raw)} is not a number"
        raise LogFormatError(msg) from None
    if version > SCHEMA_VERSION:
        msg = f"{path}: log schema {version} is newer than this reader ({SCHEMA_VERSION})"
        raise LogFormatError(msg)
    return meta, warnings


def _plan(s: mc.Scan) -> str | None:
    for _name, media, data in s.attachments:
        if media == PLAN_ATTACHMENT_MEDIA_TYPE:
            return data.decode("utf-8", errors="replace")
    return None


def _plan_duration_s(plan_text: str | None) -> float | None:
    if plan_text is None:
        return None
    try:
        value = tomllib.loads(plan_text).get("duration_s")
    except tomllib.TOMLDecodeError:
        return None
    return float(value) if isinstance(value, int | float) else None


def _how_it_ended(s: mc.Scan) -> str:
    """Why a recording without state samples ended, from its ``trial_end`` record (a
    bus that stayed silent, say), so the one line a user gets says it."""
    end = s.metadata.get(END_METADATA_NAME)
    why = None if end is None else TrialEnd.from_metadata(end).reason
    return f"; the recording ended: {plain(why, limit=200)}" if why else ""


def _topic_list(s: mc.Scan) -> str:
    found = sorted({plain(c.topic) for c in s.channels.values()})
    return ", ".join(found) if found else "no topics at all"


def _unreadable(s: mc.Scan) -> LogFormatError:
    """The error for a file of which no chunk could be read, saying why."""
    if not s.stop:
        return LogFormatError(
            f"{s.path}: unfinished file with no complete chunk ({count(s.file_size, 'byte')}): "
            "the recorder stopped before its first flush, there is no data to read"
        )
    why = (
        f"the summary cannot help ({s.summary_problem})"
        if s.summary_problem
        else "there is no summary to read past it"
    )
    return LogFormatError(f"{s.path}: no data can be read: {s.stop}, before any chunk, and {why}")


def _damage_warnings(r: _Read, state: Series) -> list[str]:
    """One warning for each damaged part of the file read past or lost, and how many
    messages of each topic that cost (where the summary counts them)."""
    s = r.scan
    out = list(s.notes)
    lost = {c.file_offset for c, _ in s.damaged}
    for c in s.chunks:
        if c.via_index and c.file_offset not in lost:
            out.append(
                f"the chunk at byte {c.file_offset} has a damaged record header: "
                "read through the summary's chunk index"
            )
    # times from the start of the recording: the first chunk's, even when it is the lost one
    origin = min([int(state.time_ns[0]), *(c.start_time_ns for c in s.chunks)])
    for chunk, reason in s.damaged:
        out.append(
            f"{LOST_CHUNK} {chunk.file_offset} (log time "
            f"{(chunk.start_time_ns - origin) * 1e-9:.3f}–"
            f"{(chunk.end_time_ns - origin) * 1e-9:.3f} s) skipped: {reason}"
            f"{'; its record header is damaged too' if chunk.via_index else ''}"
        )
    for offset, op, reason in s.damaged_records:
        out.append(f"damaged record (opcode 0x{op:02x}) at byte {offset} skipped: {reason}")
    short = [
        f"{plain(ch.topic)} {n - r.counts.get(cid, 0)} of {n}"
        for cid, n in sorted((s.statistics or {}).items())
        if (ch := s.channels.get(cid)) is not None and r.counts.get(cid, 0) < n
    ]
    if short and (s.damaged or s.damaged_records or s.notes):
        out.append(f"{LOST_MESSAGES} (of the summary's counts): {', '.join(short)}")
    if s.stop:
        out.append(f"{LOST_TAIL} {s.stop}: the {s.unreadable_bytes} bytes from there on are lost")
    return out


def to_log(r: _Read) -> TrialLog:
    """The :class:`TrialLog` of what :func:`read` decoded, with its data quality; raises
    :class:`LogFormatError` for what :func:`load` refuses."""
    s = r.scan
    path = s.path
    state = _series(r, TOPIC_STATE)
    if state is None and not s.finished and not s.chunks and not s.loose:
        raise _unreadable(s)
    if state is None:
        unfinished = "" if s.finished else " (unfinished file)"
        raise LogFormatError(
            f"{path}: no {TOPIC_STATE} topic{unfinished}; it has {_topic_list(s)}{_how_it_ended(s)}"
        )
    _check_fields(path, TOPIC_STATE, state)
    if len(state) == 0:
        why = f" (every chunk damaged: {s.damaged[0][1]})" if s.damaged else ""
        raise LogFormatError(f"{path}: {TOPIC_STATE} has no messages{why}{_how_it_ended(s)}")
    meta, warnings = _metadata(path, s)
    warnings += _damage_warnings(r, state)
    cols = dict(state.columns)
    bad_stamps = sum(c.stamp_mismatches for c in r.decoded.values() if c.topic == TOPIC_STATE)
    if bad_stamps:
        what = count(bad_stamps, f"{TOPIC_STATE} message")
        warnings.append(f"{what} whose stamp differs from log_time")
    tick = cols["tick"]
    # uint64 ticks < 2**63 reinterpret exactly as int64: a view, not a 29 MB copy per hour
    cols["tick"] = tick.view(np.int64) if tick.dtype == np.uint64 else tick.astype(np.int64)
    for k in STATE_FIELDS[1:]:
        cols[k] = cols[k].astype(np.float64, copy=False)
    state = Series(time_ns=state.time_ns, columns=cols)
    plant = _series(r, TOPIC_PLANT)
    if plant is not None:
        _check_fields(path, TOPIC_PLANT, plant)
        pcols = dict(plant.columns)
        for k in PLANT_FIELDS:
            pcols[k] = pcols[k].astype(np.float64, copy=False)
        plant = Series(time_ns=plant.time_ns, columns=pcols)
    nozzles = _series(r, TOPIC_NOZZLES)
    if nozzles is not None:
        _check_fields(path, TOPIC_NOZZLES, nozzles)
    events: tuple[LoggedEvent, ...] = ()
    ev = _series(r, TOPIC_EVENTS)
    if ev is not None:
        _check_fields(path, TOPIC_EVENTS, ev)
        events = tuple(
            LoggedEvent(int(t), str(k), str(d))
            for t, k, d in zip(ev.time_ns.tolist(), ev["kind"], ev["detail"], strict=True)
        )
    plan_text = _plan(s)
    quality = assess(
        state,
        plant=plant,
        metadata=meta,
        finished=s.finished,
        unreadable_bytes=s.unreadable_bytes,
        plan_duration_s=_plan_duration_s(plan_text),
        extra_warnings=tuple(warnings),
        end=s.metadata.get(END_METADATA_NAME),
    )
    return TrialLog(
        path=str(path),
        metadata=meta,
        state=state,
        plant=plant,
        nozzles=nozzles,
        events=events,
        quality=quality,
        plan_text=plan_text,
    )


#: The topics :func:`load` decodes (the others are counted, not decoded).
LOG_TOPICS = {t.name for t in TOPICS if t.loaded}


class OpenLog:
    """A log scanned once (:func:`open_log`): its topics, attachments, metadata records
    and ending from that scan, the :class:`TrialLog` decoded on first use (with the
    ``also`` topics of :func:`open_log` in the same pass), any other topic on demand."""

    def __init__(self, scan: mc.Scan, *, fast: bool, also: Iterable[str] = ()) -> None:
        self._scan = scan
        self._fast = fast
        self._topics = LOG_TOPICS | set(also)
        self._read: _Read | None = None
        self._log: TrialLog | None = None

    def __enter__(self) -> OpenLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self._scan.close()

    @property
    def path(self) -> Path:
        return self._scan.path

    @property
    def file_size_bytes(self) -> int:
        return self._scan.file_size

    @property
    def topics(self) -> list[str]:
        """The topics the log has channels for (unfinished files too)."""
        return sorted({c.topic for c in self._scan.channels.values()})

    @property
    def attachments(self) -> list[tuple[str, str, bytes]]:
        """Every attachment as (name, media type, bytes)."""
        return [(name, media, bytes(data)) for name, media, data in self._scan.attachments]

    @property
    def metadata_records(self) -> dict[str, dict[str, str]]:
        """Every metadata record by name (records of one name merged in file order)."""
        return {name: dict(values) for name, values in self._scan.metadata.items()}

    @property
    def metadata(self) -> dict[str, str]:
        """The ``trial`` record with every ``trial_update`` applied."""
        meta = dict(self._scan.metadata.get(METADATA_NAME, {}))
        meta.update(self._scan.metadata.get(UPDATE_METADATA_NAME, {}))
        return meta

    @property
    def ending(self) -> TrialEnd | None:
        """The ``trial_end`` record; ``None`` without one (a killed recorder's file)."""
        end = self._scan.metadata.get(END_METADATA_NAME)
        return None if end is None else TrialEnd.from_metadata(end)

    def _decoded(self) -> _Read:
        if self._read is None:
            self._read = read(self._scan, self._topics, fast=self._fast)
        return self._read

    @property
    def log(self) -> TrialLog:
        """The trial log (raises :class:`LogFormatError` for what :func:`load` refuses)."""
        if self._log is None:
            self._log = to_log(self._decoded())
        return self._log

    def topic(self, topic: str) -> Series:
        """Any one topic as a :class:`Series` (see :func:`load_topic`)."""
        if self._read is not None and topic in self._topics:
            r = self._read
        else:  # a pass of its own over the chunks; the damage it meets is counted once
            damaged = list(self._scan.damaged)
            r = read(self._scan, {topic}, fast=self._fast)
            self._scan.damaged[:] = damaged
        series = _series(r, topic)
        if series is None:
            msg = f"{self.path}: no topic {plain(topic)} (topics: {_topic_list(self._scan)})"
            raise LogFormatError(msg)
        return series


def open_log(path: str | Path, *, fast: bool = True, also: Iterable[str] = ()) -> OpenLog:
    """Scan a log once, for ``with open_log(path) as log:``. ``also`` names topics beyond
    the trial log's (``/can/frames``) to decode in the same pass. Raises
    :class:`LogFormatError` for a file that is not MCAP (see :func:`load`)."""
    return OpenLog(mc.scan(path), fast=fast, also=also)


@contextlib.contextmanager
def counting_scans() -> Iterator[list[Path]]:
    """The paths of every scan begun inside the ``with`` block (one log, one scan: the
    tests and benchmarks count them)."""
    seen: list[Path] = []
    mc.SCAN_HOOKS.append(seen.append)
    try:
        yield seen
    finally:
        mc.SCAN_HOOKS.remove(seen.append)


def load(path: str | Path, *, fast: bool = True) -> TrialLog:
    """Load a trial log. ``fast=False`` forces the general decoder on every topic.

    Raises :class:`LogFormatError` (one line naming the file) for a file that is not
    MCAP, is empty, has a truncated header, has no ``/sprayer/state``, whose state schema
    lacks a contract field, or whose ``schema_version`` is newer than this reader's.
    """
    with open_log(path, fast=fast) as log:
        return log.log


def attachments(path: str | Path) -> list[tuple[str, str, bytes]]:
    """Every attachment of a log as (name, media type, bytes); unfinished files too."""
    with open_log(path) as log:
        return log.attachments


def metadata_records(path: str | Path) -> dict[str, dict[str, str]]:
    """Every metadata record of a log by name (``trial``, ``trial_update``, ``trial_end``
    …; records of one name merged in file order)."""
    with open_log(path) as log:
        return log.metadata_records


def topics(path: str | Path) -> list[str]:
    """The topics a log has channels for (unfinished files too)."""
    with open_log(path) as log:
        return log.topics


def load_topic(path: str | Path, topic: str, *, fast: bool = True) -> Series:
    """Any one topic as a :class:`Series` (fields by schema name, dotted when nested).

    Strings and sequences are object arrays (``uint8[]``: ``bytes``). Raises
    :class:`LogFormatError` when the log has no such topic.
    """
    with open_log(path, fast=fast) as log:
        return log.topic(topic)
