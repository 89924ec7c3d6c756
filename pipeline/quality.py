"""Data quality of a loaded log: what is missing or odd, reported, never fatal.

* gaps: ``tick`` counts controller samples, so a step of k > 1 between two messages is
  k − 1 lost samples (a time jump alone is not a gap: the clock may be jittery);
* duplicate times (the same ``time_ns`` twice) and backward times (``time_ns``
  decreasing), counted; the data stay in recording order;
* NaNs per field (state fields by name, plant fields as ``plant.<name>``); a field the
  contract allows a source to leave out (``NOT_ALWAYS_LOGGED``: no observer, no motor) and
  that is NaN throughout is listed as not logged instead, and is no warning;
* the duration, :func:`trials.contract.log_duration_s` (first to last stamp plus one
  sample period, what ``trial record`` printed for the same log);
* the sample rate seen — samples per second over the runs without lost ticks — against
  the ``sample_rate_hz`` the metadata declares (a warning past 1 %; past 10 % the log's
  time base is wrong, every time off by that factor, and the report fails the check);
* an unfinished file: how much of it could not be read, and, when the attached plan
  states ``duration_s``, how much of the planned trial the log lacks;
* a finished file whose ``trial_end`` says an error ended it, or a signal stopped a
  planned trial short (and how much of the plan is missing).

How the recording ended is carried as typed fields (``ended_by``, ``end_error``,
``repaired_from``, ``missing_plan_s``, read from :class:`trials.contract.TrialEnd`);
the warnings about it are written from them by :func:`ending_warning`, which the
report's ``Log complete`` check calls on the same fields: nothing reads the words back.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final

import numpy as np

from pipeline.log import DataQuality, Gap, Series
from trials.contract import (
    NOT_ALWAYS_LOGGED,
    TOPIC_PLANT,
    TOPIC_STATE,
    EndedBy,
    TrialEnd,
    log_duration_s,
)
from trials.wording import count

__all__ = [
    "ENDED_ON_ERROR",
    "RATE_MISMATCH",
    "RATE_TOLERANCE",
    "REPAIRED",
    "STOPPED_SHORT",
    "assess",
    "ending_warning",
]

#: Relative difference of the seen sample rate from the declared one that is warned about.
RATE_TOLERANCE = 0.01
#: A difference this large is no jitter nor drift: the times do not follow the declared
#: rate (e.g. a bus stream played at ×2 stamped by arrival) and every time derived from
#: them is off by that factor: the report fails its ``Sample rate`` check.
RATE_MISMATCH = 0.1


def _gaps(time_ns: np.ndarray, dt: np.ndarray, dtick: np.ndarray) -> tuple[Gap, ...]:
    where = np.flatnonzero(dtick > 1)
    return tuple(Gap(int(time_ns[i]), int(dt[i]), int(dtick[i] - 1)) for i in where.tolist())


def _observed_rate_hz(dt: np.ndarray, dtick: np.ndarray) -> float | None:
    if len(dt) < 1:
        return None
    steady = (dtick == 1) & (dt > 0)
    total_ns = float(dt[steady].sum())
    if total_ns <= 0:
        return None
    return float(np.count_nonzero(steady)) / (total_ns * 1e-9)


def _nan_counts(state: Series, plant: Series | None) -> tuple[dict[str, int], tuple[str, ...]]:
    """NaNs per float field, and the fields the source did not log (NaN throughout and
    allowed to be by the contract), which are left out of the counts."""
    counts: dict[str, int] = {}
    not_logged: list[str] = []
    for prefix, topic, series in (("", TOPIC_STATE, state), ("plant.", TOPIC_PLANT, plant)):
        if series is None:
            continue
        for name, col in series.columns.items():
            if col.dtype.kind == "f":
                n = int(np.count_nonzero(np.isnan(col)))
                if n and n == len(col) and name in NOT_ALWAYS_LOGGED.get(topic, ()):
                    not_logged.append(prefix + name)
                elif n:
                    counts[prefix + name] = n
    return counts, tuple(sorted(not_logged))


#: How the warnings of :func:`ending_warning` start.
ENDED_ON_ERROR: Final = "the recording ended on an error"
STOPPED_SHORT: Final = "the recording was stopped by"
REPAIRED: Final = "repaired from an unfinished file"
REPAIRED_DAMAGED: Final = "repaired from a damaged file"
#: A signal that stops a planned trial with more than this fraction of it unrecorded
#: stopped it short; less is the last flush's worth, not a shortened trial.
STOPPED_SHORT_FRACTION: Final = 0.01
_SIGNALS: Final = (EndedBy.SIGINT, EndedBy.SIGTERM)


def _missing_plan_s(duration_s: float, plan_duration_s: float | None) -> float | None:
    if plan_duration_s is None or plan_duration_s <= duration_s:
        return None
    return plan_duration_s - duration_s


def _plan_missing(duration_s: float, missing_plan_s: float | None) -> list[str]:
    """How much of the attached plan a log that stops early lacks (none: no warning)."""
    if missing_plan_s is None:
        return []
    plan_s = duration_s + missing_plan_s
    return [
        f"the plan runs {plan_s:g} s; the log stops at {duration_s:.3f} s: "
        f"{missing_plan_s:.3f} s ({100 * missing_plan_s / plan_s:.1f} %) missing"
    ]


def ending_warning(
    *,
    ended_by: EndedBy | None,
    end_error: str | None,
    repaired_from: str | None,
    duration_s: float,
    missing_plan_s: float | None,
) -> str | None:
    """The warning that a finished log is cut short, from the fields of
    :class:`~pipeline.log.DataQuality` of that name (the report's ``Log complete`` check
    shows it): a repair of an unfinished file, an error that ended it, or a signal that
    stopped a planned trial short (a bus recording stopped with Ctrl-C, which has no
    plan, is the normal way to end one and is not flagged). ``None``: not cut short."""
    if repaired_from is not None:
        return f"{REPAIRED} ({repaired_from}: its recorder did not close it)"
    if ended_by is EndedBy.ERROR:
        return f"{ENDED_ON_ERROR}: {end_error or 'unknown'}"
    if ended_by in _SIGNALS and missing_plan_s is not None:
        plan_s = duration_s + missing_plan_s
        if missing_plan_s > STOPPED_SHORT_FRACTION * plan_s:
            return (
                f"{STOPPED_SHORT} {ended_by} at {duration_s:.3f} s; the plan runs "
                f"{plan_s:g} s: {missing_plan_s:.3f} s ({100 * missing_plan_s / plan_s:.1f} "
                "%) not recorded"
            )
    return None


def _repaired_from(end: TrialEnd) -> str | None:
    """The source of a repair whose source was an unfinished file, else ``None``."""
    if end.ended_by is EndedBy.REPAIRED and end.source_finished is False:
        return end.repaired_from or "unknown"
    return None


def assess(
    state: Series,
    *,
    plant: Series | None = None,
    metadata: Mapping[str, str] | None = None,
    finished: bool = True,
    unreadable_bytes: int = 0,
    plan_duration_s: float | None = None,
    extra_warnings: tuple[str, ...] = (),
    end: Mapping[str, str] | None = None,
) -> DataQuality:
    """Assess ``state`` (and ``plant``); ``metadata`` gives the declared sample rate,
    ``end`` the ``trial_end`` record (how the recording ended: the fields ``ended_by``,
    ``end_error``, ``repaired_from``), ``plan_duration_s`` the attached plan's (the field
    ``missing_plan_s``)."""
    t = np.asarray(state.time_ns, dtype=np.int64)
    tick = np.asarray(state["tick"], dtype=np.int64)
    warnings = list(extra_warnings)
    dt = np.diff(t)
    dtick = np.diff(tick)
    gaps = _gaps(t, dt, dtick)
    duplicates = int(np.count_nonzero(dt == 0))
    backward = int(np.count_nonzero(dt < 0))
    backward_ticks = int(np.count_nonzero(dtick <= 0))
    nans, not_logged = _nan_counts(state, plant)
    declared: float | None = None
    try:
        declared = float((metadata or {})["sample_rate_hz"])
    except (KeyError, ValueError):
        declared = None
    observed = _observed_rate_hz(dt, dtick)
    rate_hz = declared if declared and np.isfinite(declared) else observed
    duration_s = log_duration_s(int(t[0]), int(t[-1]), rate_hz) if len(t) else 0.0
    ending = TrialEnd.from_metadata(end or {})
    missing_plan_s = _missing_plan_s(duration_s, plan_duration_s)
    repaired_from = _repaired_from(ending)

    if not finished:
        lost = (
            f"; {count(unreadable_bytes, 'byte')} at the end could not be read"
            if unreadable_bytes
            else ""
        )
        warnings.append(
            "unfinished file (no summary: the recorder did not close it): read "
            f"{count(len(t), 'tick')}, {duration_s:.3f} s, up to its last complete chunk{lost}"
        )
        warnings.extend(_plan_missing(duration_s, missing_plan_s))
    if finished:  # else the unfinished-file warning says it
        if ending.source_damage:  # not in the repaired file: only this says it
            src = ending.repaired_from or "unknown"
            warnings.append(f"{REPAIRED_DAMAGED} ({src}): {ending.source_damage}")
        cut = ending_warning(
            ended_by=ending.ended_by,
            end_error=ending.error,
            repaired_from=repaired_from,
            duration_s=duration_s,
            missing_plan_s=missing_plan_s,
        )
        warnings.extend([cut] if cut else [])
        if repaired_from is not None:
            warnings.extend(_plan_missing(duration_s, missing_plan_s))
    if gaps:
        lost_ticks = sum(g.missing_ticks for g in gaps)
        warnings.append(
            f"{count(len(gaps), 'gap')} in {TOPIC_STATE}: {count(lost_ticks, 'tick')} lost"
        )
    if duplicates:
        warnings.append(f"{count(duplicates, 'duplicate time')} in {TOPIC_STATE}")
    if backward:
        warnings.append(
            f"{count(backward, 'backward time')} in {TOPIC_STATE} (kept in recording order)"
        )
    if backward_ticks:
        warnings.append(f"{count(backward_ticks, 'repeated or backward tick')} in {TOPIC_STATE}")
    if nans:
        listed = ", ".join(f"{k} {v}" for k, v in sorted(nans.items()))
        warnings.append(f"NaN values: {listed}")
    if declared and observed and abs(observed / declared - 1.0) > RATE_TOLERANCE:
        off = abs(observed / declared - 1.0) > RATE_MISMATCH
        why = f": the times are off by ×{declared / observed:.3g}" if off else ""
        warnings.append(
            f"sample rate seen {observed:.2f} Hz differs from the declared {declared:g} Hz{why}"
        )
    return DataQuality(
        gaps=gaps,
        duplicate_times=duplicates,
        backward_times=backward,
        nan_counts=nans,
        not_logged=not_logged,
        declared_rate_hz=declared,
        observed_rate_hz=observed,
        finished=finished,
        ended_by=ending.ended_by,
        end_error=ending.error,
        repaired_from=repaired_from,
        missing_plan_s=missing_plan_s,
        warnings=tuple(warnings),
    )
