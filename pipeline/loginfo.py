"""What an MCAP file holds, for ``trial info``: every topic with its schema, message count
and time range, and the loaded trial log when it is one.

A file from another tool (no ``/sprayer/state`` channel and no ``trial`` metadata
record) is not refused: :func:`inspect` lists what it holds and says it is not a trial
log, so a user who gave the wrong file sees what they gave. A trial log that cannot be
read (a damaged one, an unknown schema version) raises as :func:`pipeline.loader.load`
does.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from pipeline import _mcapscan as mc
from pipeline._printable import plain
from pipeline._ros2msg import parse_schema
from pipeline.loader import LOG_TOPICS, read, to_log
from pipeline.log import TrialLog
from trials.contract import METADATA_NAME, TOPIC_STATE
from trials.errors import LogFormatError

__all__ = ["LogInfo", "TopicInfo", "inspect"]


@dataclass(frozen=True)
class TopicInfo:
    """One topic of a log as ``trial info`` shows it (times: ``log_time``, ns)."""

    topic: str
    schema_name: str
    message_count: int
    fields: tuple[str, ...]
    schema_encoding: str = ""
    message_encoding: str = ""
    start_time_ns: int | None = None
    end_time_ns: int | None = None


@dataclass(frozen=True)
class LogInfo:
    """What :func:`inspect` found: every topic with its count, and the loaded log.

    ``log`` is ``None`` for a file that is not a trial log; ``not_trial_log`` says why.
    """

    log: TrialLog | None
    topics: tuple[TopicInfo, ...]
    file_size_bytes: int
    attachments: tuple[str, ...]
    path: str = ""
    finished: bool = True
    not_trial_log: str = ""
    metadata_records: dict[str, dict[str, str]] = field(default_factory=dict)

    @property
    def time_range_ns(self) -> tuple[int, int] | None:
        """The first and last ``log_time`` of any message, or ``None`` when it has none."""
        starts = [t.start_time_ns for t in self.topics if t.start_time_ns is not None]
        ends = [t.end_time_ns for t in self.topics if t.end_time_ns is not None]
        return (min(starts), max(ends)) if starts and ends else None

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``log`` (as in a report, ``None`` when not a trial log), topics,
        metadata, attachments."""
        from pipeline.report import log_summary

        span = self.time_range_ns
        return {
            "path": self.path,
            "trial_log": self.log is not None,
            "not_trial_log": self.not_trial_log or None,
            "finished": self.finished,
            "log": (
                None
                if self.log is None
                else log_summary(self.log, file_size_bytes=self.file_size_bytes).to_dict()
            ),
            "file_size_bytes": self.file_size_bytes,
            "start_time_ns": span[0] if span else None,
            "end_time_ns": span[1] if span else None,
            "topics": [
                {
                    "topic": t.topic,
                    "schema": t.schema_name,
                    "schema_encoding": t.schema_encoding,
                    "message_encoding": t.message_encoding,
                    "messages": t.message_count,
                    "fields": list(t.fields),
                    "start_time_ns": t.start_time_ns,
                    "end_time_ns": t.end_time_ns,
                }
                for t in self.topics
            ],
            "metadata": {} if self.log is None else dict(self.log.metadata),
            "metadata_records": {k: dict(v) for k, v in self.metadata_records.items()},
            "attachments": list(self.attachments),
        }


def _fields(schema: mc.SchemaRecord | None, decoded: tuple[str, ...] | None) -> tuple[str, ...]:
    if decoded is not None:
        return decoded
    if schema is None or schema.encoding != "ros2msg":
        return ()
    try:
        msg = parse_schema(schema.name, schema.data.decode("utf-8", "replace"))
    except LogFormatError:
        return ()
    return tuple(plain(f.name) for f in msg.fields if f.name != "stamp")


def inspect(path: str | Path) -> LogInfo:
    """Every topic with its schema, message count and time range, plus the loaded log
    (for ``trial info``). Raises :class:`LogFormatError` for a file that is not MCAP, and
    for a trial log that :func:`pipeline.loader.load` refuses."""
    s = mc.scan(path)
    try:
        r = read(s, LOG_TOPICS, fast=True, spans=True)
        is_trial = any(c.topic == TOPIC_STATE for c in s.channels.values())
        if is_trial or METADATA_NAME in s.metadata:
            log: TrialLog | None = to_log(r)
            why = ""
        else:
            log = None
            why = f"no {TOPIC_STATE} topic and no '{METADATA_NAME}' metadata record"
        groups: dict[str, list[int]] = {}
        for cid, ch in sorted(s.channels.items()):  # one topic may span several channels
            groups.setdefault(ch.topic, []).append(cid)
        topics = []
        for topic, cids in sorted(groups.items()):
            ch = s.channels[cids[0]]
            schema = s.schemas.get(ch.schema_id)
            dec = r.decoded.get(cids[0])
            spans = [r.spans[c] for c in cids if c in r.spans]
            topics.append(
                TopicInfo(
                    topic=plain(topic),
                    schema_name=plain(schema.name) if schema else "",
                    message_count=sum(r.counts.get(c, 0) for c in cids),
                    fields=_fields(schema, tuple(k for k in dec.dtypes if k != "time_ns"))
                    if dec
                    else _fields(schema, None),
                    schema_encoding=plain(schema.encoding) if schema else "",
                    message_encoding=plain(ch.message_encoding),
                    start_time_ns=min(a for a, _b in spans) if spans else None,
                    end_time_ns=max(b for _a, b in spans) if spans else None,
                )
            )
        return LogInfo(
            log=log,
            topics=tuple(topics),
            file_size_bytes=s.file_size,
            attachments=tuple(plain(name) for name, _m, _d in s.attachments),
            path=str(s.path),
            finished=s.finished,
            not_trial_log=why,
            metadata_records={k: dict(v) for k, v in s.metadata.items()},
        )
    finally:
        s.close()
