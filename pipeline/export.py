"""A log's time series as one table, for pandas, polars, DuckDB or a spreadsheet.

The table (:func:`log_table`) has one row per message time and one column per field:

* ``time_ns``: the message's ``log_time`` (int64 nanoseconds, absolute, as logged);
* ``time_s``: seconds from the first ``/sprayer/state`` message (the origin of every
  time in a report, :attr:`pipeline.log.TrialLog.start_ns`);
* the fields of ``/sprayer/state`` under their own names (``pressure_bar``, ``tick``);
* the fields of every other topic as ``TOPIC.FIELD``, ``TOPIC`` being the last part of
  the topic name (``plant.delay_s``, ``nozzles.open_mask``, ``events.kind``).

Topics are joined on time (a full outer join): a row holds every selected topic that has
a message at that time, and null where one has none (the simulator's state and plant
share their times; nozzle changes and events are sparse). Two messages of one topic at
the same time stay two rows (the k-th is joined with the other topics' k-th at that
time), so nothing is multiplied or dropped. Rows are in time order. Values are the
loader's arrays, unconverted: a float stays float64, ``tick`` int64, ``open_mask``
uint32; ``uint8[]`` fields (CAN frame data) are bytes, in CSV hex with a space between
bytes.

A Parquet file keeps the log's metadata in its schema metadata: ``trial`` (the metadata
record as JSON, ``trial_update`` applied), ``trial.source`` (the log's path),
``trial.plan`` (the attached plan's TOML, when there is one) and ``trial.topics``.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum
from pathlib import Path
from typing import Any, Final

import numpy as np
import pyarrow as pa

from pipeline.log import Series, TrialLog
from trials.contract import TOPIC_EVENTS, TOPIC_NOZZLES, TOPIC_PLANT, TOPIC_STATE, TOPICS
from trials.errors import TrialError

__all__ = ["DEFAULT_TOPICS", "ExportFormat", "LogTable", "export_log", "log_table"]

#: The topics exported when none are named (those a log has; state always).
DEFAULT_TOPICS: Final = tuple(t.name for t in TOPICS if t.loaded)
#: The join key beside ``time_ns``: a message's rank among its topic's at the same time.
_RANK: Final = "__rank"


class ExportFormat(StrEnum):
    CSV = "csv"
    PARQUET = "parquet"


@dataclass(frozen=True)
class LogTable:
    """The exported table and what it came from."""

    table: pa.Table
    topics: tuple[str, ...]
    metadata: dict[str, str]


def _prefix(topic: str) -> str:
    return "" if topic == TOPIC_STATE else topic.rstrip("/").rsplit("/", 1)[-1] + "."


def _ranks(time_ns: np.ndarray) -> np.ndarray:
    """Each message's rank among the messages of its topic with the same time."""
    order = np.argsort(time_ns, kind="stable")
    sorted_t = time_ns[order]
    first = np.searchsorted(sorted_t, sorted_t, side="left")
    ranks = np.empty(len(time_ns), dtype=np.int64)
    ranks[order] = np.arange(len(time_ns), dtype=np.int64) - first
    return ranks


def _column(values: np.ndarray) -> pa.Array:
    if values.dtype == object:
        items = values.tolist()
        if all(isinstance(v, bytes | bytearray) for v in items):
            return pa.array(items, type=pa.binary())
        return pa.array(items)
    return pa.array(values)


def _topic_table(topic: str, series: Series) -> pa.Table:
    t = np.asarray(series.time_ns, dtype=np.int64)
    cols: dict[str, pa.Array] = {"time_ns": pa.array(t), _RANK: pa.array(_ranks(t))}
    prefix = _prefix(topic)
    for name, values in series.columns.items():
        cols[prefix + name] = _column(np.asarray(values))
    return pa.table(cols)


def _events_series(log: TrialLog) -> Series:
    ev = log.events
    return Series(
        time_ns=np.array([e.time_ns for e in ev], dtype=np.int64),
        columns={
            "kind": np.array([e.kind for e in ev], dtype=object),
            "detail": np.array([e.detail for e in ev], dtype=object),
        },
    )


def _series_of(path: Path, log: TrialLog, topic: str, present: Sequence[str]) -> Series | None:
    from pipeline.loader import load_topic

    if topic == TOPIC_STATE:
        return log.state
    if topic == TOPIC_PLANT:
        return log.plant
    if topic == TOPIC_NOZZLES:
        return log.nozzles
    if topic == TOPIC_EVENTS:
        return _events_series(log) if topic in present else None
    if topic not in present:
        return None
    return load_topic(path, topic)


def log_table(path: str | os.PathLike[str], *, topics: Sequence[str] | None = None) -> LogTable:
    """Load ``path`` and join the ``topics`` (default :data:`DEFAULT_TOPICS`, those it
    has) into one table, as the module docstring describes.

    Raises :class:`~trials.errors.LogFormatError` for a file the loader refuses and
    :class:`~trials.errors.TrialError` for a named topic the log does not have.
    """
    from pipeline.loader import load
    from pipeline.loader import topics as topics_of

    p = Path(path)
    log = load(p)
    present = topics_of(p)
    wanted = list(dict.fromkeys(topics)) if topics else list(DEFAULT_TOPICS)
    tables: list[tuple[str, pa.Table]] = []
    for topic in wanted:
        series = _series_of(p, log, topic, present)
        if series is None:
            if topics:  # named on purpose: say it is not there
                listed = ", ".join(present) or "none"
                raise TrialError(f"{p}: no topic {topic} (topics: {listed})")
            continue
        tables.append((topic, _topic_table(topic, series)))
    joined = tables[0][1]
    for _topic, table in tables[1:]:
        joined = joined.join(table, keys=["time_ns", _RANK], join_type="full outer")
    joined = joined.sort_by([("time_ns", "ascending"), (_RANK, "ascending")])
    time_ns = joined.column("time_ns")
    time_s = pa.array((time_ns.to_numpy() - log.start_ns) * 1e-9)
    rest = [n for n in joined.column_names if n not in ("time_ns", _RANK)]
    table = pa.table({"time_s": time_s, "time_ns": time_ns, **{n: joined.column(n) for n in rest}})
    meta = {
        "trial": json.dumps(dict(log.metadata), sort_keys=True),
        "trial.source": str(p),
        "trial.topics": json.dumps([t for t, _ in tables]),
    }
    if log.plan_text is not None:
        meta["trial.plan"] = log.plan_text
    return LogTable(
        table=table.replace_schema_metadata(meta),
        topics=tuple(t for t, _ in tables),
        metadata=meta,
    )


def _csv_ready(table: pa.Table) -> pa.Table:
    """Binary columns as hex text, a space between bytes (``01 a0 ff``, as candump
    prints them): CSV has no bytes, and bare hex digits read back as numbers."""
    cols: dict[str, Any] = {}
    for name in table.column_names:
        col = table.column(name)
        if pa.types.is_binary(col.type):
            col = pa.array([None if v is None else v.hex(" ") for v in col.to_pylist()])
        cols[name] = col
    return pa.table(cols)


def export_log(
    path: str | os.PathLike[str],
    output: str | os.PathLike[str],
    *,
    fmt: ExportFormat,
    topics: Sequence[str] | None = None,
) -> LogTable:
    """Write :func:`log_table` of ``path`` to ``output`` (``-``: stdout, CSV only).

    The file is written under a temporary name in the output's folder and renamed over
    ``output`` when complete, so a crash or a full disk never leaves half a table under
    the name asked for. The caller checks ``output`` (exists, ``--force``) beforehand.
    """
    import pyarrow.csv as pacsv
    import pyarrow.parquet as pq

    result = log_table(path, topics=topics)
    if str(output) == "-":
        if fmt is not ExportFormat.CSV:
            raise TrialError("Parquet cannot go to stdout; give a file with -o")
        import sys

        sink = pa.BufferOutputStream()
        pacsv.write_csv(_csv_ready(result.table), sink)
        sys.stdout.write(sink.getvalue().to_pybytes().decode("utf-8"))
        return result
    out = Path(output)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        if fmt is ExportFormat.PARQUET:
            pq.write_table(result.table, tmp, compression="zstd")
        else:
            pacsv.write_csv(_csv_ready(result.table), tmp)
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, out)
    except OSError as exc:
        raise TrialError(f"{out}: cannot write the export ({exc.strerror or exc})") from None
    finally:
        tmp.unlink(missing_ok=True)
    return result
