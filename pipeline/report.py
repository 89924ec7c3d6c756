"""The analysis report: every stage's result, the checks, JSON, a DataFrame, a table.

:meth:`Report.to_dict` is the JSON document of ``trial analyse --json`` (schema in
``docs/analysis.md``, section "The report and its JSON schema"). Times are seconds from
the first ``/sprayer/state`` message. A metric that cannot be trusted is ``null`` with a
``reason``; non-finite numbers never reach the JSON (they become ``null``).
"""

from __future__ import annotations

import dataclasses
import enum
import json
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np

from pipeline.log import TrialLog
from pipeline.quality import RATE_MISMATCH, RATE_TOLERANCE, ending_warning
from pipeline.stages._check import Check, Status
from trials.contract import PLANT_METADATA_KEYS, EndedBy
from trials.wording import count

__all__ = ["REPORT_SCHEMA", "SECTIONS", "Report", "jsonable", "log_summary", "plant_summary"]

#: Bumped when a key changes meaning or disappears (adding keys does not bump it).
REPORT_SCHEMA: Final = "trial-report/1"
#: Result sections in report order (the stage that fills each is in pipeline.analyse).
SECTIONS: Final = ("steps", "delay", "pump", "sections", "chattering", "limit_cycle", "design")


def jsonable(value: Any) -> Any:
    """``value`` with numpy scalars, tuples, enums and non-finite floats made JSON-safe."""
    if isinstance(value, Mapping):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return [jsonable(v) for v in value.tolist()]
    if isinstance(value, enum.Enum):
        return jsonable(value.value)
    if isinstance(value, bool | np.bool_):
        return bool(value)
    if isinstance(value, int | np.integer):
        return int(value)
    if isinstance(value, float | np.floating):
        f = float(value)
        return f if math.isfinite(f) else None
    if dataclasses.is_dataclass(value) and not isinstance(value, type):
        return jsonable(dataclasses.asdict(value))
    return value


def log_summary(log: TrialLog, *, file_size_bytes: int | None = None) -> dict[str, Any]:
    """The ``log`` section: duration, ticks, gaps and the data quality of ``log``."""
    q = log.quality
    origin = log.start_ns
    return {
        "path": log.path,
        "file_size_bytes": file_size_bytes,
        "duration_s": log.duration_s,
        "ticks": len(log.state),
        "start_time_ns": origin,
        "finished": q.finished,
        "has_plant_truth": log.plant is not None and len(log.plant) > 0,
        "gaps": [
            {
                "time_s": (g.time_ns - origin) * 1e-9,
                "duration_s": g.duration_ns * 1e-9,
                "missing_ticks": g.missing_ticks,
            }
            for g in q.gaps
        ],
        "lost_ticks": sum(g.missing_ticks for g in q.gaps),
        "duplicate_times": q.duplicate_times,
        "backward_times": q.backward_times,
        "nan_counts": dict(q.nan_counts),
        "columns_not_logged": list(q.not_logged),
        "declared_rate_hz": q.declared_rate_hz,
        "observed_rate_hz": q.observed_rate_hz,
        "ended_by": q.ended_by,
        "end_error": q.end_error,
        "repaired_from": q.repaired_from,
        "missing_plan_s": q.missing_plan_s,
        "warnings": list(q.warnings),
        "plant": plant_summary(log),
    }


def plant_summary(log: TrialLog) -> dict[str, Any]:
    """Which plant made ``log``: its model and delay model and their parameters as the
    metadata gives them (:data:`~trials.contract.PLANT_METADATA_KEYS`, numbers as
    numbers), and the ``[plant]`` table of the plan attached to the log, which names every
    simulator parameter the plan set (the others were the simulator's defaults of the
    software version in the metadata). A log from the rig has neither: ``None`` / ``{}``.
    """
    meta = log.metadata
    parameters = {k: _number(meta[k]) for k in PLANT_METADATA_KEYS[1:] if k in meta}
    return {
        "source": meta.get("source"),
        "model": meta.get("plant"),
        "delay_model": meta.get("delay_model"),
        "parameters": parameters,
        "plan_plant": _plan_plant(log.plan_text),
    }


def _number(text: str) -> float | str:
    try:
        return float(text)
    except ValueError:
        return text


def _plan_plant(plan_text: str | None) -> dict[str, Any]:
    """The plan's ``[plant]`` keys but ``model`` (a damaged plan: none; ``trial info``
    reports it)."""
    if plan_text is None:
        return {}
    try:
        table = tomllib.loads(plan_text).get("plant", {})
    except tomllib.TOMLDecodeError:
        return {}
    if not isinstance(table, dict):
        return {}
    return {str(k): jsonable(v) for k, v in table.items() if k != "model"}


def _get(log: Any, name: str) -> Any:
    """A field of the ``log`` section, a mapping (JSON) or an object with attributes."""
    return log.get(name) if isinstance(log, Mapping) else getattr(log, name, None)


def _cut_short(log: Any) -> str | None:
    """Why a finished log is cut short, from the ending fields (``None``: it is not)."""
    how = _get(log, "ended_by")
    return ending_warning(
        ended_by=EndedBy(how) if how in set(EndedBy) else None,
        end_error=_get(log, "end_error"),
        repaired_from=_get(log, "repaired_from"),
        duration_s=float(_get(log, "duration_s") or 0.0),
        missing_plan_s=_get(log, "missing_plan_s"),
    )


def _quality_checks(log: Mapping[str, Any]) -> list[Check]:
    out = []
    cut = _cut_short(log)
    if log["finished"] and cut:
        out.append(Check("Log complete", Status.WARN, cut))
    elif log["finished"]:
        out.append(Check("Log complete", Status.PASS, "finished file"))
    else:
        out.append(Check("Log complete", Status.WARN, "unfinished file: see warnings"))
    if log["gaps"]:
        detail = f"{count(len(log['gaps']), 'gap')}, {count(log['lost_ticks'], 'tick')} lost"
        out.append(Check("No lost samples", Status.WARN, detail))
    else:
        out.append(Check("No lost samples", Status.PASS, f"{count(log['ticks'], 'tick')}, no gaps"))
    odd = {"duplicate": log["duplicate_times"], "backward": log["backward_times"]}
    if any(odd.values()):
        detail = ", ".join(count(n, f"{kind} time") for kind, n in odd.items() if n)
        out.append(Check("Times increase", Status.WARN, detail))
    if log["nan_counts"]:
        listed = ", ".join(f"{k}: {v}" for k, v in sorted(log["nan_counts"].items()))
        out.append(Check("No NaN values", Status.WARN, listed))
    # a column NaN throughout that this controller or plant does not have (the PID has no
    # observer, the reduced plant no motor current): not a data problem (pipeline.quality)
    not_logged = log.get("columns_not_logged") or []
    if not_logged:
        detail = f"NaN throughout (not logged by this controller or plant): {', '.join(not_logged)}"
        out.append(Check("Columns not logged", Status.PASS, detail))
    seen, declared = log["observed_rate_hz"], log["declared_rate_hz"]
    if seen is not None and declared:
        off = abs(seen / declared - 1.0)
        detail = f"{seen:.2f} Hz seen, {declared:g} Hz declared"
        if off > RATE_MISMATCH:  # not jitter: every time in the analysis is off too
            status, detail = Status.FAIL, f"{detail}: every time is off by ×{declared / seen:.3g}"
        else:
            status = Status.PASS if off <= RATE_TOLERANCE else Status.WARN
        out.append(Check("Sample rate", status, detail))
    return out


@dataclass(frozen=True)
class Report:
    """The analysis of one log.

    ``results`` maps a stage name (``steps``, ``settling``, ``pump``, ``delay``,
    ``sections``, ``chattering``, ``limit_cycle``, ``design``) to its result object;
    ``errors`` maps a
    stage that raised, or could not run because a stage it needs raised, to one line.
    """

    log: Mapping[str, Any]
    metadata: Mapping[str, str]
    results: Mapping[str, Any]
    errors: Mapping[str, str] = field(default_factory=dict)
    analysis: Mapping[str, Any] = field(default_factory=dict)

    # -- checks -----------------------------------------------------------------------

    def checks(self) -> list[Check]:
        """Data quality, then every stage's checks, then one failed check per crash."""
        out = _quality_checks(self.log)
        for name in ("steps", "settling", "delay", "pump", "sections", *SECTIONS[4:]):
            result = self.results.get(name)
            if result is not None:
                out.extend(Check(c.name, Status(c.status), c.detail) for c in result.checks())
        for name, message in self.errors.items():
            out.append(Check(f"stage {name}", Status.FAIL, message))
        return out

    @property
    def failed(self) -> bool:
        """True when any check failed (``--strict`` exits 1 then)."""
        return any(c.status is Status.FAIL for c in self.checks())

    # -- JSON -------------------------------------------------------------------------

    def steps_dicts(self) -> list[dict[str, Any]]:
        """One dict a step: the window (time_s, from_bar, to_bar, …) and its settling."""
        windows = self.results.get("steps")
        settling = self.results.get("settling")
        rows: list[dict[str, Any]] = []
        if windows is not None:
            rows = [dict(w) for w in windows.to_dicts()]
        if settling is not None:
            by_number = {d["number"]: d for d in settling.to_dicts()}
            if rows:
                for row in rows:
                    row.update(by_number.get(row["number"], {}))
            else:
                rows = list(by_number.values())
        return rows

    def to_dict(self) -> dict[str, Any]:
        """The JSON document (see the module docstring; JSON-safe, no NaN)."""
        doc: dict[str, Any] = {
            "schema": REPORT_SCHEMA,
            "log": dict(self.log),
            "metadata": dict(self.metadata),
            "steps": self.steps_dicts(),
        }
        for name in SECTIONS[1:]:
            result = self.results.get(name)
            doc[name] = None if result is None else result.to_dict()
        doc["checks"] = [
            {"name": c.name, "status": c.status.value, "detail": c.detail} for c in self.checks()
        ]
        doc["errors"] = dict(self.errors)
        doc["analysis"] = dict(self.analysis)
        clean: dict[str, Any] = jsonable(doc)
        return clean

    def to_json(self, *, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    # -- tables -----------------------------------------------------------------------

    def to_dataframe(self) -> Any:
        """Every scalar of the report in long form: columns section, item, metric, value.

        ``item`` is the step number for step metrics and harmonic order for harmonics,
        else None; good for filtering and for stacking the reports of several runs.
        """
        import pandas as pd

        doc = self.to_dict()
        rows: list[dict[str, Any]] = []
        for step in doc["steps"]:
            for key, value in step.items():
                if _scalar(value):
                    rows.append(_row("steps", step.get("number"), key, value))
        for name in SECTIONS[1:]:
            section = doc.get(name) or {}
            for key, value in section.items():
                if _scalar(value):
                    rows.append(_row(name, None, key, value))
            for change in section.get("changes", []) if name == "sections" else []:
                for key, value in change.items():
                    if key != "number" and _scalar(value):
                        rows.append(_row("sections.changes", change.get("number"), key, value))
            for h in section.get("harmonics", []) if name == "pump" else []:
                for key, value in h.items():
                    if key != "order" and _scalar(value):
                        rows.append(_row("pump.harmonics", h.get("order"), key, value))
        for key in ("duration_s", "ticks", "lost_ticks", "observed_rate_hz"):
            rows.append(_row("log", None, key, doc["log"][key]))
        return pd.DataFrame(rows, columns=["section", "item", "metric", "value"])


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def _row(section: str, item: Any, metric: str, value: Any) -> dict[str, Any]:
    return {"section": section, "item": item, "metric": metric, "value": value}
