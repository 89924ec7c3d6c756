"""Sending to Rerun: the recording streams, a run's entities, and analyses (show_analysis).

Every recording is an explicit ``rr.RecordingStream`` (never the global one) that ships
the default blueprint of :mod:`pipeline.viewer._blueprint`. Series go column-wise: the
topics as arrow record batches (``send_record_batch``) of at most :data:`BATCH_ROWS`
rows each, in time order; everything else with ``send_columns``.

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
import urllib.parse
import uuid
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any, Final, Literal, cast

import numpy as np
import pyarrow as pa
import rerun as rr

from pipeline.log import LoggedEvent, TrialLog
from pipeline.report import Report
from pipeline.viewer import _data as vd
from pipeline.viewer import _pump as vp
from pipeline.viewer._blueprint import (
    APP_ID,
    LOG_TIME,
    TOPIC_ENTITIES,
    TRIAL_TIME,
    blueprint_for,
)
from pipeline.viewer._layout import COLORS, HARMONIC_COLORS, MARKERS, run_labels
from pipeline.viewer._markdown import report_markdown
from pipeline.viewer._spawn import DEFAULT_VIEWER_PORT, check_startable, start_viewer
from trials.errors import OutputWriteError, TrialError
from trials.wording import count

__all__ = ["BATCH_ROWS", "check_outputs", "show_analysis", "show_runs"]

#: Rows of a topic in one send, so one chunk in the .rrd: Rerun's own chunk size
#: (``RERUN_CHUNK_MAX_ROWS``). A chunk of more rows compresses far worse: one hour sent
#: as one chunk a topic made an .rrd 1.3x its MCAP, chunks of 4096 rows 0.9x
#: (bench/bench_viewer_rrd.py). Bounded sends also keep rerun's copy of the log small.
BATCH_ROWS: Final = 4096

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
    if spawn:  # the viewer is started here, not by rr.spawn (see pipeline.viewer._spawn)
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
        entity = "/" + self.path(TOPIC_ENTITIES[topic])
        sent = {
            f"{entity}:{topic}:{name}": values  # entity:component, read by rerun
            for name, values in columns.items()
            if name not in ("tick", "time_ns") and np.asarray(values).dtype.kind in "fiu"
        }
        if not sent:
            return
        # Sliced in time: each slice is copied (a field of a structured array is strided)
        # and handed to rerun while the next waits, so no whole-log copy is ever held.
        for start in range(0, time_ns.shape[0], BATCH_ROWS):
            rows = slice(start, start + BATCH_ROWS)
            t = np.ascontiguousarray(time_ns[rows], dtype=np.int64)
            arrays = [_arrow(t - self.origin_ns, _DURATION_NS), _arrow(t, _TIMESTAMP_NS)]
            for values in sent.values():
                part = np.ascontiguousarray(values[rows], dtype=np.float64)
                arrays.append(_arrow(part, pa.float64()))
            # An arrow record batch, not send_columns with a DynamicArchetype: half the
            # Python cost, which matters at 13 sends a second in a live view.
            batch = pa.RecordBatch.from_arrays(arrays, names=[TRIAL_TIME, LOG_TIME, *sent])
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
    report: Report | None,
    *,
    rrd: str | Path | None = None,
    spawn: bool = False,
    connect: str | None = None,
    viewer_port: int = DEFAULT_VIEWER_PORT,
) -> None:
    """Send a log with its analysis report to an .rrd file and/or a viewer.

    ``report`` is the analysis of ``log`` (``None``: the log alone); the viewer draws the
    stages' own results and computes none. ``spawn`` shows it in the viewer on ``viewer_port``
    (started when none answers there). Raises :class:`TrialError` when no output is
    given or one cannot be opened.
    """
    show_runs([(log, report)], rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)


def show_runs(
    runs: Sequence[tuple[TrialLog, Report | None]],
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
            _send_run(rec, log, report, prefix=prefix, label=label)
    finally:
        _close_stream(rec)


def _send_run(
    rec: rr.RecordingStream, log: TrialLog, report: Report | None, *, prefix: str, label: str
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
    _send_pump(w, report)


def _send_findings(w: _RunWriter, log: TrialLog, report: Report | None) -> None:
    w.lane("findings/steps", vd.step_phases(report, end_s=log.duration_s))
    w.lane("findings/sections", vd.section_lane(report))
    w.lane("findings/limit_cycle", vd.limit_cycle_lane(report, end_s=log.duration_s))
    if (text := vp.chattering_text(report)) is not None:
        w.lane("findings/chattering", [vd.StepPhase(0.0, text)])
    w.lane("findings/data_quality", vp.quality_lane(log))
    state = log.state
    rate = None if report is None or report.chattering is None else report.chattering.switching_rate
    if rate is not None and rate.time_s.shape[0]:
        w.scalars(
            "findings/u_switching_hz", w.ns(rate.time_s), [rate.rate_hz],
            labels=["switching rate of u (Hz)"], colors=[COLORS["u_switching_hz"]], steps=True,
        )  # fmt: skip
    if "pressure_bar" not in state or len(state) < 2:
        return
    band_t, lower, upper = vd.settling_band(report, end_s=log.duration_s)
    if band_t.shape[0]:
        w.scalars(
            "pressure/settling_band_bar", w.ns(band_t), [lower, upper],
            labels=["settling band low (bar)", "settling band high (bar)"],
            colors=[COLORS["settling_band"]] * 2, steps=True,
        )  # fmt: skip
    markers = vd.step_markers(
        report, time_s=log.seconds(state.time_ns), pressure_bar=state["pressure_bar"]
    )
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


def _send_pump(w: _RunWriter, report: Report | None) -> None:
    t_s, f_hz = vp.pump_tracking(report)
    if t_s.shape[0]:
        w.scalars(
            "pump/fundamental_hz", w.ns(t_s), [f_hz], labels=["pump fundamental (Hz)"],
            colors=[COLORS["psd"]],
        )  # fmt: skip
    pv = vp.pump_view(report)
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
    if pv.sg_time_s.shape[0] == 0:
        return
    top_hz = float(pv.sg_freq_hz[-1])
    rec.log(
        w.path("pump/spectrogram_db"),
        rr.Tensor(pv.sg_db[::-1], dim_names=[f"frequency_{top_hz:.0f}_to_0_hz", "time_window"]),
        static=True,
    )
    # BarChart has no column form that send_columns takes: one rr.log per spectrum.
    sg_time_ns = w.ns(pv.sg_time_s)
    for j in pv.cursor_columns.tolist():
        t = int(sg_time_ns[j])
        rec.set_time(TRIAL_TIME, duration=np.timedelta64(t - w.origin_ns, "ns"))
        rec.set_time(LOG_TIME, timestamp=np.datetime64(t, "ns"))
        chart = rr.BarChart(pv.sg_db[:, j], abscissa=pv.sg_freq_hz, color=COLORS["psd"])
        rec.log(w.path("pump/psd_at_cursor_db"), chart)
    rec.reset_time()
