"""What flows from a source (simulator, CAN bus) to the writer and to live sinks.

A :class:`Source` yields :class:`Block` objects in time order, each covering a short span
(typically 100 controller ticks). Times are int64 nanoseconds throughout.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple, Protocol

import numpy as np

from trials.contract import NOZZLE_DTYPE, PLANT_DTYPE, STATE_DTYPE

__all__ = ["Block", "BlockSink", "CanFrame", "NozzleChange", "Source", "TrialEvent"]


class NozzleChange(NamedTuple):
    """The nozzle sections at ``time_ns``: bit k of ``open_mask`` is section k open."""

    time_ns: int
    open_mask: int
    sections: int


class TrialEvent(NamedTuple):
    """A sparse event: ``kind`` from :data:`trials.contract.EVENT_KINDS` or another."""

    time_ns: int
    kind: str
    detail: str


class CanFrame(NamedTuple):
    """One raw CAN frame as the bus gave it, with the bus's own timestamp."""

    time_ns: int
    arbitration_id: int
    is_extended_id: bool
    is_error_frame: bool
    is_remote_frame: bool
    dlc: int
    data: bytes
    channel: str


def _empty(dtype: np.dtype) -> np.ndarray:
    return np.zeros(0, dtype=dtype)


@dataclass
class Block:
    """Messages of one span of a trial, in time order within each topic.

    ``state`` has dtype :data:`STATE_DTYPE`, ``plant`` :data:`PLANT_DTYPE` (empty on rig
    logs), ``nozzles`` :data:`NOZZLE_DTYPE`.
    """

    state: np.ndarray = field(default_factory=lambda: _empty(STATE_DTYPE))
    plant: np.ndarray = field(default_factory=lambda: _empty(PLANT_DTYPE))
    nozzles: np.ndarray = field(default_factory=lambda: _empty(NOZZLE_DTYPE))
    events: list[TrialEvent] = field(default_factory=list)
    frames: list[CanFrame] = field(default_factory=list)


class Source(Protocol):
    """A producer of a trial: the simulator or a bus."""

    #: The ``trial`` metadata record (every key of ``METADATA_KEYS`` except
    #: ``software_version`` and ``started_at``, which the recorder adds).
    metadata: Mapping[str, str]
    #: Total ticks expected, or ``None`` when open-ended (a bus).
    expected_ticks: int | None

    def blocks(self) -> Iterator[Block]:
        """Yield blocks until the trial ends; closing the iterator stops the source."""
        ...


class BlockSink(Protocol):
    """Something that receives every block as it is recorded (a live viewer)."""

    def on_block(self, block: Block) -> None: ...

    def close(self) -> None: ...
