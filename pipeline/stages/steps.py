"""Stage 1: segment a log into set-point steps.

A step is a change of ``setpoint_bar`` by more than ``min_change_bar``; changes closer
together than ``merge_s`` (a ramped or stepped-in-stages set point) count as one step
whose onset is the first change. Each :class:`StepWindow` runs from its onset to the next
step's onset, or to the end of the log. The part of the log before the first change is
not a step (it has no level to step from).
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final, Self

import numpy as np

from pipeline.log import Gap, TrialLog
from trials.wording import count

from ._check import Check, Status

__all__ = ["StepParams", "StepWindow", "StepWindows", "find_steps"]


@dataclass(frozen=True)
class StepParams:
    """Parameters of :func:`find_steps`.

    ``min_change_bar``: smallest set-point change that makes a step (default 0.01 bar).
    ``merge_s``: changes closer than this to the previous one belong to the same step
    (default 0.05 s).
    """

    min_change_bar: float = 0.01
    merge_s: float = 0.05

    def __post_init__(self) -> None:
        if not self.min_change_bar > 0 or not self.merge_s >= 0:
            msg = "StepParams: min_change_bar must be > 0 and merge_s >= 0"
            raise ValueError(msg)


@dataclass(frozen=True)
class StepWindow:
    """One set-point step: ``[start_ns, end_ns)`` and ``[start_index, end_index)`` into
    ``/sprayer/state``. ``from_bar``/``to_bar`` are the set points before and after."""

    number: int
    start_ns: int
    end_ns: int
    start_index: int
    end_index: int
    from_bar: float
    to_bar: float
    #: the window runs to the end of the log rather than to a next step
    ends_at_log_end: bool
    #: the set point changed across a gap: the onset is only known to within the gap
    onset_in_gap: bool
    #: gaps (lost samples) that start inside the window
    gaps: tuple[Gap, ...] = ()

    @property
    def size_bar(self) -> float:
        return self.to_bar - self.from_bar

    @property
    def duration_s(self) -> float:
        return (self.end_ns - self.start_ns) * 1e-9

    def time_s(self, origin_ns: int) -> float:
        """The onset in s from ``origin_ns`` (the log start)."""
        return (self.start_ns - origin_ns) * 1e-9

    def to_dict(self, *, origin_ns: int) -> dict[str, Any]:
        """JSON-ready; times in s from ``origin_ns`` (the log start)."""
        return {
            "number": self.number,
            "time_s": self.time_s(origin_ns),
            "end_s": (self.end_ns - origin_ns) * 1e-9,
            "duration_s": self.duration_s,
            "from_bar": self.from_bar,
            "to_bar": self.to_bar,
            "size_bar": self.size_bar,
            "ends_at_log_end": self.ends_at_log_end,
            "onset_in_gap": self.onset_in_gap,
            "gaps": [
                {"time_s": (g.time_ns - origin_ns) * 1e-9, "duration_s": g.duration_ns * 1e-9}
                for g in self.gaps
            ],
        }

    @classmethod
    def from_dict(
        cls, d: Mapping[str, Any], *, origin_ns: int, log_gaps: Sequence[Gap] = ()
    ) -> StepWindow:
        """The window of :meth:`to_dict` (a step row of the report: extra keys are
        ignored). The JSON does not carry the sample indices: they are -1, a rebuilt
        window is for reading, not for the stages. A gap's ``missing_ticks`` is taken from
        ``log_gaps`` (the log's gaps), 0 when none starts there."""
        ticks = {g.time_ns: g.missing_ticks for g in log_gaps}

        def ns(seconds: float) -> int:
            return origin_ns + round(seconds * 1e9)

        gaps = tuple(
            Gap(ns(g["time_s"]), round(g["duration_s"] * 1e9), ticks.get(ns(g["time_s"]), 0))
            for g in d["gaps"]
        )
        return cls(
            number=d["number"],
            start_ns=ns(d["time_s"]),
            end_ns=ns(d["end_s"]),
            start_index=-1,
            end_index=-1,
            from_bar=d["from_bar"],
            to_bar=d["to_bar"],
            ends_at_log_end=d["ends_at_log_end"],
            onset_in_gap=d["onset_in_gap"],
            gaps=gaps,
        )


#: The keys of :meth:`StepWindow.to_dict`, in order (the data frame's columns).
STEP_COLUMNS: Final = (
    "number", "time_s", "end_s", "duration_s", "from_bar", "to_bar", "size_bar",
    "ends_at_log_end", "onset_in_gap", "gaps",
)  # fmt: skip


class StepWindows(tuple[StepWindow, ...]):
    """The steps of a log, in time order (a tuple, with a few conveniences)."""

    origin_ns: int = 0

    def __new__(cls, items: Iterable[StepWindow], *, origin_ns: int = 0) -> StepWindows:
        obj = super().__new__(cls, tuple(items))
        obj.origin_ns = origin_ns
        return obj

    def to_dicts(self) -> list[dict[str, Any]]:
        return [w.to_dict(origin_ns=self.origin_ns) for w in self]

    def to_dict(self) -> dict[str, Any]:
        """``origin_ns`` and one dict a step (the report merges these rows with the
        settling's into its ``steps`` list)."""
        return {"origin_ns": self.origin_ns, "steps": self.to_dicts()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any], *, log_gaps: Sequence[Gap] = ()) -> Self:
        """The steps of :meth:`to_dict` (see :meth:`StepWindow.from_dict`)."""
        origin = int(d["origin_ns"])
        rows = d["steps"]
        return cls(
            (StepWindow.from_dict(r, origin_ns=origin, log_gaps=log_gaps) for r in rows),
            origin_ns=origin,
        )

    def to_dataframe(self) -> Any:
        """One row a step; the columns are there even when there is no step."""
        import pandas as pd

        return pd.DataFrame(self.to_dicts(), columns=list(STEP_COLUMNS))

    def checks(self) -> list[Check]:
        if not self:
            return [Check("steps", Status.SKIP, "no set-point change in the log")]
        bad = [w.number for w in self if w.onset_in_gap]
        if bad:
            which = f"{'step' if len(bad) == 1 else 'steps'} {', '.join(map(str, bad))}"
            return [Check("steps", Status.WARN, f"set point changed inside a gap: {which}")]
        return [Check("steps", Status.PASS, count(len(self), "set-point step"))]


def find_steps(log: TrialLog, *, params: StepParams = StepParams()) -> StepWindows:
    """The set-point steps of ``log`` (see the module docstring).

    Non-finite set points are skipped (the last finite value holds). Returns an empty
    collection when the set point never changes.
    """
    state = log.state
    n = len(state)
    if n < 2 or "setpoint_bar" not in state:
        return StepWindows((), origin_ns=log.start_ns)
    sp = np.asarray(state["setpoint_bar"], dtype=np.float64)
    time_ns = np.asarray(state.time_ns, dtype=np.int64)
    finite = np.flatnonzero(np.isfinite(sp))
    if finite.size < 2:
        return StepWindows((), origin_ns=log.start_ns)
    values = sp[finite]
    # candidates: where the finite set point moves at all; the loop below runs over these
    # only (a handful per step, more for a ramp)
    moved = finite[1:][np.diff(values) != 0]
    merge_ns = int(params.merge_s * 1e9)
    onsets: list[tuple[int, int, float, float]] = []  # start idx, last idx, from, to
    level = float(values[0])
    for k in moved:
        v = float(sp[k])
        if abs(v - level) <= params.min_change_bar:
            continue  # noise on the set point, or a drift still below the threshold
        if onsets and time_ns[k] - time_ns[onsets[-1][1]] <= merge_ns:
            start, _, frm, _ = onsets[-1]
            onsets[-1] = (start, int(k), frm, v)
        else:
            pos = int(np.searchsorted(finite, k))
            onsets.append((int(k), int(k), float(values[pos - 1]), v))
        level = v
    onsets = [o for o in onsets if abs(o[3] - o[2]) > params.min_change_bar]
    windows: list[StepWindow] = []
    gaps = log.quality.gaps
    median_ns = float(np.median(np.diff(time_ns[: min(n, 10_001)])))
    for i, (k, _, frm, to) in enumerate(onsets):
        last = i == len(onsets) - 1
        end_index = n if last else onsets[i + 1][0]
        start_ns = int(time_ns[k])
        end_ns = int(time_ns[-1]) if last else int(time_ns[end_index])
        prev_ns = int(time_ns[k - 1]) if k > 0 else start_ns
        in_gap = any(g.time_ns == prev_ns for g in gaps) or bool(
            k > 0 and time_ns[k] - time_ns[k - 1] > 1.5 * median_ns
        )
        inside = tuple(g for g in gaps if start_ns <= g.time_ns < end_ns)
        windows.append(
            StepWindow(
                number=i + 1,
                start_ns=start_ns,
                end_ns=end_ns,
                start_index=k,
                end_index=end_index,
                from_bar=frm,
                to_bar=to,
                ends_at_log_end=last,
                onset_in_gap=in_gap,
                gaps=inside,
            )
        )
    return StepWindows(windows, origin_ns=log.start_ns)
