"""A report turned into the store's rows: the ONE module that reads a report.

Everything else in the campaign package sees rows only (dicts keyed by the columns of
:mod:`trials.campaign._schema`). The rows are read from the typed
:class:`~pipeline.report.Report` fields; a value a row needs that the report does not
hold as such (a median over the steps) is computed here and nowhere else.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any, Final, NamedTuple

from pipeline._json import jsonable
from pipeline.stages._check import Status
from trials.campaign._schema import (
    CHECK_COLUMNS,
    KEY_COLUMNS,
    METADATA_COLUMNS,
    RUN_COLUMNS,
    STEP_COLUMNS,
)

if TYPE_CHECKING:  # the report (and scipy under it) is imported by the worker that analyses
    from pipeline.report import Report
    from pipeline.report import StepRow as ReportStep

__all__ = ["CheckRow", "FileKey", "LogRows", "RunRow", "StepRow", "error_rows", "rows_of"]

RunRow = dict[str, Any]
StepRow = dict[str, Any]
CheckRow = dict[str, Any]


class FileKey(NamedTuple):
    """A log as the batch found it."""

    path: str
    content_hash: str
    size_bytes: int
    mtime_ns: int


class LogRows(NamedTuple):
    """What one log adds to the store."""

    run: RunRow
    steps: list[StepRow]
    checks: list[CheckRow]


def _blank(columns: Sequence[tuple[str, Any]]) -> dict[str, Any]:
    return {name: None for name, _kind in columns}


def _number(value: Any) -> float | None:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return None
    return f if f == f else None  # "nan" metadata (a gain a controller lacks) is null


def _median(values: Sequence[float | None]) -> float | None:
    found = [v for v in values if v is not None]
    return statistics.median(found) if found else None


def _largest(values: Sequence[float | None]) -> float | None:
    found = [v for v in values if v is not None]
    return max(found) if found else None


def _key(key: FileKey) -> dict[str, Any]:
    return {"path": key.path, "content_hash": key.content_hash}


def _base_run(key: FileKey, provenance: Mapping[str, Any]) -> RunRow:
    run = _blank(RUN_COLUMNS)
    run.update(_key(key), size_bytes=key.size_bytes, mtime_ns=key.mtime_ns)
    run.update({k: v for k, v in provenance.items() if k in run})
    return run


def error_rows(key: FileKey, message: str, *, provenance: Mapping[str, Any]) -> LogRows:
    """The rows of a log that could not be analysed: one run row, ``status = error``."""
    run = _base_run(key, provenance)
    run.update(status="error", error=message)
    return LogRows(run, [], [])


def rows_of(report: Report, key: FileKey, *, provenance: Mapping[str, Any]) -> LogRows:
    """The run row, step rows and check rows of ``report``.

    A run's ``settling_time_s`` and ``rise_time_s`` are the median over its steps,
    ``settling_time_max_s`` the slowest, ``overshoot_pct`` the largest; every step is in
    ``steps`` with all its metrics.
    """
    log, meta = report.log, report.metadata
    run = _base_run(key, provenance)
    run.update(status="ok", metadata_json=json.dumps(dict(meta), sort_keys=True))
    for name, kind in METADATA_COLUMNS:
        value = meta.get(name)
        run[name] = _number(value) if str(kind) == "double" else value
    run.update(
        duration_s=log.duration_s,
        ticks=log.ticks,
        gap_count=len(log.gaps),
        lost_ticks=log.lost_ticks,
        finished=log.finished,
        ended=log.ended,
        warning_count=len(log.warnings),
    )
    steps = [_step_row(key, s) for s in report.step_rows()]
    found = report.steps is not None or report.settling is not None
    run.update(
        # a stage that did not run (a sweep's choice, or it failed) counts nothing: null
        step_count=len(steps) if found else None,
        settled_count=(
            sum(1 for s in steps if s["settled"]) if report.settling is not None else None
        ),
        # settled, but about a final value beside the set point (settling's on_setpoint)
        off_setpoint_count=(
            sum(1 for s in steps if s["settled"] and s["on_setpoint"] is False)
            if report.settling is not None
            else None
        ),
        settling_time_s=_median([s["settling_time_s"] for s in steps]),
        settling_time_max_s=_largest([s["settling_time_s"] for s in steps]),
        rise_time_s=_median([s["rise_time_s"] for s in steps]),
        overshoot_pct=_largest([s["overshoot_pct"] for s in steps]),
    )
    delay, pump, chat = report.delay, report.pump, report.chattering
    cycle, design = report.limit_cycle, report.design
    run.update(
        jsonable(
            {
                "loop_delay_s": None if delay is None else delay.loop_delay_s,
                "opening_delay_s": None if delay is None else delay.opening_s,
                "closing_delay_s": None if delay is None else delay.closing_s,
                "pump_fundamental_hz": None if pump is None else pump.fundamental_hz,
                "ripple_pp_bar": None if pump is None else pump.ripple_pp_bar,
                "ripple_thd": None if pump is None else pump.thd,
                "switching_hz": None if chat is None else chat.switching_hz,
                "chattering_visible": None if chat is None else chat.visible_in_pressure,
                "limit_cycle": None if cycle is None else cycle.detected,
                "limit_cycle_hz": None if cycle is None else cycle.frequency_hz,
                "limit_cycle_pp_bar": None if cycle is None else cycle.amplitude_pp_bar,
                "passes_theorem2": (
                    design.passes_theorem2 if design is not None and design.applies else None
                ),
            }
        )
    )
    checks = []
    found_checks = report.checks()  # computed once: each call re-derives every stage's
    for number, check in enumerate(found_checks, start=1):
        row = _blank(CHECK_COLUMNS)
        row.update(
            _key(key),
            number=number,
            name=check.name,
            status=check.status.value,
            detail=check.detail,
        )
        checks.append(row)
    counts = dict.fromkeys(Status, 0)
    for check in found_checks:
        counts[check.status] += 1
    run.update(
        checks_passed=counts[Status.PASS],
        checks_warned=counts[Status.WARN],
        checks_failed=counts[Status.FAIL],
        checks_skipped=counts[Status.SKIP],
    )
    return LogRows(run, steps, checks)


#: The step columns that are settling metrics: all but the key and the step itself.
_SETTLING_COLUMNS: Final = tuple(
    name
    for name, _kind in STEP_COLUMNS[len(KEY_COLUMNS) :]
    if name not in ("number", "time_s", "from_bar", "to_bar", "size_bar")
)


def _step_row(key: FileKey, step: ReportStep) -> StepRow:
    row = _blank(STEP_COLUMNS)
    row.update(_key(key), number=step.number, time_s=step.time_s)
    row.update(from_bar=step.from_bar, to_bar=step.to_bar)
    row["size_bar"] = None if step.window is None else step.window.size_bar
    m = step.settling
    row.update({name: None if m is None else getattr(m, name) for name in _SETTLING_COLUMNS})
    clean: StepRow = jsonable(row)
    return clean
