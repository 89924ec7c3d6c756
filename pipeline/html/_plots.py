"""The Bokeh figures of the HTML report, drawn from the plain records of ``_model``.

Nothing here reads a report or computes a metric. Long series go through
:class:`Binder`, which gives a plot its overview data and registers the packed full data
and the x-range callback that swaps them (``_zoom.js``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Final

import numpy as np
from bokeh.models import (
    ColumnDataSource,
    CustomJS,
    FactorRange,
    HoverTool,
    LinearColorMapper,
    Range1d,
)
from bokeh.models.annotations import ColorBar, Span
from bokeh.palettes import Category10_10, Viridis256
from bokeh.plotting import figure

from pipeline.html._model import (
    MAX_STEP_PLOTS,
    MAX_STEP_VIEW_S,
    PRE_STEP_S,
    ComparePage,
    Trace,
    TrialPage,
)
from pipeline.html._series import (
    FULL_POINTS,
    OVERVIEW_POINTS,
    TIME_QUANTUM_S,
    VALUE_QUANTUM,
    Packed,
    overview_indices,
    pack,
)

__all__ = ["Binder", "compare_figures", "page_figure", "trial_figures"]

PRESSURE_COLOUR: Final = "#1f77b4"
SETPOINT_COLOUR: Final = "#d62728"
MARKER_COLOURS: Final = {"reaction": "#ff7f0e", "rise end": "#2ca02c", "settled": "#9467bd"}
_TOOLS: Final = "xpan,xwheel_zoom,box_zoom,reset,save"
#: Beyond this many samples (about 17 min at 1 kHz) only the pressure keeps every sample
#: in the page; the voltage and angles zoom into a MinMaxLTTB level of 1 in THIN_FACTOR,
#: which keeps a one-hour log under 15 MB (each noisy column costs ~1.6 B a sample).
FULL_SAMPLES_MAX: Final = 1_000_000
THIN_FACTOR: Final = 10


@dataclass
class Binder:
    """The packed columns of a page and which plot source shows which of them.

    Columns are packed once by key: every trace given to one binder is a column of the
    log's ``/sprayer/state``, so they share one time column ``t``.
    """

    packed: dict[str, Packed] = field(default_factory=dict)
    bindings: list[dict[str, Any]] = field(default_factory=list)

    def column(self, key: str, values: np.ndarray, quantum: float) -> str:
        if key not in self.packed:
            self.packed[key] = pack(values, quantum=quantum)
        return key

    def source(
        self,
        name: str,
        time: Trace,
        traces: dict[str, Trace],
        x_range: Range1d,
        *,
        window_s: tuple[float, float] | None = None,
        thin: bool = False,
    ) -> ColumnDataSource:
        """A source with the overview (or, for ``window_s``, the samples of that window
        thinned out) that turns to the full data when its range is zoomed in; with
        ``thin``, a long log's zoom shows a MinMaxLTTB level of 1 in :data:`THIN_FACTOR`
        samples instead (see :data:`FULL_SAMPLES_MAX`)."""
        t = time.time_s
        cols = {k: tr.values for k, tr in traces.items()}
        zoom_t, zoom_cols, suffix = t, cols, ""
        if thin and t.shape[0] > FULL_SAMPLES_MAX:
            keep = overview_indices(t, list(cols.values()), t.shape[0] // THIN_FACTOR)
            zoom_t, suffix = t[keep], f"@{name}"
            zoom_cols = {k: v[keep] for k, v in cols.items()}
        if window_s is None:
            idx = overview_indices(t, list(cols.values()), OVERVIEW_POINTS)
        else:
            a, b = np.searchsorted(t, window_s)
            idx = np.arange(a, b)[:: max(1, (b - a) // 200)]
        data: dict[str, Any] = {"x": t[idx]}
        data.update({k: v[idx].astype(np.float32) for k, v in cols.items()})
        source = ColumnDataSource(data, name=name)
        spec = {
            "time": self.column("t" + suffix, zoom_t, TIME_QUANTUM_S),
            "columns": {
                k: self.column(tr.name + suffix, zoom_cols[k], VALUE_QUANTUM)
                for k, tr in traces.items()
            },
            "duration_s": float(t[-1] - t[0]) if t.shape[0] > 1 else 1.0,
            "thinned": bool(suffix),
            "full_points": FULL_POINTS,
        }
        assert x_range.name is not None
        self.bindings.append(
            {"source": name, "range": x_range.name, "spec": spec, "at_start": window_s is not None}
        )
        code = "window.trialZoom(source, xr, spec);"
        callback = CustomJS(args={"source": source, "xr": x_range, "spec": spec}, code=code)
        x_range.js_on_change("start", callback)
        x_range.js_on_change("end", callback)
        return source


def _thinned(trace: Trace) -> str:
    if trace.time_s.shape[0] <= FULL_SAMPLES_MAX:
        return ""
    return f" (zoomed in: 1 sample in {THIN_FACTOR}, extremes kept)"


def page_figure(
    title: str, x_label: str, y_label: str, *, tools: str, active_scroll: str, **kw: Any
) -> Any:
    """A figure in the style of every page (full width, canvas, a toolbar that hides);
    ``kw`` goes to :func:`bokeh.plotting.figure`."""
    p = figure(
        title=title,
        sizing_mode="stretch_width",
        tools=tools,
        active_scroll=active_scroll,
        output_backend="canvas",
        **kw,
    )
    p.xaxis.axis_label = x_label
    p.yaxis.axis_label = y_label
    p.toolbar.autohide = True
    return p


def _figure(title: str, x_range: Range1d | None, y_label: str, **kw: Any) -> Any:
    # Plots over the log's time zoom and pan in time only.
    if x_range is not None:
        kw["x_range"] = x_range
    x_label = kw.pop("x_label", "time (s from the log start)")
    kw.setdefault("height", 280)
    return page_figure(title, x_label, y_label, tools=_TOOLS, active_scroll="xwheel_zoom", **kw)


def _hover(p: Any, renderer: Any, rows: list[tuple[str, str]]) -> None:
    p.add_tools(HoverTool(renderers=[renderer], tooltips=rows, mode="vline"))


def _setpoint_source(page: TrialPage) -> ColumnDataSource:
    sp = page.setpoint
    v = sp.values
    keep = np.flatnonzero(np.concatenate(([True], v[1:] != v[:-1])))
    keep = np.unique(np.concatenate((keep, [v.shape[0] - 1])))
    return ColumnDataSource({"x": sp.time_s[keep], "y": v[keep]})


def _pressure_axes(
    p: Any, page: TrialPage, src: ColumnDataSource, setpoint: ColumnDataSource, *, legend: bool
) -> None:
    """The pressure line, the set point, the settling bands and the step markers: one
    glyph each (not one annotation a step: a long log has hundreds of steps)."""
    label = {"legend_label": "pressure"} if legend else {}
    line = p.line("x", "y", source=src, color=PRESSURE_COLOUR, **label)
    label = {"legend_label": "set point"} if legend else {}
    p.step("x", "y", source=setpoint, mode="after", color=SETPOINT_COLOUR, line_dash="dashed",
           **label)  # fmt: skip
    _hover(p, line, [("t", "@x{0.000} s"), ("pressure", "@y{0.0000} bar")])
    # the settling stage's band: band_bar about its centre (y∞, or the set point)
    banded = [
        (s, s.band_centre_bar, s.band_bar)
        for s in page.steps
        if s.band_bar is not None and s.band_centre_bar is not None
    ]
    if banded:
        bands = ColumnDataSource(
            {
                "left": [s.time_s for s, _c, _b in banded],
                "right": [s.end_s for s, _c, _b in banded],
                "bottom": [c - b for _s, c, b in banded],
                "top": [c + b for _s, c, b in banded],
            }
        )
        p.quad(source=bands, fill_color="green", fill_alpha=0.15, line_alpha=0)
    _markers(p, page, legend=legend)


def _pressure_plot(
    page: TrialPage, binder: Binder, x_range: Range1d, setpoint: ColumnDataSource
) -> Any:
    p = _figure("Pressure and set point, whole log", x_range, "pressure (bar)", height=360)
    src = binder.source("pressure_source", page.pressure, {"y": page.pressure}, x_range)
    if page.cycles:
        y = page.pressure.values
        lo, hi = float(np.nanmin(y)), float(np.nanmax(y))
        boxes = ColumnDataSource(
            {
                "left": [c.start_s for c in page.cycles],
                "right": [c.end_s for c in page.cycles],
                "colour": ["red" if c.sustained else "grey" for c in page.cycles],
                "label": [c.label for c in page.cycles],
            }
        )
        r = p.quad(source=boxes, bottom=lo, top=hi, fill_color="colour", fill_alpha=0.08,
                   line_alpha=0)  # fmt: skip
        p.add_tools(HoverTool(renderers=[r], tooltips=[("", "@label")]))
    _pressure_axes(p, page, src, setpoint, legend=True)
    p.legend.location = "top_left"
    p.legend.click_policy = "hide"
    return p


def _markers(p: Any, page: TrialPage, *, legend: bool) -> None:
    rows = [
        (getattr(s, attr), kind)
        for s in page.steps
        for kind, attr in (
            ("reaction", "reaction_s"),
            ("rise end", "rise_end_s"),
            ("settled", "settled_s"),
        )
        if getattr(s, attr) is not None
    ]
    if not rows:
        return
    xs = [x for x, _k in rows]
    ys = np.interp(xs, page.pressure.time_s, np.nan_to_num(page.pressure.values))
    kinds = [k for _x, k in rows]
    src = ColumnDataSource(
        {"x": xs, "y": ys, "kind": kinds, "colour": [MARKER_COLOURS[k] for k in kinds]}
    )
    kw = {"legend_group": "kind"} if legend else {}
    r = p.scatter("x", "y", source=src, size=9, marker="diamond", color="colour", **kw)
    tips = [("", "@kind"), ("t", "@x{0.000} s"), ("pressure", "@y{0.000} bar")]
    p.add_tools(HoverTool(renderers=[r], tooltips=tips))


def _step_plots(page: TrialPage, binder: Binder, setpoint: ColumnDataSource) -> list[Any]:
    out = []
    for s in page.steps[:MAX_STEP_PLOTS]:
        lo = s.time_s - PRE_STEP_S
        hi = min(s.end_s, s.time_s + MAX_STEP_VIEW_S)
        xr = Range1d(start=lo, end=hi, name=f"step_range_{s.number}")
        settled = {True: "settled", False: "not settled", None: "not analysed"}[s.settled]
        title = f"Step {s.number}: {s.from_bar:.2f} → {s.to_bar:.2f} bar ({settled})"
        p = _figure(title, xr, "pressure (bar)", height=240)
        src = binder.source(
            f"step_source_{s.number}", page.pressure, {"y": page.pressure}, xr, window_s=(lo, hi)
        )
        _pressure_axes(p, page, src, setpoint, legend=False)
        out.append(p)
    return out


def _voltage_plots(page: TrialPage, binder: Binder, x_range: Range1d) -> list[Any]:
    out = []
    if page.voltage is not None:
        p = _figure("Valve voltage u" + _thinned(page.voltage), x_range, "voltage (V)", height=240)
        src = binder.source("voltage_source", page.voltage, {"y": page.voltage}, x_range, thin=True)
        r = p.line("x", "y", source=src, color="#555555")
        _hover(p, r, [("t", "@x{0.000} s"), ("u", "@y{0.000} V")])
        out.append(p)
    if page.switching is not None and page.switching.time_s.shape[0]:
        p = _figure("Switching rate of u (0.5 s windows)", x_range, "switching (Hz)", height=200)
        r = p.step(
            "x",
            "y",
            mode="after",
            color="#8c564b",
            source=ColumnDataSource({"x": page.switching.time_s, "y": page.switching.values}),
        )
        _hover(p, r, [("t", "@x{0.0} s"), ("switching", "@y{0.0} Hz")])
        out.append(p)
    return out


def _angle_plot(page: TrialPage, binder: Binder, x_range: Range1d) -> Any | None:
    traces = {k: v for k, v in (("est", page.angle_est), ("meas", page.angle_meas)) if v}
    if not traces:
        return None
    delay = "" if page.delay_s is None else f" (closed-loop lag {page.delay_s:.3f} s)"
    p = _figure(
        f"Valve angle: estimated x̂1 and measured through the pressure{delay}"
        + _thinned(next(iter(traces.values()))),
        x_range,
        "angle (deg)",
        height=260,
    )
    time = next(iter(traces.values()))
    src = binder.source("angle_source", time, traces, x_range, thin=True)
    colours = {"est": "#17becf", "meas": "#bcbd22"}
    labels = {"est": "estimated", "meas": "measured"}
    for k in traces:
        r = p.line("x", k, source=src, color=colours[k], legend_label=labels[k])
        _hover(p, r, [("t", "@x{0.000} s"), (labels[k], f"@{k}{{0.000}} deg")])
    p.legend.location = "top_left"
    return p


def _spectrum_plot(page: TrialPage) -> Any | None:
    sp = page.spectrum
    if sp is None:
        return None
    keep = sp.psd_bar2_per_hz > 0
    p = _figure(
        "Pressure spectrum (Welch PSD) with the pump harmonics",
        None,
        "PSD (bar²/Hz)",
        height=300,
        y_axis_type="log",
    )
    p.xaxis.axis_label = "frequency (Hz)"
    r = p.line(sp.freq_hz[keep], sp.psd_bar2_per_hz[keep], color=PRESSURE_COLOUR)
    _hover(p, r, [("f", "@x{0.00} Hz"), ("PSD", "@y{0.000e} bar²/Hz")])
    for _order, f, _amp in sp.lines:
        p.add_layout(Span(location=f, dimension="height", line_color="orange", line_dash="dotted"))
    if sp.lines:
        lines = ColumnDataSource(
            {
                "x": [f for _o, f, _a in sp.lines],
                "y": [
                    float(np.interp(f, sp.freq_hz, sp.psd_bar2_per_hz)) for _o, f, _a in sp.lines
                ],
                "order": [o for o, _f, _a in sp.lines],
                "amp": [a for _o, _f, a in sp.lines],
            }
        )
        r = p.scatter("x", "y", source=lines, size=8, color="orange", legend_label="pump lines")
        p.add_tools(
            HoverTool(
                renderers=[r],
                tooltips=[
                    ("order", "@order"),
                    ("f", "@x{0.00} Hz"),
                    ("amplitude", "@amp{0.0000} bar"),
                ],
            )
        )
    return p


def _spectrogram_plot(page: TrialPage, x_range: Range1d) -> Any | None:
    if page.spectrogram is None:
        return None
    t, f, psd = page.spectrogram
    if t.shape[0] < 2 or f.shape[0] < 2:
        return None
    db = (10 * np.log10(np.maximum(psd, 1e-14))).astype(np.float32)
    lo, hi = float(np.percentile(db, 5)), float(np.percentile(db, 99.9))
    mapper = LinearColorMapper(palette=Viridis256, low=lo, high=hi)
    p = _figure("Pressure spectrogram", x_range, "frequency (Hz)", height=280)
    dt = float(np.median(np.diff(t)))
    p.image(
        image=[db],
        x=float(t[0]) - dt / 2,
        y=float(f[0]),
        dw=float(t[-1] - t[0]) + dt,
        dh=float(f[-1] - f[0]),
        color_mapper=mapper,
    )
    p.add_layout(ColorBar(color_mapper=mapper, title="dB bar²/Hz"), "right")
    return p


def _design_plot(page: TrialPage) -> Any | None:
    if not page.design or page.design_e is None:
        return None
    names = [n for n, _v in page.design]
    p = figure(
        title="Design check: E against the stability bounds",
        y_range=FactorRange(factors=names[::-1]),
        x_range=Range1d(start=0, end=1.1 * max(page.design_e, *(v for _n, v in page.design))),
        height=40 * len(names) + 80,
        sizing_mode="stretch_width",
        tools="save",
    )
    values = [v for _n, v in page.design]
    colour = ["#2ca02c" if v > page.design_e else "#d62728" for v in values]
    src = ColumnDataSource({"y": names, "right": values, "color": colour})
    r = p.hbar(y="y", right="right", height=0.6, source=src, color="color")
    p.add_layout(Span(location=page.design_e, dimension="height", line_color="black", line_width=2))
    p.add_tools(HoverTool(renderers=[r], tooltips=[("bound", "@y"), ("E <", "@right{0.000}")]))
    p.xaxis.axis_label = f"gain E (the log's E = {page.design_e:g}: black line)"
    return p


def trial_figures(page: TrialPage, binder: Binder) -> dict[str, Any]:
    """The figures of ``page`` by the slot of the page they go to."""
    t = page.pressure.time_s
    end = float(t[-1]) if t.shape[0] > 1 else 1.0
    x_range = Range1d(start=float(t[0]), end=end, name="main_x_range")
    x_range.bounds = "auto"
    setpoint = _setpoint_source(page)
    out: dict[str, Any] = {"pressure": _pressure_plot(page, binder, x_range, setpoint)}
    for k, p in enumerate(_step_plots(page, binder, setpoint)):
        out[f"step{k}"] = p
    for k, p in enumerate(_voltage_plots(page, binder, x_range)):
        out[f"voltage{k}"] = p
    extra = {
        "angle": _angle_plot(page, binder, x_range),
        "spectrum": _spectrum_plot(page),
        "spectrogram": _spectrogram_plot(page, x_range),
        "design": _design_plot(page),
    }
    out.update({k: v for k, v in extra.items() if v is not None})
    return out


def compare_figures(page: ComparePage) -> dict[str, Any]:
    """One figure per step number: every log's pressure from that step's onset."""
    out: dict[str, Any] = {}
    for number, label, per_log in page.steps:
        p = _figure(f"Step {number}: {label}", None, "pressure (bar)", height=300)
        p.xaxis.axis_label = "time from the step's onset (s)"
        for k, (name, xy) in enumerate(zip(page.names, per_log, strict=True)):
            if xy is None or xy[0].shape[0] == 0:
                continue
            rel, y = xy
            idx = overview_indices(rel, [y], OVERVIEW_POINTS // 2)
            r = p.line(
                rel[idx], y[idx].astype(np.float32), legend_label=name, color=Category10_10[k % 10]
            )
            _hover(p, r, [("log", name), ("t", "@x{0.000} s"), ("pressure", "@y{0.0000} bar")])
        p.legend.location = "bottom_right"
        p.legend.click_policy = "hide"
        out[f"step{number}"] = p
    return out
