"""Run every analysis stage on a loaded log and gather the results into a :class:`Report`.

Data flow, in three waves: steps and pump harmonics first; then the closed-loop lag and
settling (both removing the pump's line family found, shaft-order lines included), the
section changes (the same lines removed) and chattering (pump lines excluded); then limit
cycle (steps, pump lines, the lag's prediction) and the design check (metadata, with the
plant's delay: an identified plant passed as ``plant``, else what the metadata declares;
the closed-loop lag is carried along for information only). A stage that raises does not
kill the report: its error becomes a failed check (``stage NAME``) and the stages that
need its result say so. ``raise_errors=True`` re-raises instead (tests use it, so that a
bug in a stage shows).

Stage selection (``analyse(log, stages=...)``, :func:`select_stages`): a caller that reads
only some results (a sweep reads the steps, settling, limit cycle and design check) runs
only those and what they depend on: the stages a stage cannot run without
(:data:`STAGE_NEEDS`) and those whose results change its own (:data:`STAGE_USES`: the
pump's lines are removed before settling, delay, sections, chattering and the limit cycle
look at the pressure). The closed-loop lag is not pulled in: the limit cycle takes it for
its prediction only (without it, the plant's delay or ``h_max_s``) and the design check
carries it for information. A stage left out is None in the report, absent from
``analysis.stage_seconds`` (the stages that ran) and no error: the selected stages'
results are the same numbers, bit for bit, as those of a full analysis.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Collection
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import trials
from pipeline.log import TrialLog
from pipeline.report import AnalysisInfo, Report, jsonable, log_summary

# Stages are called through their modules (not bound names), so that a test can make one
# fail by replacing the module's function.
from pipeline.stages import (
    chattering,
    delay,
    design,
    harmonics,
    limit_cycle,
    sections,
    settling,
    steps,
)
from pipeline.stages.chattering import ChatteringParams
from pipeline.stages.delay import DelayParams
from pipeline.stages.design import DesignParams, PlantDelay
from pipeline.stages.harmonics import HarmonicsParams
from pipeline.stages.limit_cycle import LimitCycleParams
from pipeline.stages.sections import SectionParams
from pipeline.stages.settling import SettlingParams
from pipeline.stages.steps import StepParams
from trials.errors import AnalysisParamsError

__all__ = [
    "STAGE_NEEDS",
    "STAGE_ORDER",
    "STAGE_USES",
    "AnalysisParams",
    "analyse",
    "analyse_file",
    "select_stages",
]

#: Stage names in the order they run.
STAGE_ORDER = (
    "steps",
    "pump",
    "delay",
    "settling",
    "sections",
    "limit_cycle",
    "chattering",
    "design",
)

#: The stages each stage cannot run without (it is "not run" when one of them failed).
STAGE_NEEDS: Final[dict[str, tuple[str, ...]]] = {
    "settling": ("steps",),
    "limit_cycle": ("steps",),
}
#: The stages whose results change a stage's own when they ran (the pump's lines).
STAGE_USES: Final[dict[str, tuple[str, ...]]] = {
    name: ("pump",) for name in ("delay", "settling", "sections", "chattering", "limit_cycle")
}


def select_stages(names: Collection[str] | None, *, origin: str = "") -> tuple[str, ...]:
    """The stages to run for ``names`` (None or ``("all",)``: every stage): those named and
    every stage they need or use (:data:`STAGE_NEEDS`, :data:`STAGE_USES`), in run order.
    Raises :class:`~trials.errors.AnalysisParamsError` for a name that is no stage, its
    message starting with ``origin`` (where the names came from) when given."""
    if names is None or "all" in names:
        return STAGE_ORDER
    unknown = sorted(set(names) - set(STAGE_ORDER))
    if unknown or not names:
        what = f"no stage {', '.join(map(repr, unknown))}" if unknown else "no stage named"
        lead = f"{origin}: " if origin else ""
        raise AnalysisParamsError(f"{lead}{what} (the stages: all, {', '.join(STAGE_ORDER)})")
    wanted: set[str] = set()
    todo = list(names)
    while todo:
        name = todo.pop()
        if name not in wanted:
            wanted.add(name)
            todo.extend((*STAGE_NEEDS.get(name, ()), *STAGE_USES.get(name, ())))
    return tuple(n for n in STAGE_ORDER if n in wanted)


@dataclass(frozen=True)
class AnalysisParams:
    """The parameters of every stage (each stage's own frozen dataclass, defaults)."""

    steps: StepParams = field(default_factory=StepParams)
    harmonics: HarmonicsParams = field(default_factory=HarmonicsParams)
    settling: SettlingParams = field(default_factory=SettlingParams)
    delay: DelayParams = field(default_factory=DelayParams)
    chattering: ChatteringParams = field(default_factory=ChatteringParams)
    limit_cycle: LimitCycleParams = field(default_factory=LimitCycleParams)
    design: DesignParams = field(default_factory=DesignParams)
    sections: SectionParams = field(default_factory=SectionParams)

    def changed(self) -> dict[str, Any]:
        """``stage.field`` -> JSON value of every field that differs from its default."""
        default = AnalysisParams()
        out: dict[str, Any] = {}
        for stage in dataclasses.fields(self):
            mine, theirs = getattr(self, stage.name), getattr(default, stage.name)
            for f in dataclasses.fields(mine):
                if getattr(mine, f.name) != getattr(theirs, f.name):
                    out[f"{stage.name}.{f.name}"] = jsonable(getattr(mine, f.name))
        return out


def analyse(
    log: TrialLog,
    *,
    params: AnalysisParams | None = None,
    raise_errors: bool = False,
    file_size_bytes: int | None = None,
    workers: int | None = None,
    plant: PlantDelay | None = None,
    stages: Collection[str] | None = None,
) -> Report:
    """Analyse ``log`` with every stage, or with ``stages`` and what they depend on
    (:func:`select_stages`); see the module docstring for the flow.

    Stages that do not need each other run side by side on ``workers`` threads (default
    min(2, cores)); they are pure functions, and their numpy/scipy work releases the GIL.
    ``workers=1`` runs them one after the other. The results do not depend on it.
    ``plant``: the plant's dead times for the design check (``pipeline.identify``).
    Raises :class:`~trials.errors.AnalysisParamsError` for an unknown stage name.
    """
    p = params or AnalysisParams()
    wanted = set(select_stages(stages))
    results: dict[str, Any] = {}
    errors: dict[str, str] = {}
    timings: dict[str, float] = {}

    def lines() -> tuple[float, ...]:
        pump = results.get("pump")
        return tuple(pump.line_frequencies_hz()) if pump is not None else ()

    def delay_params() -> DelayParams:
        # the pump's whole line family (shaft-order lines too), unless the caller gave lines
        if p.delay.ripple_hz or not lines():
            return p.delay
        return dataclasses.replace(p.delay, ripple_hz=lines())

    def loop_lag_s() -> float | None:
        # the closed-loop lag, both directions pooled: what sets the limit cycle's period
        found = results.get("delay")
        return None if found is None else found.loop_delay_s

    # (name, call); each wave needs (STAGE_NEEDS) and uses (STAGE_USES) only earlier waves.
    waves: tuple[tuple[tuple[str, Callable[[], Any]], ...], ...] = (
        (
            ("steps", lambda: steps.find_steps(log, params=p.steps)),
            ("pump", lambda: harmonics.pump_harmonics(log, params=p.harmonics)),
        ),
        (
            ("delay", lambda: delay.estimate_delay(log, params=delay_params())),
            (
                "settling",
                lambda: settling.settle_all(
                    log, results["steps"], ripple_hz=lines(), params=p.settling
                ),
            ),
            (
                "chattering",
                lambda: chattering.chattering(log, pump=results.get("pump"), params=p.chattering),
            ),
            (
                "sections",
                lambda: sections.section_changes(log, ripple_hz=lines(), params=p.sections),
            ),
        ),
        (
            (
                "limit_cycle",
                lambda: limit_cycle.limit_cycle(
                    log,
                    results["steps"],
                    pump=results.get("pump"),
                    params=p.limit_cycle,
                    delay_s=loop_lag_s(),
                ),
            ),
            (
                "design",
                lambda: design.design_check(
                    log.metadata, closed_loop_lag_s=loop_lag_s(), plant=plant, params=p.design
                ),
            ),
        ),
    )

    def timed(fn: Callable[[], Any]) -> tuple[Any, BaseException | None, float]:
        t0 = time.perf_counter()
        try:
            return fn(), None, time.perf_counter() - t0
        except Exception as exc:
            return None, exc, time.perf_counter() - t0

    n_workers = max(1, workers if workers is not None else min(2, os.cpu_count() or 1))
    # One worker runs the stages in this thread: no pool to start for every log (a sweep
    # analyses thousands), and a profiler sees them.
    pool = ThreadPoolExecutor(max_workers=n_workers) if n_workers > 1 else None
    try:
        for wave in waves:
            runnable = []
            for name, fn in wave:
                if name not in wanted:
                    continue
                missing = [n for n in STAGE_NEEDS.get(name, ()) if n not in results]
                if missing:
                    errors[name] = f"not run: needs {', '.join(missing)}, which failed"
                else:
                    runnable.append((name, fn))
            if pool is not None and len(runnable) > 1:
                done = list(pool.map(lambda task: timed(task[1]), runnable))
            else:
                done = [timed(fn) for _name, fn in runnable]
            for (name, _fn), (value, exc, seconds) in zip(runnable, done, strict=True):
                timings[name] = seconds
                if exc is None:
                    results[name] = value
                elif raise_errors:
                    raise exc
                else:
                    errors[name] = f"{type(exc).__name__}: {exc}"
    finally:
        if pool is not None:
            pool.shutdown()
    timings = {k: timings[k] for k in STAGE_ORDER if k in timings}
    analysis = AnalysisInfo(
        software_version=trials.__version__,
        stage_seconds=timings,
        params={f.name: _params_dict(getattr(p, f.name)) for f in dataclasses.fields(p)},
        # What a reader of the report needs first: which parameters were not the defaults.
        params_changed=p.changed(),
    )
    return Report(
        log=log_summary(log, file_size_bytes=file_size_bytes),
        metadata=dict(log.metadata),
        steps=results.get("steps"),
        settling=results.get("settling"),
        pump=results.get("pump"),
        delay=results.get("delay"),
        sections=results.get("sections"),
        chattering=results.get("chattering"),
        limit_cycle=results.get("limit_cycle"),
        design=results.get("design"),
        errors=errors,
        analysis=analysis,
    )


def _params_dict(value: Any) -> dict[str, Any]:
    out: dict[str, Any] = jsonable(
        {f.name: getattr(value, f.name) for f in dataclasses.fields(value)}
    )
    return out


def analyse_file(path: str | os.PathLike[str], **kwargs: Any) -> tuple[TrialLog, Report]:
    """Load ``path`` and analyse it (``kwargs`` go to :func:`analyse`)."""
    from pipeline.loader import load

    t0 = time.perf_counter()
    log = load(Path(path))
    load_s = time.perf_counter() - t0
    report = analyse(log, file_size_bytes=Path(path).stat().st_size, **kwargs)
    ran = report.analysis
    analysis = None if ran is None else dataclasses.replace(ran, load_seconds=load_s)
    return log, dataclasses.replace(report, analysis=analysis)
