"""What the HTML report draws, read from a :class:`Report` and its :class:`TrialLog`.

This is the ONE module of the renderer that reads the report's content (today
``Report.results``, a mapping of stage result objects): the typed ``Report`` redesign
changes this file and nothing else in ``pipeline/html``. Everything below it
(``_plots``, ``_page``) draws the plain records built here and computes nothing.

Numbers are never recomputed: metrics come from the stage result objects, series from
the log's columns. Three series the report does not carry are derived here, each with
the function that already computes it elsewhere (for the redesign: the report should
carry them):

- the pressure PSD: :func:`pipeline.stages._spectral.welch_segments` with the pump
  stage's own resolution and excerpt length (``PumpHarmonics.params``);
- the spectrogram and the switching rate over time: the viewer's
  :func:`pipeline._viewer_data.pressure_spectrogram` and ``switching_rate``;
- the end of each step's rise (the report has the rise *duration*):
  :func:`pipeline._viewer_data.rise_end`, as the viewer marks it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from pipeline._viewer_data import pressure_spectrogram, rise_end, switching_rate
from pipeline.log import TrialLog
from pipeline.report import Report
from pipeline.report_table import compare_rows
from pipeline.stages._check import Check
from pipeline.stages._spectral import excerpt, segments_of, welch_segments
from trials.wording import amount

__all__ = [
    "ComparePage",
    "CycleBox",
    "Metric",
    "Section",
    "Spectrum",
    "StepView",
    "Trace",
    "TrialPage",
    "compare_page",
    "trial_page",
]

#: Where the definitions live (docs/analysis.md, relative to the repository).
DOCS: Final = "docs/analysis.md"
#: At most this many per-step zoom plots (a one-hour log has hundreds of steps).
MAX_STEP_PLOTS: Final = 12
#: Seconds drawn before each step's onset in the zoomed step plots.
PRE_STEP_S: Final = 0.5
#: Longest stretch after an onset the zoomed step and compare plots show.
MAX_STEP_VIEW_S: Final = 8.0


@dataclass(frozen=True)
class Trace:
    """One logged column over time: ``time_s`` (s from the log start) and ``values``."""

    name: str
    unit: str
    time_s: np.ndarray
    values: np.ndarray


@dataclass(frozen=True)
class Metric:
    """A number of a section: label, formatted value, its definition."""

    label: str
    value: str
    definition: str = ""


@dataclass(frozen=True)
class Section:
    """One stage's part of the page; ``anchor`` is the heading in docs/analysis.md."""

    key: str
    title: str
    anchor: str
    metrics: tuple[Metric, ...]
    note: str = ""


@dataclass(frozen=True)
class StepView:
    """A step with its markers as absolute times (s from the log start); None: unknown."""

    number: int
    time_s: float
    end_s: float
    from_bar: float
    to_bar: float
    band_bar: float | None
    reaction_s: float | None
    rise_end_s: float | None
    settled_s: float | None
    settled: bool | None


@dataclass(frozen=True)
class Spectrum:
    """The pressure PSD with the pump lines found (order, Hz, amplitude in bar)."""

    freq_hz: np.ndarray
    psd_bar2_per_hz: np.ndarray
    lines: tuple[tuple[int, float, float], ...]


@dataclass(frozen=True)
class CycleBox:
    """The steady part of a step window where a limit cycle was looked for."""

    start_s: float
    end_s: float
    sustained: bool
    label: str


@dataclass(frozen=True)
class TrialPage:
    """Everything the single-trial page shows."""

    title: str
    identity: tuple[tuple[str, str], ...]
    checks: tuple[Check, ...]
    sections: tuple[Section, ...]
    pressure: Trace
    setpoint: Trace
    voltage: Trace | None
    angle_est: Trace | None
    angle_meas: Trace | None
    switching: Trace | None
    steps: tuple[StepView, ...]
    spectrum: Spectrum | None
    spectrogram: tuple[np.ndarray, np.ndarray, np.ndarray] | None  # t_s, f_hz, psd[f, t]
    cycles: tuple[CycleBox, ...]
    design: tuple[tuple[str, float], ...]  # (bound name, E bound); E itself is design_e
    design_e: float | None
    delay_s: float | None
    warnings: tuple[str, ...]


def _fmt(value: Any, unit: str = "", digits: int = 3) -> str:
    if value is None:
        return "—"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return amount(value, unit, digits) if math.isfinite(value) else "—"
    return f"{value} {unit}".strip()


def _trace(log: TrialLog, name: str, unit: str) -> Trace | None:
    if name not in log.state:
        return None
    values = np.asarray(log.state[name], dtype=np.float64)
    if not np.isfinite(values).any():
        return None  # not logged by this controller (NaN throughout)
    return Trace(name, unit, log.seconds(log.state.time_ns), values)


#: Metadata keys that are a controller's gains (SMC, then PID), in the order shown.
_GAINS: Final = (
    "E",
    "a",
    "h_hat_s",
    "kp_v_per_bar",
    "ki_v_per_bar_s",
    "kd_v_s_per_bar",
    "inner_kp_v_per_deg",
)


def _identity(log: TrialLog, report: Report) -> tuple[tuple[str, str], ...]:
    meta = report.metadata
    gains = ", ".join(f"{k} = {meta[k]}" for k in _GAINS if meta.get(k))
    plant = meta.get("plant", "—")
    extra = [f"{meta['delay_model']} delay model"] if meta.get("delay_model") else []
    extra += [f"pump {meta['pump_rpm']} rpm"] if meta.get("pump_rpm") else []
    summary = report.log
    software = (
        f"recorded with {meta.get('software_version', '?')}, analysed with "
        f"{report.analysis.get('software_version', '?')}"
    )
    rows = [
        ("log", str(summary.get("path", log.path))),
        ("plan", meta.get("plan", "—")),
        ("source", meta.get("source", "—")),
        ("controller", meta.get("controller", "—")),
        ("gains", gains or "—"),
        ("plant", f"{plant} ({', '.join(extra)})" if extra else plant),
        ("date", meta.get("started_at", "—")),
        ("duration", _fmt(float(summary.get("duration_s") or 0.0), "s")),
        ("finished", _fmt(summary.get("finished"))),
        ("software", software),
    ]
    return tuple(rows)


def _steps(log: TrialLog, report: Report) -> tuple[StepView, ...]:
    windows = report.results.get("steps") or ()
    settling = {m.number: m for m in report.results.get("settling") or ()}
    time_s = log.seconds(log.state.time_ns)
    pressure = np.asarray(log.state["pressure_bar"], dtype=np.float64)
    out: list[StepView] = []
    for w in windows:
        t0 = (w.start_ns - log.start_ns) * 1e-9
        end = (w.end_ns - log.start_ns) * 1e-9
        m = settling.get(w.number)

        def at(duration: float | None, t0: float = t0) -> float | None:
            return None if duration is None else t0 + duration

        rise = None
        if m is not None:
            step = {**m.to_dict(), "end_s": end}
            rise = rise_end(step, time_s=time_s, pressure_bar=pressure, smooth_s=0.02)
        out.append(
            StepView(
                number=w.number,
                time_s=t0,
                end_s=end,
                from_bar=w.from_bar,
                to_bar=w.to_bar,
                band_bar=None if m is None else m.band_bar,
                reaction_s=None if m is None else at(m.reaction_time_s),
                rise_end_s=rise,
                settled_s=None if m is None or not m.settled else at(m.settling_time_s),
                settled=None if m is None else m.settled,
            )
        )
    return tuple(out)


def _sections(report: Report) -> tuple[Section, ...]:
    r = report.results
    out: list[Section] = []
    settling = r.get("settling")
    if settling is not None:
        rows = []
        for m in settling:
            head = f"step {m.number}: {m.from_bar:.2f} → {m.to_bar:.2f} bar at {m.time_s:.3f} s"
            rows.append(
                Metric(
                    head,
                    f"reaction {_fmt(m.reaction_time_s, 's')}, rise {_fmt(m.rise_time_s, 's')}, "
                    f"settling {_fmt(m.settling_time_s, 's')}, overshoot "
                    f"{_fmt(m.overshoot_pct, '%', 2)}, ss error "
                    f"{_fmt(m.steady_state_error_bar, 'bar', 3)}, IAE {_fmt(m.iae_bar_s, 'bar·s')}"
                    + ("" if m.settled is not False else " (not settled)"),
                    m.reason or "",
                )
            )
        out.append(
            Section(
                "settling",
                "Steps and settling",
                "stage-2-settling",
                tuple(rows),
                "reaction: first exit of the pre-step noise band; rise: 10 % → 90 % of the "
                "response; settling: last exit of the 2 % band about the final value "
                "(MATLAB stepinfo); overshoot in % of the response; IAE: ∫|set point − "
                "pressure| dt.",
            )
        )
    if (d := r.get("delay")) is not None:
        out.append(
            Section(
                "delay",
                "Closed-loop lag",
                "stage-3-closed-loop-lag-delay",
                (
                    Metric(
                        "closed-loop lag",
                        _fmt(d.loop_delay_s, "s"),
                        "pooled over directions; not the plant's delay h of Theorem 2",
                    ),
                    Metric("opening", _fmt(d.opening.delay_s, "s"), d.opening.reason or ""),
                    Metric("closing", _fmt(d.closing.delay_s, "s"), d.closing.reason or ""),
                    Metric("quality", _fmt(d.pooled.quality), "peak normalised correlation"),
                    Metric("reference", d.reference, "the angle the measured one is matched to"),
                    Metric("plant truth", _fmt(d.truth_s, "s"), "simulated logs only"),
                ),
                d.reason or "",
            )
        )
    if (p := r.get("pump")) is not None:
        out.append(
            Section(
                "pump",
                "Pump harmonics",
                "pump-harmonics-pump-pipelinestagesharmonicspy",
                (
                    Metric("fundamental", _fmt(p.fundamental_hz, "Hz"), "twice the shaft rate"),
                    Metric("shaft speed", _fmt(p.shaft_rpm, "rpm", 4)),
                    Metric("ripple", _fmt(p.ripple_pp_bar, "bar p-p"), "waveform of the fit"),
                    Metric("THD", _fmt(p.thd), "harmonics 2… over the fundamental"),
                    Metric("line SNR", _fmt(p.line_snr), "line over the local PSD floor"),
                    Metric("origin", str(p.origin or "—"), p.origin_reason),
                ),
                p.reason or "",
            )
        )
    if (c := r.get("chattering")) is not None:
        out.append(
            Section(
                "chattering",
                "Voltage and chattering",
                "chattering-chattering-pipelinestageschatteringpy",
                (
                    Metric("switching", _fmt(c.switching_hz, "Hz"), "sign changes / 2 / s"),
                    Metric("switches", _fmt(c.switches)),
                    Metric("valve oscillation", _fmt(c.valve_oscillation_deg, "deg p-p")),
                    Metric("pressure oscillation", _fmt(c.pressure_oscillation_bar, "bar p-p")),
                    Metric("visible in pressure", _fmt(c.visible_in_pressure)),
                ),
                c.reason,
            )
        )
    if (lc := r.get("limit_cycle")) is not None:
        out.append(
            Section(
                "limit_cycle",
                "Limit cycle",
                "limit-cycle-limit_cycle-pipelinestageslimit_cyclepy",
                (
                    Metric("detected", _fmt(lc.detected)),
                    Metric("frequency", _fmt(lc.frequency_hz, "Hz")),
                    Metric("amplitude", _fmt(lc.amplitude_pp_bar, "bar p-p")),
                    Metric("predicted", _fmt(lc.predicted_hz, "Hz"), "1/(4h), Theorem 2"),
                    Metric("ratio to predicted", _fmt(lc.ratio_to_predicted)),
                ),
                lc.reason,
            )
        )
    if (dc := r.get("design")) is not None:
        out.append(
            Section(
                "design",
                "Design check",
                "design-check-design-pipelinestagesdesignpy",
                (
                    Metric("E", _fmt(dc.E), "the SMC gain"),
                    Metric("h_max", _fmt(dc.h_max_s, "s"), "the designed delay"),
                    Metric("Theorem 1: E <", _fmt(dc.bound_theorem1), "1/h_max"),
                    Metric("Theorem 2: E <", _fmt(dc.bound_theorem2), "π/(2·h_max)"),
                    Metric(
                        "3/2 theorem: E <",
                        _fmt(dc.bound_time_varying_delay),
                        "3/(2·h_max), for a delay varying in [h_min, h_max]",
                    ),
                    Metric("Theorem 4: E <", _fmt(dc.bound_theorem4), dc.theorem4_reason or ""),
                    Metric(
                        "plant delay",
                        "—"
                        if dc.plant_delay is None
                        else f"up {dc.plant_delay.up_s:.3f} s, down {dc.plant_delay.down_s:.3f} s",
                        dc.plant_delay_reason
                        or ("" if dc.plant_delay is None else dc.plant_delay.source),
                    ),
                    Metric("Theorem 2 with it: E <", _fmt(dc.bound_theorem2_plant)),
                    Metric("3/2 theorem with it: E <", _fmt(dc.bound_time_varying_plant)),
                    Metric("closed-loop lag", _fmt(dc.closed_loop_lag_s, "s"), "information only"),
                ),
                dc.reason or "",
            )
        )
    for name, message in report.errors.items():
        out.append(Section(name, f"stage {name}", "", (Metric("error", message),)))
    return tuple(out)


def _spectrum(log: TrialLog, report: Report) -> Spectrum | None:
    pump = report.results.get("pump")
    if pump is None:
        return None
    x = np.asarray(log.state["pressure_bar"], dtype=np.float64)
    rate = log.timebase.rate_hz
    if rate <= 0:
        return None
    nper = round(rate / pump.params.psd_resolution_hz)
    segs = excerpt(
        segments_of(log.timebase, x, min_samples=nper),
        max_samples=int(pump.params.max_spectral_s * rate),
        piece_samples=nper * 4,
    )
    found = welch_segments(x, segs, rate_hz=rate, nperseg=nper)
    if found is None:
        return None
    f, pxx = found[0], found[1]
    keep = f <= min(rate / 2, 4 * pump.params.band_hz[1])
    lines = tuple((h.order, h.freq_hz, h.amplitude_bar) for h in pump.harmonics)
    return Spectrum(f[keep], pxx[keep], lines)


def _cycles(report: Report, steps: Sequence[StepView]) -> tuple[CycleBox, ...]:
    lc = report.results.get("limit_cycle")
    if lc is None:
        return ()
    ends = {round(s.time_s, 6): s.end_s for s in steps}
    out = []
    for w in lc.windows:
        end = ends.get(round(w.time_s, 6), w.time_s + w.steady_s)
        if w.sustained:
            label = f"limit cycle {_fmt(w.frequency_hz, 'Hz')}, {_fmt(w.amplitude_pp_bar, 'bar')}"
        else:
            label = f"no limit cycle ({w.reason or 'not sustained'})"
        out.append(CycleBox(max(w.time_s, end - w.steady_s), end, bool(w.sustained), label))
    return tuple(out)


def _design(report: Report) -> tuple[tuple[tuple[str, float], ...], float | None]:
    dc = report.results.get("design")
    if dc is None or not dc.applies:
        return (), None
    named = (
        ("Theorem 1", dc.bound_theorem1),
        ("Theorem 2", dc.bound_theorem2),
        ("3/2 theorem (varying delay)", dc.bound_time_varying_delay),
        ("Theorem 4", dc.bound_theorem4),
        ("Theorem 2, plant delay", dc.bound_theorem2_plant),
        ("3/2 theorem, plant delay", dc.bound_time_varying_plant),
        ("LMI (31)", dc.lmi31_max_E),
    )
    bars = tuple((k, float(v)) for k, v in named if v is not None and math.isfinite(v))
    return bars, dc.E


def trial_page(log: TrialLog, report: Report) -> TrialPage:
    """The page of one trial: ``log`` and the ``report`` made from it."""
    pressure = _trace(log, "pressure_bar", "bar")
    setpoint = _trace(log, "setpoint_bar", "bar")
    if pressure is None or setpoint is None:
        from trials.errors import LogFormatError

        raise LogFormatError(f"{log.path}: no pressure or set point to draw")
    voltage = _trace(log, "voltage_v", "V")
    switching = None
    if voltage is not None:
        t_ns, hz = switching_rate(log.state.time_ns, voltage.values)
        switching = Trace("switching_hz", "Hz", log.seconds(t_ns), hz)
    spectrogram = None
    sg = pressure_spectrogram(log.state.time_ns, pressure.values, max_hz=100.0, max_windows=1200)
    if sg is not None:
        spectrogram = (log.seconds(sg.time_ns), sg.freq_hz, sg.psd_bar2_per_hz)
    steps = _steps(log, report)
    bars, e = _design(report)
    found = report.results.get("delay")
    return TrialPage(
        title=f"Trial report: {report.metadata.get('plan', log.path)}",
        identity=_identity(log, report),
        checks=tuple(report.checks()),
        sections=_sections(report),
        pressure=pressure,
        setpoint=setpoint,
        voltage=voltage,
        angle_est=_trace(log, "angle_est_deg", "deg"),
        angle_meas=_trace(log, "angle_meas_deg", "deg"),
        switching=switching,
        steps=steps,
        spectrum=_spectrum(log, report),
        spectrogram=spectrogram,
        cycles=_cycles(report, steps),
        design=bars,
        design_e=e,
        delay_s=None if found is None else found.loop_delay_s,
        warnings=tuple(str(w) for w in report.log.get("warnings", ())),
    )


@dataclass(frozen=True)
class ComparePage:
    """Several logs: per step number, each log's pressure from the onset; the metrics."""

    names: tuple[str, ...]
    #: (step number, label, one (time from onset s, pressure bar) per log or None)
    steps: tuple[tuple[int, str, tuple[tuple[np.ndarray, np.ndarray] | None, ...]], ...]
    rows: tuple[tuple[str, tuple[str, ...]], ...]


def _from_onset(log: TrialLog, report: Report, number: int) -> tuple[np.ndarray, np.ndarray] | None:
    windows = {w.number: w for w in report.results.get("steps") or ()}
    w = windows.get(number)
    if w is None:
        return None
    t = log.state.time_ns
    lo = w.start_ns - int(PRE_STEP_S * 1e9)
    hi = min(w.end_ns, w.start_ns + int(MAX_STEP_VIEW_S * 1e9))
    a, b = np.searchsorted(t, [lo, hi])
    rel = (t[a:b] - w.start_ns) * 1e-9
    return rel, np.asarray(log.state["pressure_bar"][a:b], dtype=np.float64)


def compare_page(runs: Sequence[tuple[TrialLog, Report]], names: Sequence[str]) -> ComparePage:
    """The comparison of ``runs`` (each a log and its report), titled by ``names``."""
    docs: list[Mapping[str, Any]] = [rep.to_dict() for _log, rep in runs]
    n_steps = max((len(rep.results.get("steps") or ()) for _log, rep in runs), default=0)
    steps = []
    for number in range(1, min(n_steps, MAX_STEP_PLOTS) + 1):
        labels = {
            f"{w.from_bar:g} → {w.to_bar:g} bar"
            for _log, rep in runs
            for w in rep.results.get("steps") or ()
            if w.number == number
        }
        per_log = tuple(_from_onset(log, rep, number) for log, rep in runs)
        steps.append((number, " / ".join(sorted(labels)), per_log))
    rows = tuple(
        (label, tuple(f"{v:.4g}" if isinstance(v, float) else _fmt(v) for v in values))
        for label, values in compare_rows(docs)
    )
    return ComparePage(tuple(names), tuple(steps), rows)
