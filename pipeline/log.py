"""The in-memory trial log every analysis stage reads.

Data convention (stated once, here): each topic is a :class:`Series`, arrays indexed by
``time_ns`` (int64 nanoseconds, as in the log, not shifted), one 1-D numpy array per
field, the unit in every field name (``pressure_bar``, ``voltage_v``). Stages convert to
float seconds from the start of the log themselves (:meth:`TrialLog.seconds`). Optional
topics that a log lacks (``/sprayer/plant`` on rig logs) are ``None``.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from typing import NamedTuple

import numpy as np

from pipeline.timebase import Timebase, timebase_of
from trials.contract import EndedBy, log_duration_s
from trials.source import CanFrame

__all__ = ["DataQuality", "Gap", "LoggedEvent", "Series", "TrialLog", "frames_from_series"]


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
    #: NaNs per float field (``plant.<name>`` for plant truth), fields without NaNs left
    #: out, and so are those in ``not_logged``.
    nan_counts: Mapping[str, int] = field(default_factory=dict)
    #: Fields NaN throughout that the contract lets a source leave out (no observer, no
    #: motor: ``trials.contract.NOT_ALWAYS_LOGGED``), sorted.
    not_logged: tuple[str, ...] = ()
    declared_rate_hz: float | None = None
    observed_rate_hz: float | None = None
    finished: bool = True
    #: How the recording ended (its ``trial_end`` record); ``None`` without one (an
    #: unfinished file) or with a value this version does not know.
    ended_by: EndedBy | None = None
    #: The error that ended it (``ended_by`` is ``ERROR``), as the record says it.
    end_error: str | None = None
    #: The unfinished file (its recorder did not close it) that ``trial repair`` rewrote
    #: into this one; ``None`` for any other log (a repair of a finished file included).
    repaired_from: str | None = None
    #: How much of the attached plan's ``duration_s`` the log lacks (s); ``None`` without
    #: a plan that states one, or when the log is not shorter.
    missing_plan_s: float | None = None
    #: Human-readable warnings (unfinished file, missing data, rate mismatch), written
    #: from the fields above.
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

    @functools.cached_property
    def timebase(self) -> Timebase:
        """The sample rate and the gap-free segments of the state (:mod:`pipeline.timebase`):
        computed once, the only ones every stage and the viewer use."""
        return timebase_of(
            self.state.time_ns,
            tick=self.state.columns.get("tick"),
            declared_hz=self.quality.declared_rate_hz,
        )

    @property
    def start_ns(self) -> int:
        """The first ``/sprayer/state`` time, the origin of every time in a report."""
        return int(self.state.time_ns[0]) if len(self.state) else 0

    def seconds(self, time_ns: np.ndarray) -> np.ndarray:
        """Float seconds since :attr:`start_ns` (analysis only)."""
        return (np.asarray(time_ns, dtype=np.int64) - self.start_ns) * 1e-9

    @property
    def duration_s(self) -> float:
        """First to last state stamp plus one sample period
        (:func:`trials.contract.log_duration_s`; the declared rate, else the one seen)."""
        if len(self.state) == 0:
            return 0.0
        q = self.quality
        declared = q.declared_rate_hz
        rate_hz = declared if declared and math.isfinite(declared) else q.observed_rate_hz
        t = self.state.time_ns
        return log_duration_s(int(t[0]), int(t[-1]), rate_hz)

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


def frames_from_series(
    frames: Series, *, start_ns: int | None = None, end_ns: int | None = None
) -> Iterator[CanFrame]:
    """The ``/can/frames`` topic (as ``pipeline.loader.load_topic`` gives it) as frames,
    in log order, within [start_ns, end_ns)."""
    cols = frames.columns
    t = frames.time_ns
    for i in range(len(t)):
        time_ns = int(t[i])
        if start_ns is not None and time_ns < start_ns:
            continue
        if end_ns is not None and time_ns >= end_ns:
            break
        yield CanFrame(
            time_ns=time_ns,
            arbitration_id=int(cols["arbitration_id"][i]),
            is_extended_id=bool(cols["is_extended_id"][i]),
            is_error_frame=bool(cols["is_error_frame"][i]),
            is_remote_frame=bool(cols["is_remote_frame"][i]),
            dlc=int(cols["dlc"][i]),
            data=bytes(cols["data"][i]),
            channel=str(cols["channel"][i]),
        )
