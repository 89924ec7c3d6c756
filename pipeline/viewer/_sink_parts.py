"""What the two live sinks share: the options of a live view and the wall-clock batching.

:class:`pipeline.viewer._live.InProcessSink` sends to Rerun itself and
:class:`pipeline.viewer._child.ChildSink` hands the blocks to a child process that runs
an ``InProcessSink``; both hold blocks until ``batch_s`` of wall time has passed, and the
child is started with the very :class:`SinkOptions` the parent was given. No rerun here:
the recorder's side of the child sink must not pay for its import.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path

from pipeline.viewer._spawn import DEFAULT_VIEWER_PORT
from trials.source import Block

__all__ = ["BatchingSink", "SinkOptions"]


@dataclass(frozen=True)
class SinkOptions:
    """Where a live view goes (see :func:`pipeline.viewer.LiveSink`): ``origin_ns`` is the
    zero of ``trial_time`` (default: the first state sample seen), ``name`` the
    recording's (default: the plan's)."""

    metadata: Mapping[str, str]
    spawn: bool = False
    connect: str | None = None
    rrd: str | Path | None = None
    viewer_port: int = DEFAULT_VIEWER_PORT
    origin_ns: int | None = None
    name: str | None = None


class BatchingSink:
    """The base of the two live sinks: blocks are held until ``batch_s`` of ``clock`` time
    has passed since the last send (50–100 ms keeps a view fluid at a fraction of the cost
    of a send per block), then :meth:`_send_batch` gets them all."""

    def __init__(self, *, batch_s: float, clock: Callable[[], float]) -> None:
        self._batch_s = batch_s
        self._clock = clock
        self._pending: list[Block] = []
        self._last_send = clock()

    def on_block(self, block: Block) -> None:
        self._pending.append(block)
        if self._clock() - self._last_send >= self._batch_s:
            self._send()

    def _send(self) -> None:
        """Send what is held now (nothing when nothing is)."""
        blocks, self._pending = self._pending, []
        self._last_send = self._clock()
        if blocks:
            self._send_batch(blocks)

    def _hold(self, blocks: list[Block]) -> None:
        """Put ``blocks`` back in front, to go with the next batch."""
        self._pending[:0] = blocks

    def _send_batch(self, blocks: list[Block]) -> None:
        raise NotImplementedError
