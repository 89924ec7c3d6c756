"""Drive a :class:`~trials.source.Source` into a :class:`~recorder.writer.LogWriter`.

:func:`record` owns the end of a recording: SIGINT and SIGTERM stop it with a finished
file (the summary says which signal), an exception from the source still finishes the
file with what was recorded before it re-raises, and a failing live sink is dropped
without costing the recording. Signals are caught only while :func:`record` runs, and
only in the main thread (Python delivers them nowhere else).

A signal that comes while the source is producing a block is raised inside it (as a
``BaseException``, so a source can hand out one last block before it stops); one that
comes while a block is written lets that block finish. A source that yields often and
keeps state that an exception raised at an arbitrary point would leave half-changed (a
bus decoder between a frame taken off its queue and the row it completes) sets
``stops_between_blocks = True``: the signal then only asks it to stop, and the recording
ends at its next yield (the generator is closed there, then ``final_block()`` asked).
Four optional methods of a source are used when present: ``final_block()`` (what it
still held after an early stop), ``summary_metadata()`` (strings for the ``trial_end``
metadata record, e.g. bus counters),
``metadata_update()`` (asked after every block: keys of ``trial`` learned since, e.g.
a rig's parameters announced after the recording began; written at once as a
``trial_update`` record, so a killed recorder keeps them) and ``attachments()`` ((name,
media type, bytes) of files the log should carry, e.g. the DBC a bus is decoded with).
"""

from __future__ import annotations

import contextlib
import datetime as _dt
import os
import signal
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from types import FrameType
from typing import Any

import numpy as np

from recorder.writer import LogWriter
from trials.contract import (
    END_METADATA_NAME,
    UPDATE_METADATA_NAME,
    EndedBy,
    TrialEnd,
    log_duration_s,
)
from trials.errors import OutputWriteError, TrialError
from trials.source import Block, BlockSink, Source
from trials.wording import count

__all__ = ["END_METADATA_NAME", "EndedBy", "RecordSummary", "record"]

#: Called after each block with (ticks recorded so far, ticks expected or None).
ProgressCallback = Callable[[int, int | None], None]


@dataclass(frozen=True)
class RecordSummary:
    """What a recording wrote. ``duration_s`` is :func:`trials.contract.log_duration_s`
    (what ``trial info`` says of the same log); ``lost_ticks`` counts the gaps in the
    ``tick`` counter."""

    path: Path
    ticks: int
    duration_s: float
    size_bytes: int
    lost_ticks: int
    ended_by: EndedBy
    messages: int
    wall_s: float
    sink_errors: tuple[str, ...] = field(default=())

    def line(self) -> str:
        """The one-line summary ``trial record`` prints."""
        how = "" if self.ended_by is EndedBy.COMPLETE else f", stopped by {self.ended_by}"
        lost = f", {count(self.lost_ticks, 'lost tick')}" if self.lost_ticks else ""
        return (
            f"recorded {count(self.ticks, 'tick')} ({self.duration_s:.3f} s{lost}{how}), "
            f"{count(self.messages, 'message')}, {_human_bytes(self.size_bytes)} in "
            f"{self.wall_s:.1f} s "
            f"-> {self.path}"
        )


def _human_bytes(size: int) -> str:
    value = float(size)
    for unit in ("B", "KiB", "MiB"):
        if value < 1024:
            return f"{value:.0f} {unit}" if unit == "B" else f"{value:.1f} {unit}"
        value /= 1024
    return f"{value:.1f} GiB"


class _Stop(BaseException):
    """Raised from the signal handler to break a source out of a blocking wait.

    A BaseException, so that a source's own ``except Exception`` does not swallow it.
    """


class _Tally:
    """Counts ticks and tick gaps across blocks."""

    def __init__(self) -> None:
        self.ticks = 0
        self.lost = 0
        self.first_ns: int | None = None
        self.last_ns = 0
        self._last_tick: int | None = None

    def add(self, block: Block) -> None:
        state = block.state
        if len(state) == 0:
            return
        ticks = state["tick"].astype(np.int64)
        if self._last_tick is not None:
            ticks = np.concatenate(([self._last_tick], ticks))
        steps = np.diff(ticks)
        self.lost += int(steps[steps > 1].sum() - np.count_nonzero(steps > 1))
        self._last_tick = int(ticks[-1])
        self.ticks += len(state)
        if self.first_ns is None:
            self.first_ns = int(state["time_ns"][0])
        self.last_ns = int(state["time_ns"][-1])

    def duration_s(self, sample_rate_hz: float | None) -> float:
        if self.first_ns is None:
            return 0.0
        return log_duration_s(self.first_ns, self.last_ns, sample_rate_hz)


class _SignalGuard:
    """Turns SIGINT/SIGTERM into a stop request while active (main thread only)."""

    def __init__(self, *, interrupt_source: bool = True) -> None:
        self.received: EndedBy | None = None
        self.in_source = False
        self.interrupt_source = interrupt_source
        self._previous: dict[int, Any] = {}

    def _handle(self, signum: int, _frame: FrameType | None) -> None:
        if self.received is None:
            self.received = EndedBy.SIGINT if signum == signal.SIGINT else EndedBy.SIGTERM
        # Inside the writer or a sink, let the current step finish; a source waiting on a
        # bus is interrupted at once, unless it asked to stop only between its blocks.
        if self.in_source and self.interrupt_source:
            raise _Stop

    def __enter__(self) -> _SignalGuard:
        if threading.current_thread() is threading.main_thread():
            for signum in (signal.SIGINT, signal.SIGTERM):
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def __exit__(self, *_exc: object) -> None:
        for signum, handler in self._previous.items():
            signal.signal(signum, handler)


def _sample_rate_hz(metadata: Any) -> float | None:
    try:
        rate = float(metadata.get("sample_rate_hz", ""))
    except (TypeError, ValueError):
        return None
    return rate if rate > 0 else None


def _feed_sinks(sinks: list[BlockSink], block: Block, errors: list[str]) -> None:
    for sink in list(sinks):
        try:
            sink.on_block(block)
        except Exception as exc:  # a viewer going away must not cost the recording
            errors.append(f"{type(sink).__name__}: {type(exc).__name__}: {exc}")
            sinks.remove(sink)
            with contextlib.suppress(Exception):
                sink.close()


def _drive(
    source: Source, guard: _SignalGuard, take: Callable[[Block], None]
) -> BaseException | None:
    """Hand every block to ``take`` until the source ends or a signal comes.

    Returns the exception that ended it early, if any (the caller finishes the file first).
    """
    blocks: Iterator[Block] | None = None
    try:
        blocks = iter(source.blocks())
        while guard.received is None:
            guard.in_source = True
            try:
                block = next(blocks)
            except StopIteration:
                break
            finally:
                guard.in_source = False
            take(block)
    except _Stop:
        pass
    except BaseException as exc:
        return exc
    finally:
        guard.in_source = False
        close = getattr(blocks, "close", None)
        if close is not None:
            # Stops a generator source (its finally blocks run: a bus is released).
            with contextlib.suppress(Exception):
                close()
    return None


def _final_words(source: Source, take: Callable[[Block], None]) -> BaseException | None:
    """The optional ``final_block()`` of a source stopped early (what it still held)."""
    final = getattr(source, "final_block", None)
    if not callable(final):
        return None
    try:
        block = final()
        if isinstance(block, Block):
            take(block)
    except Exception as exc:
        return exc
    return None


def _source_attachments(source: Source) -> list[tuple[str, str, bytes]]:
    """The optional ``attachments()`` of a source (e.g. a bus's DBC)."""
    attachments = getattr(source, "attachments", None)
    return list(attachments()) if attachments is not None else []


def _source_end_metadata(source: Source) -> dict[str, str]:
    """The optional ``summary_metadata()`` of a source (e.g. a bus's error counters)."""
    summary = getattr(source, "summary_metadata", None)
    if not callable(summary):
        return {}
    try:
        return {str(k): str(v) for k, v in summary().items()}
    except Exception as exc:  # the counters are a bonus; the recording is what matters
        return {"summary_metadata_error": f"{type(exc).__name__}: {exc}"}


def _write_failed(writer: LogWriter) -> OutputWriteError:
    """The error of a recording whose file refused a write: what it holds, said truly."""
    assert writer.write_error is not None
    why = writer.write_error.strerror or str(writer.write_error)
    if writer.chunks_on_disk == 0:
        gone = "; the empty file was removed" if writer.discard() else ""
        return OutputWriteError(f"writing {writer.path} failed ({why}); nothing was recorded{gone}")
    return OutputWriteError(
        f"writing {writer.path} failed ({why}); what reached the disk before is readable: "
        f"trial info {writer.path} (trial repair finishes it)"
    )  # and close() writes nothing more: the file stays as the disk took it


@contextlib.contextmanager
def _write_failures(writer: LogWriter) -> Iterator[None]:
    """A write that fails while the recording ends (its trial_end, the summary)."""
    try:
        yield
    except OSError as exc:
        if writer.write_error is None or isinstance(exc, TrialError):
            raise
        raise _write_failed(writer) from None


def record(
    source: Source,
    path: str | os.PathLike[str],
    *,
    force: bool = False,
    plan_text: str | None = None,
    plan_filename: str = "plan.toml",
    sinks: Sequence[BlockSink] = (),
    progress: ProgressCallback | None = None,
    unique: bool = False,
) -> RecordSummary:
    """Record every block of ``source`` to a new log at ``path`` and return a summary.

    SIGINT/SIGTERM end the recording cleanly (``ended_by`` says which). An exception from
    the source finishes the file, then propagates with a note saying what was kept.
    Raises :class:`~trials.errors.OutputExistsError` if ``path`` exists and not ``force``
    (``unique``: the first free name of ``path``, ``<stem>-2.mcap``, … is used instead).
    A write that fails (a full disk) stops the recording and raises
    :class:`~trials.errors.OutputWriteError` saying what the file holds; a file that
    holds no chunk is removed first (it is only a header).
    """
    started = time.monotonic()
    tally = _Tally()
    sink_errors: list[str] = []
    live = list(sinks)
    ended_by = EndedBy.COMPLETE
    error: BaseException | None = None
    update: Callable[[], Mapping[str, str] | None] | None = getattr(source, "metadata_update", None)

    def take(block: Block) -> None:
        writer.write(block)
        if update is not None and (learned := update()):
            writer.add_metadata(UPDATE_METADATA_NAME, learned)
        tally.add(block)
        _feed_sinks(live, block, sink_errors)
        if progress is not None:
            progress(tally.ticks, source.expected_ticks)

    try:
        between = bool(getattr(source, "stops_between_blocks", False))
        with _SignalGuard(interrupt_source=not between) as guard:
            # Created under the guard: a Ctrl-C from here on always leaves a finished file.
            try:
                writer = LogWriter(
                    path,
                    metadata=source.metadata,
                    plan_text=plan_text,
                    plan_filename=plan_filename,
                    force=force,
                    unique=unique,
                )
            except OSError as exc:
                if isinstance(exc, TrialError):
                    raise
                why = exc.strerror or str(exc)
                msg = f"writing {path} failed ({why}); nothing was recorded"
                raise OutputWriteError(msg) from None
            with _write_failures(writer), writer:
                for name, media_type, payload in _source_attachments(source):
                    writer.add_attachment(name, media_type, payload)
                error = _drive(source, guard, take)
                if guard.received is not None:
                    ended_by = guard.received
                if error is None:
                    error = _final_words(source, take)
                if writer.write_error is not None:  # asked while the file is still open
                    raise _write_failed(writer)
                if error is not None:
                    ended_by = EndedBy.ERROR
                end = TrialEnd(
                    ended_by=ended_by,
                    ticks=tally.ticks,
                    lost_ticks=tally.lost,
                    messages=writer.message_count,
                    finished_at=_dt.datetime.now(_dt.UTC).isoformat(timespec="milliseconds"),
                    error=None if error is None else f"{type(error).__name__}: {error}",
                )
                end_meta = end.to_metadata() | _source_end_metadata(source)
                writer.add_metadata(END_METADATA_NAME, end_meta)
            if error is not None:
                error.add_note(
                    f"the log {writer.path} was finished with the {tally.ticks} ticks "
                    "recorded before the error"
                )
                raise error
    finally:
        for sink in live:
            try:
                sink.close()
            except Exception as exc:
                sink_errors.append(f"{type(sink).__name__}.close: {type(exc).__name__}: {exc}")
    return RecordSummary(
        path=writer.path,
        ticks=tally.ticks,
        duration_s=tally.duration_s(_sample_rate_hz(source.metadata)),
        size_bytes=writer.path.stat().st_size,
        lost_ticks=tally.lost,
        ended_by=ended_by,
        messages=writer.message_count,
        wall_s=time.monotonic() - started,
        sink_errors=tuple(sink_errors),
    )
