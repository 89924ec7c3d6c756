"""The default blueprint of every recording, declared as data (views, signals, tabs).

Paths in the view specs are relative to a run's prefix (none for one run,
``runs/<label>/`` for several side by side). The vocabulary (:class:`ViewSpec`,
:class:`Signal`, the colours) is in :mod:`pipeline.viewer._layout`, which imports no rerun.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, Final, cast

import rerun as rr
import rerun.blueprint as rrb
from rerun.blueprint.encodings import ComponentSourceKind, VisualizerComponentMapping

from pipeline.viewer._layout import COLORS, Signal, ViewKind, ViewSpec

__all__ = [
    "APP_ID",
    "LOG_TIME",
    "PLANT_VIEWS",
    "TIME_VIEWS",
    "TOPIC_ENTITIES",
    "TRIAL_TIME",
    "blueprint_for",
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
