"""Rerun viewer sessions for analyses, live recordings and replays.

This is the only module that imports ``rerun`` (but :mod:`pipeline._viewer_spawn`, which
starts the viewer window and asks it whether it runs). It logs through an explicit
``rr.RecordingStream`` (never the global one), sends whole series column-wise (the topics
as one arrow record batch each, ``send_record_batch``; everything else ``send_columns``),
and ships the default blueprint declared below with every recording.

Entities, under one prefix per run (none for one run; ``runs/<label>/`` for several runs
side by side in one recording), a unit in every name or label:

- ``sprayer/state`` and ``sprayer/plant``: every field of a topic as a component of one
  entity (``state:pressure_bar``, ``plant:delay_s``, …), the log's values unchanged, one
  row per message; each time view draws its fields through component mappings. (An
  entity per field cost a row id and a time per field and sample: a .rrd twice the MCAP.)
- ``pressure/settling_band_bar`` (low, high), ``pressure/at_reaction_bar``,
  ``pressure/at_rise_end_bar``, ``pressure/at_settled_bar``: the steps of the report;
- ``nozzles/sections`` (a lane per section), ``events`` (text log, with the gaps);
- ``findings/*``: lanes for the step phases, section changes, limit cycle, chattering and
  data quality, and ``findings/u_switching_hz``; ``pump/*``: the PSD with the report's
  harmonics, the spectrum at the cursor, a spectrogram, ``pump/fundamental_hz`` over time;
- ``report``: the whole report as markdown.

Time: two timelines on the log's own sample times, ``trial_time`` (a duration from the
log's first ``/sprayer/state`` sample, the origin of every time in a report, so runs
line up) and ``log_time`` (the absolute timestamp).
"""

from __future__ import annotations

import re
import socket
import time
import urllib.parse
import uuid
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any, Final, Literal, cast

import numpy as np
import pyarrow as pa
import rerun as rr
import rerun.blueprint as rrb
from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping

from pipeline import _viewer_data as vd
from pipeline import _viewer_pump as vp
from pipeline._viewer_child import ChildSink, child_supported
from pipeline._viewer_layout import (
    COLORS,
    HARMONIC_COLORS,
    MARKERS,
    Signal,
    ViewKind,
    ViewSpec,
    fields,
    gather,
    run_labels,
)
from pipeline._viewer_markdown import report_markdown
from pipeline._viewer_spawn import DEFAULT_VIEWER_PORT, check_startable, start_viewer
from pipeline.log import LoggedEvent, TrialLog
from trials.errors import OutputWriteError, TrialError
from trials.source import Block
from trials.wording import count

__all__ = [
    "APP_ID",
    "DEFAULT_VIEWER_PORT",
    "LOG_TIME",
    "TIME_VIEWS",
    "TOPIC_ENTITIES",
    "TRIAL_TIME",
    "LiveSink",
    "blueprint_for",
    "check_outputs",
    "run_labels",
    "show_analysis",
    "show_runs",
]

APP_ID: Final = "trial"
TRIAL_TIME: Final = "trial_time"
LOG_TIME: Final = "stamp"  # not "log_time": Rerun keeps that name for its own wall clock

# ---------------------------------------------------------------------------------------
# The default blueprint, as data. Paths are relative to the run prefix.
# ---------------------------------------------------------------------------------------
TS, LANE, BARS = ViewKind.TIME_SERIES, ViewKind.STATE_TIMELINE, ViewKind.BAR_CHART
S = Signal
#: The stacked time views of a run; they share the time cursor and the time axis.
TIME_VIEWS: Final = (
    ViewSpec("Pressure (bar)", TS, ("pressure/**",), (
        S("state", "pressure_bar", "pressure p (bar)"),
        S("state", "setpoint_bar", "set point (bar)", steps=True),
        S("plant", "valve_pressure_bar", "true valve pressure (bar)"),
    )),
    ViewSpec("Control voltage u (V)", TS, (), (S("state", "voltage_v", "control voltage u (V)"),)),
    ViewSpec("Valve angle (deg): observer vs measured", TS, (), (
        S("state", "angle_est_deg", "observer x̂1 (deg)"),
        S("state", "angle_meas_deg", "measured x1 (deg)"),
        S("plant", "valve_angle_deg", "true valve angle (deg)"),
    )),
    ViewSpec("Sliding variable s (deg)", TS, (), (
        S("state", "sliding_deg", "sliding variable s (deg)"),
    )),
    ViewSpec("Nozzle sections", LANE, ("nozzles/**",)),
)  # fmt: skip
#: Simulator truth, as tabs under the time views (only when the log has ``/sprayer/plant``).
PLANT_VIEWS: Final = (
    ViewSpec("Delay in effect (s)", TS, (), (
        S("plant", "delay_s", "delay in effect (s)", steps=True),
    )),
    ViewSpec("Flows (L/min)", TS, (), (
        S("plant", "pump_flow_lpm", "pump flow (L/min)"),
        S("plant", "return_flow_lpm", "return flow (L/min)"),
        S("plant", "nozzle_flow_lpm", "nozzle flow (L/min)"),
    )),
    ViewSpec("Motor current (A)", TS, (), (S("plant", "motor_current_a", "motor current (A)"),)),
)  # fmt: skip
#: What the analysis adds (not in live views).
FINDINGS_VIEW: Final = ViewSpec("Findings", LANE, (
    "findings/steps", "findings/sections", "findings/limit_cycle", "findings/chattering",
    "findings/data_quality",
))  # fmt: skip
SWITCHING_VIEW: Final = ViewSpec("Switching rate of u (Hz)", TS, ("findings/u_switching_hz",))
REPORT_VIEWS: Final = (
    ViewSpec("Report", ViewKind.TEXT_DOCUMENT, ("report",)),
    ViewSpec("Events", ViewKind.TEXT_LOG, ("events",)),
)
PUMP_VIEWS: Final = (
    ViewSpec("Pump spectrum: PSD (dB above floor), harmonics", BARS, ("pump/psd/**",)),
    ViewSpec("Spectrum at the time cursor (dB above floor)", BARS, ("pump/psd_at_cursor_db",)),
    ViewSpec("Spectrogram of the pressure (dB above floor)", ViewKind.TENSOR,
             ("pump/spectrogram_db",)),
    ViewSpec("Pump fundamental over time (Hz)", TS, ("pump/fundamental_hz",)),
)  # fmt: skip
#: Topic entities: all fields of a message in one row.
TOPIC_ENTITIES: Final = {"state": "sprayer/state", "plant": "sprayer/plant"}


def _line(sig: Signal) -> Any:
    """A SeriesLines visualizer drawing one field of its topic entity."""
    return rr.SeriesLines(
        names=sig.label,
        colors=[COLORS[sig.field]],
        interpolation_mode="StepAfter" if sig.steps else "Linear",
    ).visualizer(
        mappings=[
            VisualizerComponentMapping(
                target="Scalars:scalars",
                source_kind=ComponentSourceKind.SourceComponent,
                source_component=f"{sig.topic}:{sig.field}",
            )
        ]
    )


def _view(spec: ViewSpec, prefix: str, *, plant: bool = True) -> Any:
    contents = [f"/{prefix}{c}" for c in spec.contents]
    name = spec.name
    if spec.kind is ViewKind.TIME_SERIES:
        overrides: dict[str, list[Any]] = {}
        for sig in spec.signals:
            if sig.topic == "plant" and not plant:
                continue
            overrides.setdefault(f"/{prefix}{TOPIC_ENTITIES[sig.topic]}", []).append(_line(sig))
        return rrb.TimeSeriesView(
            name=name,
            contents=contents + list(overrides),
            overrides=cast(Any, overrides) or None,
            axis_x=rrb.TimeAxis(link="LinkToGlobal"),
        )
    views: dict[ViewKind, Callable[..., Any]] = {
        LANE: rrb.StateTimelineView,
        BARS: rrb.BarChartView,
        ViewKind.TEXT_DOCUMENT: rrb.TextDocumentView,
        ViewKind.TEXT_LOG: rrb.TextLogView,
    }
    if spec.kind in views:
        return views[spec.kind](name=name, contents=contents)
    return rrb.TensorView(
        name=name, contents=contents, scalar_mapping=rrb.TensorScalarMapping(colormap="Viridis")
    )


def _run_column(prefix: str, *, plant: bool, analysis: bool, side_by_side: bool) -> Any:
    views = [_view(v, prefix, plant=plant) for v in TIME_VIEWS]
    if analysis:
        views.append(_view(FINDINGS_VIEW, prefix))
    if plant:
        views.append(rrb.Tabs(*(_view(v, prefix) for v in PLANT_VIEWS), name="Plant truth"))
    if not analysis:  # live: the time views and the events
        return rrb.Horizontal(
            rrb.Vertical(*views), _view(REPORT_VIEWS[1], prefix), column_shares=[4, 1]
        )
    texts = rrb.Tabs(*(_view(v, prefix) for v in REPORT_VIEWS), name="Report")
    pump = rrb.Tabs(*(_view(v, prefix) for v in PUMP_VIEWS), name="Pump")
    switching = _view(SWITCHING_VIEW, prefix)
    if side_by_side:  # several runs: a column each, the analysis as tabs at the bottom
        views.append(rrb.Tabs(texts, pump, switching, name="Analysis"))
        return rrb.Vertical(*views, name=prefix.removeprefix("runs/").strip("/"))
    return rrb.Horizontal(
        rrb.Vertical(*views),
        rrb.Vertical(texts, pump, switching, row_shares=[3, 2, 1]),
        column_shares=[3, 2],
    )


def blueprint_for(prefixes: Sequence[str], *, plant: Sequence[bool], analysis: bool) -> Any:
    """The default layout for these runs (prefix ``""`` for a single run)."""
    side = len(prefixes) > 1
    columns = [
        _run_column(p, plant=pl, analysis=analysis, side_by_side=side)
        for p, pl in zip(prefixes, plant, strict=True)
    ]
    root = columns[0] if len(columns) == 1 else rrb.Horizontal(*columns)
    return rrb.Blueprint(root, rrb.TimePanel(timeline=TRIAL_TIME))


# ---------------------------------------------------------------------------------------
# Streams
# ---------------------------------------------------------------------------------------
#: How long closing waits for the viewer or the file to take the data.
_FLUSH_TIMEOUT_S: Final = 120.0


def _check_reachable(url: str, *, timeout_s: float = 3.0) -> None:
    """Fail fast on a viewer that is not there: the gRPC sink would wait for it at exit."""
    parts = urllib.parse.urlsplit(url.replace("rerun+", "", 1))
    host = parts.hostname or "127.0.0.1"
    port = parts.port or 9876
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            pass
    except OSError as exc:
        raise TrialError(f"{url}: no Rerun viewer answers there ({exc.strerror or exc}).") from None


def check_outputs(
    *,
    rrd: str | Path | None,
    spawn: bool,
    connect: str | None,
    viewer_port: int = DEFAULT_VIEWER_PORT,
) -> None:
    """Raise :class:`TrialError` for outputs that cannot work, before anything starts:
    a folder that is missing, a URL where no viewer answers, a viewer to spawn where
    none can start (no display, no ``rerun`` binary, ``viewer_port`` held by another
    program)."""
    if rrd is not None:
        parent = Path(rrd).expanduser().resolve().parent
        if not parent.is_dir():
            raise TrialError(f"{rrd}: cannot write the recording, {parent} is not a folder.")
    if connect is not None:
        if not re.match(r"^rerun(\+https?)?://", connect):
            raise TrialError(f"{connect}: not a Rerun viewer URL (rerun+http://HOST:PORT/proxy).")
        _check_reachable(connect)
    if spawn:
        check_startable(viewer_port)
    if rrd is None and connect is None and not spawn:
        raise TrialError("nothing to show the recording on: give an .rrd path, spawn or a URL.")


def _open_stream(
    *,
    name: str,
    rrd: str | Path | None,
    spawn: bool,
    connect: str | None,
    viewer_port: int,
    blueprint: Any,
) -> rr.RecordingStream:
    check_outputs(rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)
    sinks: list[Any] = []
    if rrd is not None:
        sinks.append(rr.FileSink(str(rrd)))
    urls = [connect] if connect is not None else []
    if spawn:  # the viewer is started here, not by rr.spawn (see pipeline._viewer_spawn)
        urls.append(start_viewer(viewer_port))
    sinks += [rr.GrpcSink(url) for url in dict.fromkeys(urls)]  # one sink a viewer
    rec = rr.RecordingStream(APP_ID, recording_id=uuid.uuid4())
    try:
        rec.set_sinks(*sinks, default_blueprint=blueprint)
    except (ValueError, RuntimeError) as exc:  # e.g. "Failed to create file: Is a directory"
        raise TrialError(f"cannot open the viewer outputs: {exc}") from None
    rec.send_recording_name(name)
    return rec


def _close_stream(rec: rr.RecordingStream) -> None:
    try:
        rec.flush(timeout_sec=_FLUSH_TIMEOUT_S)
    except Exception as exc:  # a viewer that went away, a full disk: a fault, exit 3
        raise OutputWriteError(f"the viewer or file did not take the recording: {exc}") from None
    finally:
        rec.disconnect()


def _times(time_ns: np.ndarray, origin_ns: int) -> list[rr.TimeColumn]:
    t = np.ascontiguousarray(time_ns, dtype=np.int64)
    # int64 into TimeColumn(timestamp=...) silently gives null times: pass datetime64.
    return [
        rr.TimeColumn(TRIAL_TIME, duration=(t - origin_ns).view("timedelta64[ns]")),
        rr.TimeColumn(LOG_TIME, timestamp=t.view("datetime64[ns]")),
    ]


_DURATION_NS: Final = pa.duration("ns")
_TIMESTAMP_NS: Final = pa.timestamp("ns")


def _arrow(values: np.ndarray, kind: Any) -> Any:
    """A contiguous 8-byte numpy array as an arrow array of ``kind``, without a copy
    (pa.array goes through pandas' datetime handling: ~10 µs a column)."""
    return pa.Array.from_buffers(kind, values.shape[0], [None, pa.py_buffer(values)])


class _RunWriter:
    """Sends one run's data under its prefix; remembers which styles it has sent."""

    def __init__(self, rec: rr.RecordingStream, *, prefix: str, origin_ns: int) -> None:
        self.rec = rec
        self.prefix = prefix
        self.origin_ns = origin_ns
        self._styled: set[str] = set()
        self._lanes = 0

    def path(self, entity: str) -> str:
        return f"{self.prefix}{entity}"

    def ns(self, seconds: Sequence[float] | np.ndarray) -> np.ndarray:
        """Report times (s from the log start) back to log nanoseconds."""
        return self.origin_ns + np.round(np.asarray(seconds, dtype=float) * 1e9).astype(np.int64)

    def style(self, entity: str, archetype: Any) -> None:
        if entity not in self._styled:
            self.rec.log(self.path(entity), archetype, static=True)
            self._styled.add(entity)

    def scalars(
        self,
        entity: str,
        time_ns: np.ndarray,
        values: Sequence[np.ndarray],
        *,
        labels: Sequence[str],
        colors: Sequence[tuple[int, int, int]],
        steps: bool = False,
    ) -> None:
        if time_ns.shape[0] == 0:
            return
        mode: Literal["StepAfter", "Linear"] = "StepAfter" if steps else "Linear"
        self.style(entity, rr.SeriesLines(names=labels, colors=colors, interpolation_mode=mode))
        data = values[0] if len(values) == 1 else np.column_stack(values)
        self.rec.send_columns(
            self.path(entity),
            indexes=_times(time_ns, self.origin_ns),
            columns=rr.Scalars.columns(scalars=np.ascontiguousarray(data, dtype=np.float64)),
        )

    def topic(self, topic: str, time_ns: np.ndarray, columns: Mapping[str, np.ndarray]) -> None:
        """Every numeric field of ``topic`` (but ``tick``) as a component of its entity.

        Fields no view draws are sent too, so a new field of the contract shows up in
        the entity's data without a change here.
        """
        if time_ns.shape[0] == 0:
            return
        t = np.ascontiguousarray(time_ns, dtype=np.int64)
        names = [TRIAL_TIME, LOG_TIME]
        arrays = [_arrow(t - self.origin_ns, _DURATION_NS), _arrow(t, _TIMESTAMP_NS)]
        entity = "/" + self.path(TOPIC_ENTITIES[topic])
        for name, values in columns.items():
            if name in ("tick", "time_ns") or np.asarray(values).dtype.kind not in "fiu":
                continue
            names.append(f"{entity}:{topic}:{name}")  # entity:component, read by rerun
            arrays.append(_arrow(np.ascontiguousarray(values, dtype=np.float64), pa.float64()))
        # One arrow record batch a topic: half the Python cost of send_columns with a
        # DynamicArchetype, which matters at 13 sends a second in a live view.
        if len(arrays) > 2:
            batch = pa.RecordBatch.from_arrays(arrays, names=names)
            self.rec.send_record_batch(batch, index=[TRIAL_TIME, LOG_TIME])

    def nozzles(self, time_ns: np.ndarray, open_mask: np.ndarray, sections: np.ndarray) -> None:
        if time_ns.shape[0] == 0:
            return
        # The lane count may not change over time: use the most sections seen.
        self._lanes = max(self._lanes, int(np.max(sections)), 1)
        config = rr.StateConfiguration(
            values=["open", "closed"], colors=[COLORS["open"], COLORS["closed"]]
        )
        self.style("nozzles/sections", config)
        bits = open_mask.astype(np.uint64)[:, None] >> np.arange(self._lanes, dtype=np.uint64)
        used = np.arange(self._lanes)[None, :] < sections.astype(np.int64)[:, None]
        states = np.where(used, np.where(bits & 1, "open", "closed"), "")  # "" = no section
        self.rec.send_columns(
            self.path("nozzles/sections"),
            indexes=_times(time_ns, self.origin_ns),
            columns=rr.StateChange.columns(state=states.ravel().tolist()).partition(
                [self._lanes] * time_ns.shape[0]
            ),
        )

    def text_log(self, entity: str, rows: Sequence[tuple[int, str, str]]) -> None:
        """``rows`` of (time_ns, level, text)."""
        if not rows:
            return
        self.rec.send_columns(
            self.path(entity),
            indexes=_times(np.array([r[0] for r in rows], dtype=np.int64), self.origin_ns),
            columns=rr.TextLog.columns(text=[r[2] for r in rows], level=[r[1] for r in rows]),
        )

    def events(self, events: Sequence[LoggedEvent]) -> None:
        level = {"fault": "ERROR", "bus": "WARN"}
        rows = [(e.time_ns, level.get(e.kind, "INFO"), f"{e.kind}: {e.detail}") for e in events]
        self.text_log("events", rows)

    def lane(self, entity: str, phases: Sequence[vd.StepPhase]) -> None:
        if not phases:
            return
        self.rec.send_columns(
            self.path(entity),
            indexes=_times(self.ns([p.start_s for p in phases]), self.origin_ns),
            columns=rr.StateChange.columns(state=[p.label for p in phases]),
        )


# ---------------------------------------------------------------------------------------
# Analyses: show_analysis and several runs side by side
# ---------------------------------------------------------------------------------------
def show_analysis(
    log: TrialLog,
    report: Mapping[str, Any],
    *,
    rrd: str | Path | None = None,
    spawn: bool = False,
    connect: str | None = None,
    viewer_port: int = DEFAULT_VIEWER_PORT,
) -> None:
    """Send a log with its analysis report to an .rrd file and/or a viewer.

    ``report`` is the analysis report as a JSON dict (the stages' keys); missing keys and
    ``None`` values are tolerated. ``spawn`` shows it in the viewer on ``viewer_port``
    (started when none answers there). Raises :class:`TrialError` when no output is
    given or one cannot be opened.
    """
    show_runs([(log, report)], rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)


def show_runs(
    runs: Sequence[tuple[TrialLog, Mapping[str, Any] | None]],
    *,
    labels: Sequence[str] | None = None,
    rrd: str | Path | None = None,
    spawn: bool = False,
    connect: str | None = None,
    viewer_port: int = DEFAULT_VIEWER_PORT,
) -> None:
    """One recording holding every run; several runs go side by side under ``runs/<label>/``.

    All runs share the ``trial_time`` timeline (from each log's own start), so an SMC and
    a PID run of the same plan line up step for step.
    """
    if not runs:
        raise TrialError("no log to show.")
    labels = list(labels) if labels is not None else run_labels([r[0].path for r in runs])
    prefixes = [""] if len(runs) == 1 else [f"runs/{lab}/" for lab in labels]
    plant = [log.plant is not None and len(log.plant) > 0 for log, _ in runs]
    blueprint = blueprint_for(prefixes, plant=plant, analysis=True)
    name = " vs ".join(labels)
    rec = _open_stream(
        name=name, rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port,
        blueprint=blueprint,
    )  # fmt: skip
    try:
        for (log, report), prefix, label in zip(runs, prefixes, labels, strict=True):
            _send_run(rec, log, report or {}, prefix=prefix, label=label)
    finally:
        _close_stream(rec)


def _send_run(
    rec: rr.RecordingStream, log: TrialLog, report: Mapping[str, Any], *, prefix: str, label: str
) -> None:
    w = _RunWriter(rec, prefix=prefix, origin_ns=log.start_ns)
    w.topic("state", log.state.time_ns, log.state.columns)
    if log.plant is not None:
        w.topic("plant", log.plant.time_ns, log.plant.columns)
    noz = log.nozzles
    if noz is not None and "open_mask" in noz:
        sections = noz["sections"] if "sections" in noz else np.full(len(noz), 32)
        w.nozzles(noz.time_ns, noz["open_mask"], sections)
    w.events(log.events)
    w.text_log(
        "events",
        [
            (
                g.time_ns,
                "WARN",
                f"gap: {count(g.missing_ticks, 'tick')} lost ({g.duration_ns * 1e-9:.3f} s)",
            )
            for g in log.quality.gaps
        ],
    )
    doc = report_markdown(
        report,
        title=f"{label}: {Path(log.path).name}",
        metadata=log.metadata,
        warnings=log.quality.warnings,
    )
    rec.log(f"{prefix}report", rr.TextDocument(doc, media_type=rr.MediaType.MARKDOWN), static=True)
    _send_findings(w, log, report)
    _send_pump(w, log, report)


def _send_findings(w: _RunWriter, log: TrialLog, report: Mapping[str, Any]) -> None:
    steps = [s for s in vd.dig(report, "steps") or () if isinstance(s, Mapping)]
    ends = vp.rise_ends(log, steps, report)
    w.lane("findings/steps", vd.step_phases({"steps": steps}, end_s=log.duration_s, rise_ends=ends))
    w.lane("findings/sections", vd.section_lane(report))
    w.lane("findings/limit_cycle", vd.limit_cycle_lane(report, end_s=log.duration_s))
    if (text := vp.chattering_text(report)) is not None:
        w.lane("findings/chattering", [vd.StepPhase(0.0, text)])
    w.lane("findings/data_quality", vp.quality_lane(log))
    state = log.state
    if "voltage_v" in state and len(state) > 1:
        t, hz = vd.switching_rate(state.time_ns, state["voltage_v"])
        w.scalars(
            "findings/u_switching_hz", t, [hz], labels=["switching rate of u (Hz)"],
            colors=[COLORS["u_switching_hz"]], steps=True,
        )  # fmt: skip
    if "pressure_bar" not in state or len(state) < 2:
        return
    band_t, lower, upper = vd.settling_band({"steps": steps}, end_s=log.duration_s)
    if band_t.shape[0]:
        w.scalars(
            "pressure/settling_band_bar", w.ns(band_t), [lower, upper],
            labels=["settling band low (bar)", "settling band high (bar)"],
            colors=[COLORS["settling_band"]] * 2, steps=True,
        )  # fmt: skip
    markers = vd.step_markers(
        {"steps": steps}, time_s=log.seconds(state.time_ns), pressure_bar=state["pressure_bar"],
        rise_ends=ends,
    )  # fmt: skip
    for kind, entity, name, shape in MARKERS:
        pts = [m for m in markers if m.kind == kind]
        if not pts:
            continue
        points = rr.SeriesPoints(
            names=[name], colors=[COLORS[kind]], markers=[cast(Any, shape)], marker_sizes=[6.0]
        )
        w.style(f"pressure/{entity}", points)
        w.rec.send_columns(
            w.path(f"pressure/{entity}"),
            indexes=_times(w.ns([m.time_s for m in pts]), w.origin_ns),
            columns=rr.Scalars.columns(scalars=np.array([m.pressure_bar for m in pts])),
        )


def _send_pump(w: _RunWriter, log: TrialLog, report: Mapping[str, Any]) -> None:
    t_s, f_hz = vp.pump_tracking(report)
    if t_s.shape[0]:
        w.scalars(
            "pump/fundamental_hz", w.ns(t_s), [f_hz], labels=["pump fundamental (Hz)"],
            colors=[COLORS["psd"]],
        )  # fmt: skip
    pv = vp.pump_view(log.state, report)
    if pv is None:
        return
    rec, width = w.rec, [pv.bin_width_hz]
    chart = rr.BarChart(pv.psd_db, abscissa=pv.freq_hz, color=COLORS["psd"], widths=width)
    rec.log(w.path("pump/psd/pressure_psd_db"), chart, static=True)
    for mark in pv.harmonics:
        color = HARMONIC_COLORS[(mark.order - 1) % len(HARMONIC_COLORS)]
        chart = rr.BarChart(
            np.array([mark.height_db], dtype=np.float32),
            abscissa=np.array([mark.freq_hz], dtype=np.float32),
            color=color,
            widths=[2 * pv.bin_width_hz],
        )
        rec.log(w.path(f"pump/psd/{mark.entity}"), chart, static=True)
    if pv.sg_time_ns.shape[0] == 0:
        return
    top_hz = float(pv.sg_freq_hz[-1])
    rec.log(
        w.path("pump/spectrogram_db"),
        rr.Tensor(pv.sg_db[::-1], dim_names=[f"frequency_{top_hz:.0f}_to_0_hz", "time_window"]),
        static=True,
    )
    # BarChart has no column form that send_columns takes: one rr.log per spectrum.
    for j in pv.cursor_columns.tolist():
        t = int(pv.sg_time_ns[j])
        rec.set_time(TRIAL_TIME, duration=np.timedelta64(t - w.origin_ns, "ns"))
        rec.set_time(LOG_TIME, timestamp=np.datetime64(t, "ns"))
        chart = rr.BarChart(pv.sg_db[:, j], abscissa=pv.sg_freq_hz, color=COLORS["psd"])
        rec.log(w.path("pump/psd_at_cursor_db"), chart)
    rec.reset_time()


# ---------------------------------------------------------------------------------------
# Live: `trial record --view` and `trial replay`
# ---------------------------------------------------------------------------------------
class LiveSink:
    """A :class:`trials.source.BlockSink` that streams blocks to a viewer as they come.

    Blocks are held and sent together once ``batch_s`` of wall time has passed since
    the last send (50–100 ms keeps the view fluid at a fraction of the cost of a call
    per sample). By default the rerun side runs in a child process
    (:mod:`pipeline._viewer_child`, POSIX only), so that the recorder keeps its CPU;
    ``in_process`` keeps it here. ``spawn`` shows the blocks in the viewer on
    ``viewer_port``, started here (before any block, so that a viewer that cannot start
    is an error before the recording begins) when none answers there; the child then
    finds it running. ``origin_ns`` is the zero of ``trial_time`` (default:
    the first state sample seen); ``clock`` is the wall clock (for tests). Raises
    :class:`TrialError` for outputs that cannot work; a viewer that fails later raises
    from ``on_block``/``close``.
    """

    def __init__(
        self,
        *,
        metadata: Mapping[str, str],
        spawn: bool = False,
        connect: str | None = None,
        rrd: str | Path | None = None,
        viewer_port: int = DEFAULT_VIEWER_PORT,
        batch_s: float = 0.075,
        origin_ns: int | None = None,
        name: str | None = None,
        clock: Callable[[], float] = time.monotonic,
        in_process: bool = False,
    ) -> None:
        self._batch_s = batch_s
        self._clock = clock
        self._origin_ns = origin_ns
        self._closed = False
        self._child: ChildSink | None = None
        if not in_process and child_supported():
            check_outputs(rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)
            if spawn:
                url = start_viewer(viewer_port)
                if connect is None:  # the child connects: asking a viewer again is slow
                    spawn, connect = False, url
            kwargs = {
                "metadata": {str(k): str(v) for k, v in metadata.items()},
                "spawn": spawn,
                "connect": connect,
                "rrd": None if rrd is None else str(rrd),
                "viewer_port": viewer_port,
                "origin_ns": origin_ns,
                "name": name,
            }
            self._child = ChildSink(kwargs, batch_s=batch_s, clock=clock)
            return
        plant = metadata.get("source") == "sim"  # only the simulator logs /sprayer/plant
        self._rec = _open_stream(
            name=name or str(metadata.get("plan") or "live"),
            rrd=rrd,
            spawn=spawn,
            connect=connect,
            viewer_port=viewer_port,
            blueprint=blueprint_for([""], plant=[plant], analysis=False),
        )
        if metadata:
            any_values = cast(Any, rr.AnyValues)  # its **kwargs are typed as the first arg
            props = any_values(**{str(k): str(v) for k, v in metadata.items()})
            self._rec.send_property("trial", props)
        self._pending: list[Block] = []
        self._last_send = clock()
        self._writer: _RunWriter | None = None
        self._rows = 0

    @property
    def state_rows(self) -> int:
        """Rows of /sprayer/state sent so far."""
        return self._child.state_rows if self._child is not None else self._rows

    def on_block(self, block: Block) -> None:
        if self._child is not None:
            self._child.on_block(block)
            return
        self._pending.append(block)
        if self._clock() - self._last_send >= self._batch_s:
            self._send()

    def _send(self) -> None:
        blocks, self._pending = self._pending, []
        self._last_send = self._clock()
        if not blocks:
            return
        state = gather([b.state for b in blocks])
        if self._writer is None:
            if self._origin_ns is None and state.shape[0] == 0:
                self._pending = blocks  # nothing to anchor trial_time to yet
                return
            origin = self._origin_ns if self._origin_ns is not None else int(state["time_ns"][0])
            self._writer = _RunWriter(self._rec, prefix="", origin_ns=origin)
        w = self._writer
        w.topic("state", state["time_ns"], fields(state))
        self._rows += int(state.shape[0])
        plant = gather([b.plant for b in blocks])
        w.topic("plant", plant["time_ns"], fields(plant))
        noz = gather([b.nozzles for b in blocks])
        w.nozzles(noz["time_ns"], noz["open_mask"], noz["sections"])
        w.events([LoggedEvent(e.time_ns, e.kind, e.detail) for b in blocks for e in b.events])

    def close(self) -> None:
        """Send what is held and close the recording (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._child is not None:
            self._child.close()
            return
        try:
            self._send()
        finally:
            _close_stream(self._rec)
