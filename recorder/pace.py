"""Pace a source at a multiple of real time (a simulated trial watched live)."""

from __future__ import annotations

import time
from collections.abc import Iterator, Mapping
from typing import Any

from trials.source import Block, Source

__all__ = ["PacedSource"]


class PacedSource:
    """Yield the blocks of ``source`` no faster than ``speed`` × real time.

    A block is released when the wall clock has reached its last sample's log time
    (divided by ``speed``) since the first block; a source slower than that is not held
    back. Other attributes (``close``, counters) are those of the wrapped source.
    """

    def __init__(self, source: Source, *, speed: float) -> None:
        if not speed > 0:
            raise ValueError(f"speed must be > 0, got {speed!r}")
        self._source = source
        self._speed = speed

    @property
    def metadata(self) -> Mapping[str, str]:
        return self._source.metadata

    @property
    def expected_ticks(self) -> int | None:
        return self._source.expected_ticks

    def __getattr__(self, name: str) -> Any:
        return getattr(self._source, name)

    def blocks(self) -> Iterator[Block]:
        start_wall: float | None = None
        first_ns: int | None = None
        for block in self._source.blocks():
            if len(block.state):
                last_ns = int(block.state["time_ns"][-1])
                if start_wall is None or first_ns is None:
                    start_wall, first_ns = time.monotonic(), int(block.state["time_ns"][0])
                due = start_wall + (last_ns - first_ns) * 1e-9 / self._speed
                wait_s = due - time.monotonic()
                if wait_s > 0:
                    time.sleep(wait_s)
            yield block
