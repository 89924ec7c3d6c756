"""Live views: `trial record --view` and `trial replay` stream blocks to a viewer as they come.

Two sinks behind one small protocol, :class:`LiveView`: :class:`InProcessSink` runs rerun
in this process; :class:`pipeline.viewer._child.ChildSink` hands the blocks to a child
process through shared memory, which runs an :class:`InProcessSink` there, so that the
recorder keeps its CPU. :func:`LiveSink` picks one.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import replace
from pathlib import Path
from typing import Any, Protocol, cast

import rerun as rr

from pipeline.log import LoggedEvent
from pipeline.viewer._blueprint import blueprint_for
from pipeline.viewer._child import ChildSink, child_supported
from pipeline.viewer._layout import fields, gather
from pipeline.viewer._send import _close_stream, _open_stream, _RunWriter, check_outputs
from pipeline.viewer._sink_parts import BatchingSink, SinkOptions
from pipeline.viewer._spawn import DEFAULT_VIEWER_PORT, start_viewer
from trials.source import Block

__all__ = ["InProcessSink", "LiveSink", "LiveView"]


class LiveView(Protocol):
    """A :class:`trials.source.BlockSink` that shows the blocks in a viewer as they come.

    A viewer that fails raises :class:`TrialError` from ``on_block`` or ``close``.
    """

    @property
    def state_rows(self) -> int:
        """Rows of /sprayer/state sent so far."""
        ...

    def on_block(self, block: Block) -> None: ...

    def close(self) -> None:
        """Send what is held and close the recording (idempotent)."""
        ...


class InProcessSink(BatchingSink):
    """Sends the blocks from this process to the outputs of ``options``, held and sent
    together once ``batch_s`` of wall time (``clock``) has passed since the last send."""

    def __init__(
        self,
        options: SinkOptions,
        *,
        batch_s: float = 0.075,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        super().__init__(batch_s=batch_s, clock=clock)
        self._origin_ns = options.origin_ns
        self._closed = False
        metadata = options.metadata
        plant = metadata.get("source") == "sim"  # only the simulator logs /sprayer/plant
        self._rec = _open_stream(
            name=options.name or str(metadata.get("plan") or "live"),
            rrd=options.rrd,
            spawn=options.spawn,
            connect=options.connect,
            viewer_port=options.viewer_port,
            blueprint=blueprint_for([""], plant=[plant], analysis=False),
        )
        if metadata:
            any_values = cast(Any, rr.AnyValues)  # its **kwargs are typed as the first arg
            props = any_values(**{str(k): str(v) for k, v in metadata.items()})
            self._rec.send_property("trial", props)
        self._writer: _RunWriter | None = None
        self._rows = 0

    @property
    def state_rows(self) -> int:
        """Rows of /sprayer/state sent so far."""
        return self._rows

    def _send_batch(self, blocks: list[Block]) -> None:
        state = gather([b.state for b in blocks])
        if self._writer is None:
            if self._origin_ns is None and state.shape[0] == 0:
                self._hold(blocks)  # nothing to anchor trial_time to yet
                return
            origin = self._origin_ns if self._origin_ns is not None else int(state["time_ns"][0])
            self._writer = _RunWriter(self._rec, prefix="", origin_ns=origin)
        w = self._writer
        w.topic("state", state["time_ns"], fields(state))
        self._rows += int(state.shape[0])
        plant = gather([b.plant for b in blocks])
        w.topic("plant", plant["time_ns"], fields(plant))
        noz = gather([b.nozzles for b in blocks])
        w.nozzles(noz["time_ns"], noz["open_mask"], noz["sections"])
        w.events([LoggedEvent(e.time_ns, e.kind, e.detail) for b in blocks for e in b.events])

    def close(self) -> None:
        """Send what is held and close the recording (idempotent)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._send()
        finally:
            _close_stream(self._rec)


def LiveSink(  # a function under a class name: it was the class, callers build it as one
    *,
    metadata: Mapping[str, str],
    spawn: bool = False,
    connect: str | None = None,
    rrd: str | Path | None = None,
    viewer_port: int = DEFAULT_VIEWER_PORT,
    batch_s: float = 0.075,
    origin_ns: int | None = None,
    name: str | None = None,
    clock: Callable[[], float] = time.monotonic,
    in_process: bool = False,
) -> LiveView:
    """The live view for these outputs: a :class:`ChildSink` (POSIX), else, or with
    ``in_process``, an :class:`InProcessSink`.

    ``spawn`` shows the blocks in the viewer on ``viewer_port``, started here (before any
    block, so that a viewer that cannot start is an error before the recording begins)
    when none answers there; the child then finds it running. Raises
    :class:`TrialError` for outputs that cannot work.
    """
    options = SinkOptions(
        metadata=metadata, spawn=spawn, connect=connect, rrd=rrd, viewer_port=viewer_port,
        origin_ns=origin_ns, name=name,
    )  # fmt: skip
    if in_process or not child_supported():
        return InProcessSink(options, batch_s=batch_s, clock=clock)
    check_outputs(rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)
    if spawn:
        url = start_viewer(viewer_port)
        if connect is None:  # the child connects: asking a viewer again is slow
            options = replace(options, spawn=False, connect=url)
    # The child unpickles them: plain str and dict, whatever mapping and path came in.
    plain = replace(
        options,
        metadata={str(k): str(v) for k, v in metadata.items()},
        rrd=None if rrd is None else str(rrd),
    )
    return ChildSink(plain, batch_s=batch_s, clock=clock)
