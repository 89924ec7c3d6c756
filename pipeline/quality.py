"""Data quality of a loaded log: what is missing or odd, reported, never fatal.

* gaps: ``tick`` counts controller samples, so a step of k > 1 between two messages is
  k − 1 lost samples (a time jump alone is not a gap: the clock may be jittery);
* duplicate times (the same ``time_ns`` twice) and backward times (``time_ns``
  decreasing), counted; the data stay in recording order;
* NaNs per field (state fields by name, plant fields as ``plant.<name>``);
* the sample rate seen — samples per second over the runs without lost ticks — against
  the ``sample_rate_hz`` the metadata declares (a warning past 1 %; past 10 % the log's
  time base is wrong, every time off by that factor, and the report fails the check);
* an unfinished file: how much of it could not be read, and, when the attached plan
  states ``duration_s``, how much of the planned trial the log lacks;
* a finished file whose ``trial_end`` says an error ended it, or a signal stopped a
  planned trial short (and how much of the plan is missing).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Final

import numpy as np

from pipeline.log import DataQuality, Gap, Series
from trials.contract import TOPIC_STATE

__all__ = [
    "ENDED_ON_ERROR",
    "RATE_MISMATCH",
    "RATE_TOLERANCE",
    "REPAIRED",
    "STOPPED_SHORT",
    "assess",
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


def _nan_counts(state: Series, plant: Series | None) -> dict[str, int]:
    counts: dict[str, int] = {}
    for prefix, series in (("", state), ("plant.", plant)):
        if series is None:
            continue
        for name, col in series.columns.items():
            if col.dtype.kind == "f":
                n = int(np.count_nonzero(np.isnan(col)))
                if n:
                    counts[prefix + name] = n
    return counts


#: How a warning of :func:`_ending` starts (the report's "Log complete" check finds it).
ENDED_ON_ERROR: Final = "the recording ended on an error"
STOPPED_SHORT: Final = "the recording was stopped by"
REPAIRED: Final = "repaired from an unfinished file"


def _plan_missing(duration_s: float, plan_duration_s: float | None) -> list[str]:
    """How much of the attached plan a log that stops early lacks (none: no warning)."""
    if plan_duration_s is None or plan_duration_s <= duration_s:
        return []
    missing = plan_duration_s - duration_s
    return [
        f"the plan runs {plan_duration_s:g} s; the log stops at {duration_s:.3f} s: "
        f"{missing:.3f} s ({100 * missing / plan_duration_s:.1f} %) missing"
    ]


def _ending(
    end: Mapping[str, str], finished: bool, duration_s: float, plan_duration_s: float | None
) -> list[str]:
    """What a finished file's ``trial_end`` says that a reader must not miss: an error
    ended it, or a signal stopped a planned trial short (a bus recording stopped with
    Ctrl-C, which has no plan, is the normal way to end one and is not flagged)."""
    if not finished:
        return []  # the unfinished-file warning says it
    how = end.get("ended_by")
    if how == "repaired" and end.get("source_finished") == "false":
        out = [f"{REPAIRED} ({end.get('repaired_from', 'unknown')}: its recorder did not close it)"]
        return out + _plan_missing(duration_s, plan_duration_s)
    if how == "error":
        return [f"{ENDED_ON_ERROR}: {end.get('error', 'unknown')}"]
    if how in ("SIGINT", "SIGTERM") and plan_duration_s is not None:
        missing = plan_duration_s - duration_s
        if missing > 0.01 * plan_duration_s:
            return [
                f"{STOPPED_SHORT} {how} at {duration_s:.3f} s; the plan runs "
                f"{plan_duration_s:g} s: {missing:.3f} s ({100 * missing / plan_duration_s:.1f} "
                "%) not recorded"
            ]
    return []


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
    ``end`` the ``trial_end`` record (how the recording ended)."""
    t = np.asarray(state.time_ns, dtype=np.int64)
    tick = np.asarray(state["tick"], dtype=np.int64)
    warnings = list(extra_warnings)
    dt = np.diff(t)
    dtick = np.diff(tick)
    gaps = _gaps(t, dt, dtick)
    duplicates = int(np.count_nonzero(dt == 0))
    backward = int(np.count_nonzero(dt < 0))
    backward_ticks = int(np.count_nonzero(dtick <= 0))
    nans = _nan_counts(state, plant)
    declared: float | None = None
    try:
        declared = float((metadata or {})["sample_rate_hz"])
    except (KeyError, ValueError):
        declared = None
    observed = _observed_rate_hz(dt, dtick)
    duration_s = float(t[-1] - t[0]) * 1e-9 if len(t) > 1 else 0.0

    if not finished:
        lost = (
            f"; {unreadable_bytes} bytes at the end could not be read" if unreadable_bytes else ""
        )
        warnings.append(
            f"unfinished file (no summary: the recorder did not close it): read {len(t)} "
            f"ticks, {duration_s:.3f} s, up to its last complete chunk{lost}"
        )
        warnings.extend(_plan_missing(duration_s, plan_duration_s))
    warnings.extend(_ending(end or {}, finished, duration_s, plan_duration_s))
    if gaps:
        lost_ticks = sum(g.missing_ticks for g in gaps)
        warnings.append(f"{len(gaps)} gaps in {TOPIC_STATE}: {lost_ticks} ticks lost")
    if duplicates:
        warnings.append(f"{duplicates} duplicate times in {TOPIC_STATE}")
    if backward:
        warnings.append(f"{backward} backward times in {TOPIC_STATE} (kept in recording order)")
    if backward_ticks:
        warnings.append(f"{backward_ticks} repeated or backward ticks in {TOPIC_STATE}")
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
        declared_rate_hz=declared,
        observed_rate_hz=observed,
        finished=finished,
        warnings=tuple(warnings),
    )
