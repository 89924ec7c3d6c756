"""The in-memory trial log every analysis stage reads.

Data convention (stated once, here): each topic is a :class:`Series`, arrays indexed by
``time_ns`` (int64 nanoseconds, as in the log, not shifted), one 1-D numpy array per
field, the unit in every field name (``pressure_bar``, ``voltage_v``). Stages convert to
float seconds from the start of the log themselves (:meth:`TrialLog.seconds`). Optional
topics that a log lacks (``/sprayer/plant`` on rig logs) are ``None``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

__all__ = ["DataQuality", "Gap", "LoggedEvent", "Series", "TrialLog"]


@dataclass(frozen=True)
class Series:
    """One topic: ``time_ns`` (int64, shape (n,)) and one array of shape (n,) per field."""

    time_ns: np.ndarray
    columns: Mapping[str, np.ndarray]

    def __len__(self) -> int:
        return int(self.time_ns.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.columns[name]

    def __contains__(self, name: object) -> bool:
        return name in self.columns


class LoggedEvent(NamedTuple):
    """A message of ``/sprayer/events``."""

    time_ns: int
    kind: str
    detail: str


class Gap(NamedTuple):
    """Lost controller samples: ``missing_ticks`` ticks after the sample at ``time_ns``."""

    time_ns: int
    duration_ns: int
    missing_ticks: int


@dataclass(frozen=True)
class DataQuality:
    """What the loader found wrong with the data (nothing here is fatal)."""

    gaps: tuple[Gap, ...] = ()
    duplicate_times: int = 0
    backward_times: int = 0
    nan_counts: Mapping[str, int] = field(default_factory=dict)
    declared_rate_hz: float | None = None
    observed_rate_hz: float | None = None
    finished: bool = True
    #: Human-readable warnings (unfinished file, missing data, rate mismatch).
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class TrialLog:
    """A loaded trial log. ``metadata`` is the ``trial`` record (all strings)."""

    path: str
    metadata: Mapping[str, str]
    state: Series
    plant: Series | None
    nozzles: Series | None
    events: tuple[LoggedEvent, ...]
    quality: DataQuality
    plan_text: str | None = None

    @property
    def start_ns(self) -> int:
        """The first ``/sprayer/state`` time, the origin of every time in a report."""
        return int(self.state.time_ns[0]) if len(self.state) else 0

    def seconds(self, time_ns: np.ndarray) -> np.ndarray:
        """Float seconds since :attr:`start_ns` (analysis only)."""
        return (np.asarray(time_ns, dtype=np.int64) - self.start_ns) * 1e-9

    @property
    def duration_s(self) -> float:
        if len(self.state) < 2:
            return 0.0
        return float(self.state.time_ns[-1] - self.state.time_ns[0]) * 1e-9

    def nozzle_changes_ns(self) -> np.ndarray:
        """Times (int64 ns) at which the open sections changed; not the initial state."""
        nz = self.nozzles
        if nz is None or len(nz) < 2 or "open_mask" not in nz:
            return np.zeros(0, dtype=np.int64)
        mask = np.asarray(nz["open_mask"])
        changed = np.flatnonzero(mask[1:] != mask[:-1]) + 1
        return np.asarray(nz.time_ns, dtype=np.int64)[changed]

    def meta_float(self, key: str) -> float | None:
        """A metadata value as float, or None when absent or not a number."""
        try:
            return float(self.metadata[key])
        except (KeyError, ValueError):
            return None
