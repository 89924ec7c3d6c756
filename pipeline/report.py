"""The analysis report: every stage's result, the checks, JSON, a DataFrame.

:class:`Report` holds each stage's typed result under the stage's name
(``report.steps``, ``report.settling``, ``report.pump``, ...; None when the stage failed
or did not run, with the reason in ``errors``), the log's summary (:class:`LogSummary`)
and how the analysis ran (:class:`AnalysisInfo`). Renderers (the terminal table, the
markdown, the campaign rows) read these fields and compute nothing.

JSON is the edge format: :meth:`Report.to_dict` is the document of ``trial analyse
--json`` and of the goldens (schema in ``docs/analysis.md``, section "The report and its
JSON schema"), :meth:`Report.from_dict` rebuilds a Report from it. Times are seconds from
the first ``/sprayer/state`` message. A metric that cannot be trusted is ``null`` with a
``reason``; non-finite numbers never reach the JSON (they become ``null``).
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, Final, NamedTuple, Self, TypeVar

from pipeline._json import jsonable
from pipeline._report_log import (
    AnalysisInfo,
    GapSummary,
    LogSummary,
    PlantSummary,
    log_summary,
    plant_summary,
)
from pipeline.quality import (
    RATE_MISMATCH,
    RATE_TOLERANCE,
)
from pipeline.stages._check import Check, Status
from pipeline.stages._result import StageResult
from pipeline.stages.chattering import Chattering
from pipeline.stages.delay import DelayParams, DelayResult
from pipeline.stages.design import DesignCheck, DesignParams
from pipeline.stages.harmonics import PumpHarmonics
from pipeline.stages.limit_cycle import LimitCycle
from pipeline.stages.sections import SectionChanges
from pipeline.stages.settling import SettlingMetrics, SettlingResults
from pipeline.stages.steps import StepWindow, StepWindows
from trials.errors import LogFormatError
from trials.wording import count

__all__ = [
    "REPORT_SCHEMA",
    "RESULT_NAMES",
    "SECTIONS",
    "AnalysisInfo",
    "GapSummary",
    "LogSummary",
    "PlantSummary",
    "Report",
    "StepRow",
    "jsonable",
    "log_summary",
    "plant_summary",
]

#: Bumped when a key changes meaning or disappears (adding keys does not bump it).
REPORT_SCHEMA: Final = "trial-report/1"
#: Result sections of the JSON in report order (``steps`` holds steps and settling).
SECTIONS: Final = ("steps", "delay", "pump", "sections", "chattering", "limit_cycle", "design")
#: The stage results of a :class:`Report`, in the order their checks are listed.
RESULT_NAMES: Final = (
    "steps", "settling", "delay", "pump", "sections", "chattering", "limit_cycle", "design",
)  # fmt: skip


def _quality_checks(log: LogSummary) -> list[Check]:
    out = []
    cut = log.cut_short
    if log.finished and cut:
        out.append(Check("Log complete", Status.WARN, cut))
    elif log.finished:
        out.append(Check("Log complete", Status.PASS, "finished file"))
    else:
        out.append(Check("Log complete", Status.WARN, "unfinished file: see warnings"))
    if log.gaps:
        detail = f"{count(len(log.gaps), 'gap')}, {count(log.lost_ticks, 'tick')} lost"
        out.append(Check("No lost samples", Status.WARN, detail))
    else:
        out.append(Check("No lost samples", Status.PASS, f"{count(log.ticks, 'tick')}, no gaps"))
    odd = {"duplicate": log.duplicate_times, "backward": log.backward_times}
    if any(odd.values()):
        detail = ", ".join(count(n, f"{kind} time") for kind, n in odd.items() if n)
        out.append(Check("Times increase", Status.WARN, detail))
    if log.nan_counts:
        listed = ", ".join(f"{k}: {v}" for k, v in sorted(log.nan_counts.items()))
        out.append(Check("No NaN values", Status.WARN, listed))
    # a column NaN throughout that this controller or plant does not have (the PID has no
    # observer, the reduced plant no motor current): not a data problem (pipeline.quality)
    not_logged = log.columns_not_logged
    if not_logged:
        detail = f"NaN throughout (not logged by this controller or plant): {', '.join(not_logged)}"
        out.append(Check("Columns not logged", Status.PASS, detail))
    seen, declared = log.observed_rate_hz, log.declared_rate_hz
    if seen is not None and declared:
        off = abs(seen / declared - 1.0)
        detail = f"{seen:.2f} Hz seen, {declared:g} Hz declared"
        if off > RATE_MISMATCH:  # not jitter: every time in the analysis is off too
            status, detail = Status.FAIL, f"{detail}: every time is off by ×{declared / seen:.3g}"
        else:
            status = Status.PASS if off <= RATE_TOLERANCE else Status.WARN
        out.append(Check("Sample rate", status, detail))
    return out


if TYPE_CHECKING:  # mypy checks that every stage result is a StageResult
    _RESULT_TYPES: tuple[type[StageResult], ...] = (
        StepWindows,
        SettlingResults,
        PumpHarmonics,
        DelayResult,
        SectionChanges,
        Chattering,
        LimitCycle,
        DesignCheck,
    )


class StepRow(NamedTuple):
    """One step as a renderer lists it: its window and its settling metrics (either may
    be missing: a report rebuilt without the steps stage, a step the settling skipped)."""

    number: int
    #: the onset, s from the log start
    time_s: float
    from_bar: float
    to_bar: float
    window: StepWindow | None
    settling: SettlingMetrics | None


@dataclass(frozen=True)
class Report:
    """The analysis of one log.

    One field a stage result (its type, or None when the stage raised or could not run);
    ``errors`` maps a stage that raised, or could not run because a stage it needs
    raised, to one line. ``analysis`` is None for a report not made by
    :func:`pipeline.analyse.analyse` (a test's).
    """

    log: LogSummary
    metadata: Mapping[str, str]
    steps: StepWindows | None = None
    settling: SettlingResults | None = None
    pump: PumpHarmonics | None = None
    delay: DelayResult | None = None
    sections: SectionChanges | None = None
    chattering: Chattering | None = None
    limit_cycle: LimitCycle | None = None
    design: DesignCheck | None = None
    errors: Mapping[str, str] = field(default_factory=dict)
    analysis: AnalysisInfo | None = None

    @property
    def results(self) -> Mapping[str, Any]:
        """Deprecated: stage name -> result, the results there are (read the fields)."""
        found = ((name, getattr(self, name)) for name in RESULT_NAMES)
        return {name: result for name, result in found if result is not None}

    # -- checks -----------------------------------------------------------------------

    def checks(self) -> list[Check]:
        """Data quality, then every stage's checks, then one failed check per crash."""
        out = _quality_checks(self.log)
        for name in RESULT_NAMES:
            result = getattr(self, name)
            if result is not None:
                out.extend(Check(c.name, Status(c.status), c.detail) for c in result.checks())
        for name, message in self.errors.items():
            out.append(Check(f"stage {name}", Status.FAIL, message))
        return out

    @property
    def failed(self) -> bool:
        """True when any check failed (``--strict`` exits 1 then)."""
        return any(c.status is Status.FAIL for c in self.checks())

    @property
    def check_counts(self) -> dict[Status, int]:
        """How many checks came out each way (every status, 0 included)."""
        counts = dict.fromkeys(Status, 0)
        for c in self.checks():
            counts[c.status] += 1
        return counts

    def step_rows(self) -> list[StepRow]:
        """Every step with its settling, in order (the rows of the step tables)."""
        metrics = {m.number: m for m in self.settling or ()}
        if self.steps:
            origin = self.steps.origin_ns
            return [
                StepRow(w.number, w.time_s(origin), w.from_bar, w.to_bar, w, metrics.get(w.number))
                for w in self.steps
            ]
        return [
            StepRow(m.number, m.time_s, m.from_bar, m.to_bar, None, m) for m in metrics.values()
        ]

    # -- JSON -------------------------------------------------------------------------

    def steps_dicts(self) -> list[dict[str, Any]]:
        """One dict a step: the window (time_s, from_bar, to_bar, …) and its settling."""
        rows: list[dict[str, Any]] = []
        if self.steps is not None:
            rows = [dict(w) for w in self.steps.to_dicts()]
        if self.settling is not None:
            by_number = {d["number"]: d for d in self.settling.to_dicts()}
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
            "log": self.log.to_dict(),
            "metadata": dict(self.metadata),
            "steps": self.steps_dicts(),
        }
        for name in SECTIONS[1:]:
            result = getattr(self, name)
            doc[name] = None if result is None else result.to_dict()
        doc["checks"] = [
            {"name": c.name, "status": c.status.value, "detail": c.detail} for c in self.checks()
        ]
        doc["errors"] = dict(self.errors)
        doc["analysis"] = {} if self.analysis is None else self.analysis.to_dict()
        clean: dict[str, Any] = jsonable(doc)
        return clean

    def to_json(self, *, indent: int | None = 2) -> str:
        return json.dumps(self.to_dict(), indent=indent, allow_nan=False)

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> Self:
        """The Report of :meth:`to_dict` (a saved report, a golden).

        The checks are not read: they follow from the results. What the JSON does not
        hold (arrays, a step's sample indices, most stage parameters but those in
        ``analysis.params``) is left at its default. Raises :class:`LogFormatError` (one
        line) on a document of another schema or one that lacks a key.
        """
        schema = doc.get("schema") if isinstance(doc, Mapping) else None
        if schema != REPORT_SCHEMA:
            msg = f"not a {REPORT_SCHEMA} report (found schema {schema!r})"
            raise LogFormatError(msg)
        try:
            return cls._from_dict(doc)
        except (KeyError, TypeError, ValueError, AttributeError) as exc:
            what = f"no key {exc}" if isinstance(exc, KeyError) else str(exc)
            msg = f"a {REPORT_SCHEMA} report that this version cannot read ({what})"
            raise LogFormatError(msg) from None

    @classmethod
    def _from_dict(cls, doc: Mapping[str, Any]) -> Self:
        log = LogSummary.from_dict(doc["log"])
        errors = dict(doc["errors"])
        analysis = AnalysisInfo.from_dict(doc["analysis"]) if doc["analysis"] else None
        params = {} if analysis is None else analysis.params

        steps = None
        if "steps" not in errors:
            rows = {"origin_ns": log.start_time_ns, "steps": doc["steps"]}
            steps = StepWindows.from_dict(rows, log_gaps=log.log_gaps())
        settling = None
        if "settling" not in errors:
            settling = SettlingResults.from_dict({"steps": doc["steps"]})
        delay = design = None
        if (d := doc["delay"]) is not None:
            p = _params(DelayParams, params.get("delay"))
            tolerance = (p.truth_tolerance_s, p.truth_tolerance_frac)
            delay = DelayResult.from_dict(d, truth_tolerance=tolerance)
        if (d := doc["design"]) is not None:
            design = DesignCheck.from_dict(d, params=_params(DesignParams, params.get("design")))
        pump = None if (d := doc["pump"]) is None else PumpHarmonics.from_dict(d)
        sections = None if (d := doc["sections"]) is None else SectionChanges.from_dict(d)
        chattering = None if (d := doc["chattering"]) is None else Chattering.from_dict(d)
        limit_cycle = None if (d := doc["limit_cycle"]) is None else LimitCycle.from_dict(d)
        return cls(
            log=log,
            metadata=dict(doc["metadata"]),
            steps=steps,
            settling=settling,
            pump=pump,
            delay=delay,
            sections=sections,
            chattering=chattering,
            limit_cycle=limit_cycle,
            design=design,
            errors=errors,
            analysis=analysis,
        )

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


_P = TypeVar("_P")


def _params(kind: type[_P], table: Mapping[str, Any] | None) -> _P:
    """A stage's parameters from the report's ``analysis.params`` table (JSON arrays
    back to tuples; a field the table lacks keeps its default)."""
    names = {f.name for f in dataclasses.fields(kind)}  # type: ignore[arg-type]
    given = {
        k: tuple(v) if isinstance(v, list) else v for k, v in (table or {}).items() if k in names
    }
    return kind(**given)


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, bool | int | float | str)


def _row(section: str, item: Any, metric: str, value: Any) -> dict[str, Any]:
    return {"section": section, "item": item, "metric": metric, "value": value}
