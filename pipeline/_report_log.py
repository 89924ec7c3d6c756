"""The ``log`` and ``analysis`` sections of the report, typed: what was analysed, and how.

:class:`LogSummary` is the report's view of a log (duration, ticks, gaps, the data
quality, the plant that made it), :class:`AnalysisInfo` the run of the analysis (software
version, stage seconds, parameters). Each has ``to_dict`` / ``from_dict`` for the JSON,
whose keys are documented in ``docs/analysis.md``.
"""

from __future__ import annotations

import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, Self

from pipeline._json import jsonable
from pipeline.log import Gap, TrialLog
from pipeline.quality import ending_warning
from trials.contract import PLANT_METADATA_KEYS, EndedBy

__all__ = ["AnalysisInfo", "GapSummary", "LogSummary", "PlantSummary", "log_summary"]


@dataclass(frozen=True)
class GapSummary:
    """Lost samples: ``missing_ticks`` after ``time_s`` (s from the log start)."""

    time_s: float
    duration_s: float
    missing_ticks: int


@dataclass(frozen=True)
class PlantSummary:
    """Which plant made the log (see :func:`log_summary`); a rig's log has none."""

    source: str | None
    model: str | None
    delay_model: str | None
    parameters: Mapping[str, float | str] = field(default_factory=dict)
    plan_plant: Mapping[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        return {
            "source": self.source,
            "model": self.model,
            "delay_model": self.delay_model,
            "parameters": dict(self.parameters),
            "plan_plant": dict(self.plan_plant),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        return cls(
            d["source"], d["model"], d["delay_model"], dict(d["parameters"]), dict(d["plan_plant"])
        )


@dataclass(frozen=True)
class LogSummary:
    """The ``log`` section: the log analysed and its data quality (times in s from its
    first ``/sprayer/state`` sample, ``start_time_ns``)."""

    path: str
    file_size_bytes: int | None
    duration_s: float
    ticks: int
    start_time_ns: int
    finished: bool
    has_plant_truth: bool
    gaps: tuple[GapSummary, ...]
    duplicate_times: int
    backward_times: int
    nan_counts: Mapping[str, int]
    #: columns NaN throughout that this controller or plant does not have
    columns_not_logged: tuple[str, ...]
    declared_rate_hz: float | None
    observed_rate_hz: float | None
    #: how the recording ended (the contract's ``TrialEnd``; None: not said)
    ended_by: EndedBy | None
    #: the error that ended it, when ``ended_by`` is ``error``
    end_error: str | None
    #: the unfinished file a repair was made from, when the log is such a repair
    repaired_from: str | None
    #: the part of the plan not recorded (s), for a planned trial stopped by a signal
    missing_plan_s: float | None
    warnings: tuple[str, ...]
    plant: PlantSummary

    @property
    def lost_ticks(self) -> int:
        """Ticks lost in all the gaps."""
        return sum(g.missing_ticks for g in self.gaps)

    @property
    def cut_short(self) -> str | None:
        """Why a finished log is cut short, from the ending fields (None: it is not)."""
        return ending_warning(
            ended_by=self.ended_by,
            end_error=self.end_error,
            repaired_from=self.repaired_from,
            duration_s=self.duration_s,
            missing_plan_s=self.missing_plan_s,
        )

    @property
    def ended(self) -> str:
        """How the recording ended: ``complete``, ``unfinished`` (the recorder did not
        close the file), or for a finished file ``error``, ``stopped``, ``repaired``."""
        if not self.finished:
            return "unfinished"
        if self.cut_short is None:
            return "complete"
        if self.repaired_from is not None:
            return "repaired"
        return "error" if self.ended_by is EndedBy.ERROR else "stopped"

    def log_gaps(self) -> tuple[Gap, ...]:
        """The gaps in the log's own terms (integer ns from the epoch)."""
        return tuple(
            Gap(
                self.start_time_ns + round(g.time_s * 1e9),
                round(g.duration_s * 1e9),
                g.missing_ticks,
            )
            for g in self.gaps
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": self.path,
            "file_size_bytes": self.file_size_bytes,
            "duration_s": self.duration_s,
            "ticks": self.ticks,
            "start_time_ns": self.start_time_ns,
            "finished": self.finished,
            "has_plant_truth": self.has_plant_truth,
            "gaps": [
                {"time_s": g.time_s, "duration_s": g.duration_s, "missing_ticks": g.missing_ticks}
                for g in self.gaps
            ],
            "lost_ticks": self.lost_ticks,
            "duplicate_times": self.duplicate_times,
            "backward_times": self.backward_times,
            "nan_counts": dict(self.nan_counts),
            "columns_not_logged": list(self.columns_not_logged),
            "declared_rate_hz": self.declared_rate_hz,
            "observed_rate_hz": self.observed_rate_hz,
            "ended_by": None if self.ended_by is None else self.ended_by.value,
            "end_error": self.end_error,
            "repaired_from": self.repaired_from,
            "missing_plan_s": self.missing_plan_s,
            "warnings": list(self.warnings),
            "plant": self.plant.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        return cls(
            path=d["path"],
            file_size_bytes=d["file_size_bytes"],
            duration_s=d["duration_s"],
            ticks=d["ticks"],
            start_time_ns=d["start_time_ns"],
            finished=d["finished"],
            has_plant_truth=d["has_plant_truth"],
            gaps=tuple(
                GapSummary(g["time_s"], g["duration_s"], g["missing_ticks"]) for g in d["gaps"]
            ),
            duplicate_times=d["duplicate_times"],
            backward_times=d["backward_times"],
            nan_counts=dict(d["nan_counts"]),
            columns_not_logged=tuple(d["columns_not_logged"]),
            declared_rate_hz=d["declared_rate_hz"],
            observed_rate_hz=d["observed_rate_hz"],
            ended_by=_ended_by(d.get("ended_by")),
            end_error=d.get("end_error"),
            repaired_from=d.get("repaired_from"),
            missing_plan_s=d.get("missing_plan_s"),
            warnings=tuple(d["warnings"]),
            plant=PlantSummary.from_dict(d["plant"]),
        )


@dataclass(frozen=True)
class AnalysisInfo:
    """The ``analysis`` section: how the report was made (not compared by ``regress``)."""

    software_version: str
    #: wall time of each stage that ran, in run order
    stage_seconds: Mapping[str, float]
    #: every stage's parameters as JSON (stage -> field -> value)
    params: Mapping[str, Mapping[str, Any]]
    #: ``stage.field`` -> value of each parameter that is not the default
    params_changed: Mapping[str, Any]
    #: the time to load the log, when the report was made from a file
    load_seconds: float | None = None

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "software_version": self.software_version,
            "stage_seconds": dict(self.stage_seconds),
            "params": {k: dict(v) for k, v in self.params.items()},
            "params_changed": dict(self.params_changed),
        }
        if self.load_seconds is not None:
            out["load_seconds"] = self.load_seconds
        return out

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        return cls(
            software_version=d["software_version"],
            stage_seconds=dict(d["stage_seconds"]),
            params={k: dict(v) for k, v in d["params"].items()},
            params_changed=dict(d["params_changed"]),
            load_seconds=d.get("load_seconds"),  # only a report made from a file has it
        )


def _ended_by(value: str | None) -> EndedBy | None:
    """The ending a report's JSON names (a kind this version does not know: None)."""
    return EndedBy(value) if value in set(EndedBy) else None


def log_summary(log: TrialLog, *, file_size_bytes: int | None = None) -> LogSummary:
    """The ``log`` section: duration, ticks, gaps and the data quality of ``log``."""
    q = log.quality
    origin = log.start_ns
    return LogSummary(
        path=log.path,
        file_size_bytes=file_size_bytes,
        duration_s=log.duration_s,
        ticks=len(log.state),
        start_time_ns=origin,
        finished=q.finished,
        has_plant_truth=log.plant is not None and len(log.plant) > 0,
        gaps=tuple(
            GapSummary((g.time_ns - origin) * 1e-9, g.duration_ns * 1e-9, g.missing_ticks)
            for g in q.gaps
        ),
        duplicate_times=q.duplicate_times,
        backward_times=q.backward_times,
        nan_counts=dict(q.nan_counts),
        columns_not_logged=tuple(q.not_logged),
        declared_rate_hz=q.declared_rate_hz,
        observed_rate_hz=q.observed_rate_hz,
        ended_by=q.ended_by,
        end_error=q.end_error,
        repaired_from=q.repaired_from,
        missing_plan_s=q.missing_plan_s,
        warnings=tuple(q.warnings),
        plant=plant_summary(log),
    )


def plant_summary(log: TrialLog) -> PlantSummary:
    """Which plant made ``log``: its model and delay model and their parameters as the
    metadata gives them (:data:`~trials.contract.PLANT_METADATA_KEYS`, numbers as
    numbers), and the ``[plant]`` table of the plan attached to the log, which names every
    simulator parameter the plan set (the others were the simulator's defaults of the
    software version in the metadata). A log from the rig has neither: ``None`` / ``{}``.
    """
    meta = log.metadata
    parameters = {k: _number(meta[k]) for k in PLANT_METADATA_KEYS[1:] if k in meta}
    return PlantSummary(
        source=meta.get("source"),
        model=meta.get("plant"),
        delay_model=meta.get("delay_model"),
        parameters=parameters,
        plan_plant=_plan_plant(log.plan_text),
    )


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
