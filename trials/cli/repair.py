"""``trial repair``: rewrite a log whose recorder was killed as a finished file.

A recorder killed outright (SIGKILL, a power cut) leaves a file without its summary.
This project's loader reads it up to its last complete chunk, but other readers (Rerun's
MCAP loader, mcap-ros2-support) refuse it. ``repair`` loads what the file holds and
writes it again, with a summary, through the project's own writer: the same messages
(contract topics: state, plant, nozzles, events, CAN frames), the metadata (with any
``trial_update`` applied), the attachments, and a ``trial_end`` record that says it was
repaired and from what.
"""

from __future__ import annotations

import dataclasses
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any, Final

import typer

from trials.cli._common import ForceOption, check_log_output, check_outputs
from trials.cli._feedback import interruptible
from trials.contract import (
    END_METADATA_NAME,
    PLAN_ATTACHMENT_MEDIA_TYPE,
    TOPIC_CAN_FRAMES,
    TOPICS,
    EndedBy,
    TrialEnd,
)
from trials.errors import TrialError
from trials.output import replacing
from trials.source import Block
from trials.wording import count

__all__ = ["repair"]

#: The topics a repair writes again (the log contract's).
_CARRIED: Final = frozenset(t.name for t in TOPICS)
#: Log time per block written: the writer closes a chunk at least every second anyway.
_BLOCK_S = 0.5


def _blocks(log: Any, frames: list[Any]) -> Iterator[Block]:
    """Everything the log holds, in blocks of ``_BLOCK_S`` of log time."""
    import numpy as np

    from pipeline.replay import log_blocks

    firsts = [int(log.state.time_ns[0])]
    lasts = [int(log.state.time_ns[-1])]
    for series in (log.plant, log.nozzles):
        if series is not None and len(series):
            firsts.append(int(series.time_ns[0]))
            lasts.append(int(series.time_ns[-1]))
    for times in ([e.time_ns for e in log.events], [f.time_ns for f in frames]):
        if times:
            firsts.append(min(times))
            lasts.append(max(times))
    start, end = min(firsts), max(lasts) + 1
    frame_t = np.array([f.time_ns for f in frames], dtype=np.int64)
    step_ns = round(_BLOCK_S * 1e9)
    windows = range(start, end, step_ns)
    blocks = log_blocks(log, start_ns=start, end_ns=end, block_s=_BLOCK_S)
    for lo, block in zip(windows, blocks, strict=True):  # one block a window
        if len(frames):
            a, b = np.searchsorted(frame_t, [lo, min(lo + step_ns, end)])
            block.frames = frames[int(a) : int(b)]
        yield block


def _ending(
    ended: TrialEnd | None, source: Path, ticks: int, writer: Any, *, finished: bool
) -> TrialEnd:
    """The ``trial_end`` of the repaired file. A source that has one (a finished file, an
    earlier repair) keeps how it ended, its counters and its error; only the message
    count is the new file's. One without (its recorder was killed, or a writer that
    records no ending) ends ``repaired``. ``source_finished`` is whether the source was
    a finished file (a damaged finished file is repaired too)."""
    if ended is not None:
        return dataclasses.replace(
            ended,
            repaired_from=ended.repaired_from or str(source),
            source_finished=finished if ended.source_finished is None else ended.source_finished,
            messages=writer.message_count,
        )
    return TrialEnd(
        EndedBy.REPAIRED,
        repaired_from=str(source),
        source_finished=finished,
        ticks=ticks,
        messages=writer.message_count,
    )


@interruptible
def repair(
    log_path: Annotated[Path, typer.Argument(metavar="LOG", help="The unfinished log (.mcap).")],
    output: Annotated[Path, typer.Option("-o", "--output", help="The repaired log to write.")],
    force: ForceOption = False,
) -> None:
    """Rewrite a log whose recorder was killed as a finished file other tools open.

    The input is only read. What its last, incomplete chunk held is lost already (at most
    about a second); everything before it is kept.
    """
    from pipeline.loader import LOSS_WARNINGS, open_log
    from pipeline.log import frames_from_series
    from recorder.writer import LogWriter

    check_log_output(output)
    check_outputs([output], inputs=[log_path], force=force)
    with open_log(log_path, also=[TOPIC_CAN_FRAMES]) as source:  # one scan of the input
        log = source.log
        present = source.topics
        frames = (
            list(frames_from_series(source.topic(TOPIC_CAN_FRAMES)))
            if TOPIC_CAN_FRAMES in present
            else []
        )
        files = source.attachments
        ended = source.ending
    for topic in sorted(set(present) - _CARRIED):
        print(f"warning: {topic} is not a contract topic: not carried over", file=sys.stderr)
    plan = next(((n, d) for n, m, d in files if m == PLAN_ATTACHMENT_MEDIA_TYPE), None)
    with (
        replacing(output, force=force) as tmp,  # a whole repaired file or none
        LogWriter(
            tmp,
            metadata=log.metadata,
            plan_text=plan[1].decode("utf-8", "replace") if plan else None,
            plan_filename=plan[0] if plan else "plan.toml",
            force=True,  # the temporary file is this process's own
        ) as writer,
    ):
        for name, media, data in files:
            if media != PLAN_ATTACHMENT_MEDIA_TYPE:
                writer.add_attachment(name, media, data)
        for block in _blocks(log, frames):
            writer.write(block)
        end = _ending(ended, log_path, len(log.state), writer, finished=log.quality.finished)
        lost = [w for w in log.quality.warnings if w.startswith(LOSS_WARNINGS)]
        if lost:  # the repaired file has no damage to show: say what the source lost
            end = dataclasses.replace(end, source_damage="; ".join(lost))
        writer.add_metadata(END_METADATA_NAME, end.to_metadata())
        writer.close()
        if writer.message_count == 0:
            raise TrialError(f"{log_path}: nothing to repair")
    kept = "" if not log.quality.warnings else f"; {log.quality.warnings[0]}"
    ticks, messages = count(len(log.state), "tick"), count(writer.message_count, "message")
    typer.echo(f"wrote {output}: {ticks}, {messages}{kept}")
