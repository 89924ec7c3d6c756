"""What the viewer draws of a log's analysis, read from the typed :class:`Report` (no rerun).

Nothing here computes a metric: every time, band and frequency is a field of a stage's
result (``report.settling``, ``report.sections``, ``report.limit_cycle``, …), placed on
the viewer's lanes and plots. A stage that failed or did not run is ``None`` on the
report, and the viewer then simply shows less.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.report import Report
from pipeline.stages.settling import SettlingMetrics

__all__ = [
    "Marker",
    "StepPhase",
    "change_points",
    "limit_cycle_lane",
    "section_lane",
    "settling_band",
    "step_markers",
    "step_phases",
]


def change_points(values: np.ndarray) -> np.ndarray:
    """Indices where ``values`` differs from the sample before, plus the first and last.

    Piecewise-constant signals (the set point, the delay in effect) drawn with step
    interpolation lose nothing when only these samples are sent. NaN equals NaN here.
    """
    n = int(values.shape[0])
    if n == 0:
        return np.zeros(0, dtype=np.int64)
    a, b = values[1:], values[:-1]
    differs = a != b
    if values.dtype.kind == "f":
        differs &= ~(np.isnan(a) & np.isnan(b))
    idx = np.flatnonzero(differs) + 1
    return np.unique(np.concatenate(([0], idx, [n - 1]))).astype(np.int64)


@dataclass(frozen=True)
class StepPhase:
    """The loop's phase in a step window from ``start_s`` (seconds from the log start)."""

    start_s: float
    label: str


def _settling(report: Report | None) -> Sequence[SettlingMetrics]:
    return () if report is None or report.settling is None else report.settling


def step_phases(report: Report | None, *, end_s: float) -> list[StepPhase]:
    """Lane of the step response phases: reacting, rising, settling, settled / not settled,
    from the settling stage's reaction, end of rise (its 90 % crossing) and settling."""
    phases: list[StepPhase] = []
    for m in _settling(report):
        tag = f"{m.from_bar:.2f}→{m.to_bar:.2f} bar: "
        unsettled = m.settled is False
        phases.append(StepPhase(m.time_s, tag + "reacting"))
        if (t := m.reaction_at_s) is not None:
            phases.append(StepPhase(t, tag + "rising"))
        if (t := m.rise_end_at_s) is not None:
            phases.append(StepPhase(t, tag + ("not settled" if unsettled else "settling")))
        elif unsettled:
            phases.append(StepPhase(m.reaction_at_s or m.time_s, tag + "not settled"))
        if (t := m.settled_at_s) is not None:
            phases.append(StepPhase(t, tag + "settled"))
    phases = [p for p in phases if p.start_s <= end_s]
    phases.sort(key=lambda p: p.start_s)
    return phases


@dataclass(frozen=True)
class Marker:
    """A point to mark on the pressure plot: ``kind`` ∈ reaction, rise, settling."""

    kind: str
    time_s: float
    pressure_bar: float


def step_markers(
    report: Report | None, *, time_s: np.ndarray, pressure_bar: np.ndarray
) -> list[Marker]:
    """Markers at each step's reaction, end of rise and settling, the settling stage's
    own times (``reaction_at_s``, ``rise_end_at_s``, ``settled_at_s``).

    The marker sits on the logged pressure at that time so it lands on the trace.
    """
    if time_s.shape[0] == 0:
        return []
    out: list[Marker] = []
    for m in _settling(report):
        for kind, t in (
            ("reaction", m.reaction_at_s),
            ("rise", m.rise_end_at_s),
            ("settling", m.settled_at_s),
        ):
            if t is not None and time_s[0] <= t <= time_s[-1]:
                out.append(Marker(kind, t, float(np.interp(t, time_s, pressure_bar))))
    return out


def settling_band(
    report: Report | None, *, end_s: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The settling band of each step window: (start_s, lower_bar, upper_bar).

    The band is the settling stage's: ``band_centre_bar`` ± ``band_bar``; it runs from the
    step until the next one. A step without a band (not evaluated) gets NaN, so the band
    before it is not drawn across it. The last row repeats the last band at ``end_s`` so
    step interpolation draws it to the end of the log. Empty when no step has a band.
    """
    rows: list[tuple[float, float, float]] = []
    for m in _settling(report):
        if m.time_s > end_s:
            continue
        if m.band_bar is None or m.band_centre_bar is None:
            rows.append((m.time_s, np.nan, np.nan))
        else:
            rows.append((m.time_s, m.band_centre_bar - m.band_bar, m.band_centre_bar + m.band_bar))
    if not any(np.isfinite(r[1]) for r in rows):
        return np.zeros(0), np.zeros(0), np.zeros(0)
    rows.sort()
    rows.append((end_s, rows[-1][1], rows[-1][2]))
    arr = np.asarray(rows)
    return arr[:, 0], arr[:, 1], arr[:, 2]


def section_lane(report: Report | None) -> list[StepPhase]:
    """The section changes: at each change its excursion, then (when it recovered) from
    the recovery on "recovered", else what the report says; times from the log start."""
    if report is None or report.sections is None:
        return []
    out: list[StepPhase] = []
    for c in report.sections:
        head = f"sections {c.open_before}→{c.open_after} open"
        exc, pct = c.excursion_bar, c.excursion_pct
        if exc is None or pct is None:
            out.append(StepPhase(c.time_s, f"{head}: {c.reason or 'not evaluated'}"))
            continue
        out.append(StepPhase(c.time_s, f"{head}: excursion {exc:+.3f} bar ({pct:+.1f} %)"))
        rec = c.recovery_time_s
        if c.recovered is True and rec is not None:
            out.append(StepPhase(c.time_s + rec, f"{head}: recovered in {rec:.3f} s"))
        elif c.recovered is False:
            out[-1] = StepPhase(c.time_s, out[-1].label + ", did not recover")
    return out


def limit_cycle_lane(report: Report | None, *, end_s: float) -> list[StepPhase]:
    """The limit-cycle finding where it was looked for: the steady part of each window.

    Each window of the limit-cycle result starts at its step (``time_s``) and its steady
    part is its last ``steady_s`` seconds; the window ends where its step does (or at the
    next window, or the log end). Outside the steady parts the lane is empty.
    """
    lc = None if report is None else report.limit_cycle
    if report is None or lc is None:
        return []
    step_end: dict[float, float] = {}
    if (steps := report.steps) is not None:
        for step in steps:
            start_s = (step.start_ns - steps.origin_ns) * 1e-9
            step_end[round(start_s, 9)] = (step.end_ns - steps.origin_ns) * 1e-9
    starts = sorted(w.time_s for w in lc.windows)
    out: list[StepPhase] = []
    for w in lc.windows:
        later = [t for t in starts if t > w.time_s]
        end = step_end.get(round(w.time_s, 9)) or (later[0] if later else end_s)
        if w.sustained:
            label = (
                f"limit cycle {_fmt_num(w.frequency_hz, 'Hz')}, "
                f"{_fmt_num(w.amplitude_pp_bar, 'bar p-p')}"
            )
        else:
            label = f"no limit cycle ({w.reason or 'not sustained'})"
        out += [StepPhase(max(w.time_s, end - w.steady_s), label), StepPhase(end, "")]
    if not out:  # no window was looked at: the whole log
        label = "limit cycle" if lc.detected else "no limit cycle"
        out = [StepPhase(0.0, f"{label} ({lc.reason or 'whole log'})")]
    out.sort(key=lambda p: p.start_s)
    return out


def _fmt_num(value: float | None, unit: str) -> str:
    return f"{value:.3g} {unit}" if value is not None and np.isfinite(value) else f"— {unit}"
