"""A report turned into the store's rows: the ONE module that reads a report.

Everything else in the campaign package sees rows only (dicts keyed by the columns of
:mod:`trials.campaign._schema`). Reading ``report.to_dict()`` here and nowhere else
means a change to the report (the typed ``Report`` redesign) changes this file only.
"""

from __future__ import annotations

import json
import statistics
from collections.abc import Mapping, Sequence
from typing import Any, NamedTuple

from pipeline.quality import ending_warning
from trials.campaign._schema import CHECK_COLUMNS, METADATA_COLUMNS, RUN_COLUMNS, STEP_COLUMNS
from trials.contract import EndedBy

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


def _ended(log: Mapping[str, Any]) -> str:
    if not log.get("finished", True):
        return "unfinished"
    # the ending fields of the report's log section, the words of its "Log complete" check
    how = log.get("ended_by")
    ended_by = EndedBy(how) if how in set(EndedBy) else None
    cut = ending_warning(
        ended_by=ended_by,
        end_error=log.get("end_error"),
        repaired_from=log.get("repaired_from"),
        duration_s=float(log.get("duration_s") or 0.0),
        missing_plan_s=log.get("missing_plan_s"),
    )
    if cut is None:
        return "complete"
    if log.get("repaired_from") is not None:
        return "repaired"
    return "error" if ended_by is EndedBy.ERROR else "stopped"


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


def rows_of(report: Any, key: FileKey, *, provenance: Mapping[str, Any]) -> LogRows:
    """The run row, step rows and check rows of ``report`` (a ``pipeline.report.Report``).

    A run's ``settling_time_s`` and ``rise_time_s`` are the median over its steps,
    ``settling_time_max_s`` the slowest, ``overshoot_pct`` the largest; every step is in
    ``steps`` with all its metrics.
    """
    doc = report.to_dict()
    log, meta = doc["log"], doc["metadata"]
    run = _base_run(key, provenance)
    run.update(status="ok", metadata_json=json.dumps(meta, sort_keys=True))
    for name, kind in METADATA_COLUMNS:
        value = meta.get(name)
        run[name] = _number(value) if str(kind) == "double" else value
    run.update(
        duration_s=log["duration_s"],
        ticks=log["ticks"],
        gap_count=len(log["gaps"]),
        lost_ticks=log["lost_ticks"],
        finished=log["finished"],
        ended=_ended(log),
        warning_count=len(log["warnings"]),
    )
    steps = [_step_row(key, s) for s in doc["steps"]]
    run.update(
        step_count=len(steps),
        settled_count=sum(1 for s in steps if s["settled"]),
        settling_time_s=_median([s["settling_time_s"] for s in steps]),
        settling_time_max_s=_largest([s["settling_time_s"] for s in steps]),
        rise_time_s=_median([s["rise_time_s"] for s in steps]),
        overshoot_pct=_largest([s["overshoot_pct"] for s in steps]),
    )
    delay = doc.get("delay") or {}
    pump = doc.get("pump") or {}
    chat = doc.get("chattering") or {}
    cycle = doc.get("limit_cycle") or {}
    design = doc.get("design") or {}
    run.update(
        loop_delay_s=delay.get("loop_delay_s"),
        opening_delay_s=delay.get("opening_s"),
        closing_delay_s=delay.get("closing_s"),
        pump_fundamental_hz=pump.get("fundamental_hz"),
        ripple_pp_bar=pump.get("ripple_pp_bar"),
        ripple_thd=pump.get("thd"),
        switching_hz=chat.get("switching_hz"),
        chattering_visible=chat.get("visible_in_pressure"),
        limit_cycle=cycle.get("detected"),
        limit_cycle_hz=cycle.get("frequency_hz"),
        limit_cycle_pp_bar=cycle.get("amplitude_pp_bar"),
        passes_theorem2=design.get("passes_theorem2") if design.get("applies") else None,
    )
    checks = []
    counts = {"pass": 0, "warn": 0, "fail": 0, "skip": 0}
    for number, check in enumerate(doc["checks"], start=1):
        row = _blank(CHECK_COLUMNS)
        row.update(_key(key), number=number, **{k: check[k] for k in ("name", "status", "detail")})
        checks.append(row)
        counts[check["status"]] = counts.get(check["status"], 0) + 1
    run.update(
        checks_passed=counts["pass"],
        checks_warned=counts["warn"],
        checks_failed=counts["fail"],
        checks_skipped=counts["skip"],
    )
    return LogRows(run, steps, checks)


def _step_row(key: FileKey, step: Mapping[str, Any]) -> StepRow:
    row = _blank(STEP_COLUMNS)
    row.update({k: step.get(k) for k in row if k not in ("path", "content_hash")})
    row.update(_key(key))
    row["settled"] = bool(step["settled"]) if step.get("settled") is not None else None
    return row
