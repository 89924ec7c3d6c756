"""What the viewer derives from a log and its report before sending it (no rerun here).

Everything here is plain numpy/scipy on the loader's arrays (int64 nanoseconds, one array
per field) and on the report's JSON dict, so it can be tested without a viewer. The
report is read tolerantly: any key may be missing or ``None`` (an analysis that could
not trust a metric says ``null``), and the viewer then simply shows less.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from pipeline.timebase import timebase_of

__all__ = [
    "Marker",
    "Spectrogram",
    "Spectrum",
    "StepPhase",
    "change_points",
    "contiguous_segments",
    "dig",
    "pressure_spectrogram",
    "pressure_spectrum",
    "settling_band",
    "step_markers",
    "step_phases",
    "switching_rate",
]


def dig(report: Mapping[str, Any] | None, *keys: str | int) -> Any:
    """``report[k0][k1]…`` or ``None`` when any level is missing, ``None`` or the wrong type."""
    node: Any = report
    for key in keys:
        if isinstance(key, int):
            if not isinstance(node, Sequence) or isinstance(node, str) or key >= len(node):
                return None
        elif not isinstance(node, Mapping) or key not in node:
            return None
        node = node[key]
        if node is None:
            return None
    return node


def _number(value: Any) -> float | None:
    """A finite float, or ``None`` for missing, ``null``, non-numbers and NaN."""
    if isinstance(value, bool) or not isinstance(value, int | float):
        return None
    out = float(value)
    return out if math.isfinite(out) else None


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


def contiguous_segments(time_ns: np.ndarray) -> list[slice]:
    """The gap-free segments of a series (:func:`pipeline.timebase.timebase_of`, the
    definition every stage uses)."""
    return list(timebase_of(time_ns).segments)


def _sample_rate_hz(time_ns: np.ndarray) -> float | None:
    return timebase_of(time_ns).rate_hz or None


@dataclass(frozen=True)
class Spectrum:
    """Welch PSD of the pressure: ``psd_bar2_per_hz`` at ``freq_hz`` (both shape (m,))."""

    freq_hz: np.ndarray
    psd_bar2_per_hz: np.ndarray
    segment_s: float
    averaged_windows: int


def _window_samples(rate_hz: float, window_s: float) -> int:
    # A power of two near the requested window keeps the FFT fast at any sample rate.
    return int(2 ** max(4, round(math.log2(max(16.0, rate_hz * window_s)))))


def pressure_spectrum(
    time_ns: np.ndarray,
    pressure_bar: np.ndarray,
    *,
    window_s: float = 2.0,
    max_hz: float | None = None,
) -> Spectrum | None:
    """Welch PSD (Hann, 50 % overlap, linear detrend) averaged over gap-free segments.

    Each contiguous segment is transformed on its own so that a gap never becomes a
    phase jump; segments shorter than one window are left out. ``None`` when no segment
    is long enough or the rate cannot be told.
    """
    from scipy import signal  # here: a live view (no spectra) need not pay 1 s to import it

    rate_hz = _sample_rate_hz(time_ns)
    if rate_hz is None:
        return None
    nper = _window_samples(rate_hz, window_s)
    total: np.ndarray | None = None
    freq: np.ndarray | None = None
    windows = 0
    for seg in contiguous_segments(time_ns):
        x = pressure_bar[seg]
        x = x[np.isfinite(x)]
        if x.shape[0] < nper:
            continue
        freq, psd = signal.welch(x, fs=rate_hz, nperseg=nper, detrend="linear")
        count = 1 + (x.shape[0] - nper) // (nper // 2)
        total = psd * count if total is None else total + psd * count
        windows += count
    if total is None or freq is None:
        return None
    keep = freq <= (max_hz if max_hz is not None else rate_hz / 2)
    return Spectrum(freq[keep], total[keep] / windows, nper / rate_hz, windows)


@dataclass(frozen=True)
class Spectrogram:
    """``psd_bar2_per_hz[i, j]`` at ``freq_hz[i]`` for the window centred at ``time_ns[j]``."""

    time_ns: np.ndarray
    freq_hz: np.ndarray
    psd_bar2_per_hz: np.ndarray


def pressure_spectrogram(
    time_ns: np.ndarray,
    pressure_bar: np.ndarray,
    *,
    window_s: float = 1.0,
    max_hz: float | None = None,
    max_windows: int = 4000,
) -> Spectrogram | None:
    """Short-time PSD of the pressure, per gap-free segment, hop = window (no overlap).

    The hop grows when the log would give more than ``max_windows`` windows, so an
    hours-long log stays a few MB in the viewer.
    """
    from scipy import signal

    rate_hz = _sample_rate_hz(time_ns)
    if rate_hz is None:
        return None
    nper = _window_samples(rate_hz, window_s)
    hop = max(nper, math.ceil(time_ns.shape[0] / max_windows))
    times: list[np.ndarray] = []
    columns: list[np.ndarray] = []
    freq: np.ndarray | None = None
    for seg in contiguous_segments(time_ns):
        x = np.nan_to_num(pressure_bar[seg] - np.nanmean(pressure_bar[seg]))
        if x.shape[0] < nper:
            continue
        freq, t_s, sxx = signal.spectrogram(
            x, fs=rate_hz, nperseg=nper, noverlap=0, detrend="linear", mode="psd"
        )
        # scipy cannot hop further than one window: thin the windows out instead.
        step = hop // nper
        t_s, sxx = t_s[::step], sxx[:, ::step]
        times.append(time_ns[seg][0] + np.round(t_s * 1e9).astype(np.int64))
        columns.append(sxx)
    if freq is None or not columns:
        return None
    keep = freq <= (max_hz if max_hz is not None else rate_hz / 2)
    return Spectrogram(np.concatenate(times), freq[keep], np.hstack(columns)[keep])


def switching_rate(
    time_ns: np.ndarray, voltage_v: np.ndarray, *, window_s: float = 0.5
) -> tuple[np.ndarray, np.ndarray]:
    """Switching frequency of u per window: sign changes / 2 / window length, in Hz.

    The time of each value is the window's start. Sign changes across a gap are not
    counted; zeros take the sign before them, so a u that rests at 0 does not "switch".
    """
    if time_ns.shape[0] < 2:
        return np.zeros(0, dtype=np.int64), np.zeros(0)
    sign = np.sign(np.nan_to_num(voltage_v))
    nonzero = sign != 0
    # Forward-fill zeros with the last non-zero sign.
    idx = np.where(nonzero, np.arange(sign.shape[0]), 0)
    np.maximum.accumulate(idx, out=idx)
    sign = sign[idx]
    flips = (sign[1:] != sign[:-1]) & (sign[1:] != 0) & (sign[:-1] != 0)
    for seg in contiguous_segments(time_ns)[1:]:
        flips[seg.start - 1] = False
    window_ns = int(window_s * 1e9)
    start = int(time_ns[0])
    bins = ((time_ns[1:] - start) // window_ns).astype(np.int64)
    n_bins = int(bins[-1]) + 1
    counts = np.bincount(bins, weights=flips.astype(np.float64), minlength=n_bins)
    present = np.bincount(bins, minlength=n_bins) > 0
    t = start + np.arange(n_bins, dtype=np.int64) * window_ns
    return t[present], counts[present] / 2.0 / window_s


@dataclass(frozen=True)
class StepPhase:
    """The loop's phase in a step window from ``start_s`` (seconds from the log start)."""

    start_s: float
    label: str


def _step_times(
    step: Mapping[str, Any], *, rise_end_s: float | None = None
) -> dict[str, float | None]:
    """Absolute times (s from the log start) of a step's onset, reaction, end of rise and
    settling; the report's times are durations from the onset."""
    t0 = _number(step.get("time_s"))
    out: dict[str, float | None] = {"step": t0}
    for name, key in (
        ("reaction", "reaction_time_s"),
        ("rise", "rise_end_s"),
        ("settling", "settling_time_s"),
    ):
        dur = _number(step.get(key))
        out[name] = None if t0 is None or dur is None else t0 + dur
    if out["rise"] is None:
        out["rise"] = rise_end_s
    return out


def rise_end(
    step: Mapping[str, Any],
    *,
    time_s: np.ndarray,
    pressure_bar: np.ndarray,
    smooth_s: float,
) -> float | None:
    """Where the pressure, averaged over ``smooth_s``, first reaches 90 % of the step.

    The report gives the rise time as a duration (10 % → 90 %), not where it ends; this
    finds the 90 % crossing for the marker (after the reaction, within the step window).
    """
    t0, frm, to = (_number(step.get(k)) for k in ("time_s", "from_bar", "to_bar"))
    if t0 is None or frm is None or to is None or to == frm or time_s.shape[0] < 2:
        return None
    start = t0 + (_number(step.get("reaction_time_s")) or 0.0)
    end = _number(step.get("end_s")) or float(time_s[-1])
    a, b = np.searchsorted(time_s, [start, end])
    if b - a < 2:
        return None
    seg = pressure_bar[a:b]
    dt = float(np.median(np.diff(time_s[a:b])))
    n = max(1, round(smooth_s / dt)) if dt > 0 else 1
    smooth = np.convolve(seg, np.ones(n) / n, mode="same") if n > 1 else seg
    level = frm + 0.9 * (to - frm)
    hit = np.flatnonzero(smooth >= level if to > frm else smooth <= level)
    return float(time_s[a + hit[0]]) if hit.size else None


def step_phases(
    report: Mapping[str, Any], *, end_s: float, rise_ends: Sequence[float | None] = ()
) -> list[StepPhase]:
    """Lane of the step response phases: reacting, rising, settling, settled / not settled.

    ``rise_ends`` gives, per step, the end of the rise when the report does not.
    """
    steps = dig(report, "steps")
    if not isinstance(steps, Sequence):
        return []
    phases: list[StepPhase] = []
    for k, step in enumerate(steps):
        if not isinstance(step, Mapping):
            continue
        times = _step_times(step, rise_end_s=rise_ends[k] if k < len(rise_ends) else None)
        t0 = times["step"]
        if t0 is None:
            continue
        frm, to = _number(step.get("from_bar")), _number(step.get("to_bar"))
        tag = f"{frm:.2f}→{to:.2f} bar: " if frm is not None and to is not None else ""
        unsettled = step.get("settled") is False
        phases.append(StepPhase(t0, tag + "reacting"))
        if (t := times["reaction"]) is not None:
            phases.append(StepPhase(t, tag + "rising"))
        if (t := times["rise"]) is not None:
            phases.append(StepPhase(t, tag + ("not settled" if unsettled else "settling")))
        elif unsettled:
            phases.append(StepPhase(times["reaction"] or t0, tag + "not settled"))
        if not unsettled and (t := times["settling"]) is not None:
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
    report: Mapping[str, Any],
    *,
    time_s: np.ndarray,
    pressure_bar: np.ndarray,
    rise_ends: Sequence[float | None] = (),
) -> list[Marker]:
    """Markers at each step's reaction, end of rise (90 %) and settling time.

    The marker sits on the logged pressure at that time so it lands on the trace.
    """
    steps = dig(report, "steps")
    if not isinstance(steps, Sequence) or time_s.shape[0] == 0:
        return []
    out: list[Marker] = []
    for k, step in enumerate(steps):
        if not isinstance(step, Mapping):
            continue
        times = _step_times(step, rise_end_s=rise_ends[k] if k < len(rise_ends) else None)
        for kind in ("reaction", "rise", "settling"):
            t = times[kind]
            if kind == "settling" and step.get("settled") is False:
                continue
            if t is not None and time_s[0] <= t <= time_s[-1]:
                out.append(Marker(kind, t, float(np.interp(t, time_s, pressure_bar))))
    return out


def settling_band(
    report: Mapping[str, Any], *, end_s: float, default_band: float = 0.02
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The settling band of each step window: (start_s, lower_bar, upper_bar).

    The band is the step's ``band_bar`` (its half-width) around ``to_bar`` when the
    report gives it, else ``to_bar ± default_band·|to_bar − from_bar|``; it runs from the
    step until the next one.
    The last row repeats the last band at ``end_s`` so step interpolation draws it to
    the end of the log.
    """
    steps = dig(report, "steps")
    rows: list[tuple[float, float, float]] = []
    for step in steps if isinstance(steps, Sequence) else []:
        if not isinstance(step, Mapping):
            continue
        t0, frm, to = (_number(step.get(k)) for k in ("time_s", "from_bar", "to_bar"))
        if t0 is None or frm is None or to is None or t0 > end_s:
            continue
        half = _number(step.get("band_bar"))
        if half is None:
            half = default_band * abs(to - frm)
        rows.append((t0, to - half, to + half))
    if not rows:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    rows.sort()
    rows.append((end_s, rows[-1][1], rows[-1][2]))
    arr = np.asarray(rows)
    return arr[:, 0], arr[:, 1], arr[:, 2]


def section_lane(report: Mapping[str, Any]) -> list[StepPhase]:
    """The section changes: at each change its excursion, then (when it recovered) from
    the recovery on "recovered", else what the report says; times from the log start."""
    sections = dig(report, "sections")
    if not isinstance(sections, Mapping):
        return []
    out: list[StepPhase] = []
    for c in sections.get("changes") or ():
        if not isinstance(c, Mapping) or (t0 := _number(c.get("time_s"))) is None:
            continue
        head = f"sections {c.get('open_before')}→{c.get('open_after')} open"
        exc, pct = _number(c.get("excursion_bar")), _number(c.get("excursion_pct"))
        if exc is None or pct is None:
            out.append(StepPhase(t0, f"{head}: {c.get('reason') or 'not evaluated'}"))
            continue
        out.append(StepPhase(t0, f"{head}: excursion {exc:+.3f} bar ({pct:+.1f} %)"))
        rec = _number(c.get("recovery_time_s"))
        if c.get("recovered") is True and rec is not None:
            out.append(StepPhase(t0 + rec, f"{head}: recovered in {rec:.3f} s"))
        elif c.get("recovered") is False:
            out[-1] = StepPhase(t0, out[-1].label + ", did not recover")
    return out


def limit_cycle_lane(report: Mapping[str, Any], *, end_s: float) -> list[StepPhase]:
    """The limit-cycle finding where it was looked for: the steady part of each window.

    Each window of ``limit_cycle.windows`` starts at its step (``time_s``) and its steady
    part is its last ``steady_s`` seconds; the window ends where its step does (or at the
    next window, or the log end). Outside the steady parts the lane is empty.
    """
    lc = dig(report, "limit_cycle")
    if not isinstance(lc, Mapping):
        return []
    windows = [w for w in lc.get("windows") or () if isinstance(w, Mapping)]
    step_end = {
        _number(s.get("time_s")): _number(s.get("end_s"))
        for s in dig(report, "steps") or ()
        if isinstance(s, Mapping)
    }
    starts = sorted(t for w in windows if (t := _number(w.get("time_s"))) is not None)
    out: list[StepPhase] = []
    for w in windows:
        t0, steady = _number(w.get("time_s")), _number(w.get("steady_s"))
        if t0 is None or steady is None:
            continue
        later = [t for t in starts if t > t0]
        end = step_end.get(t0) or (later[0] if later else end_s)
        if w.get("sustained"):
            label = (
                f"limit cycle {_fmt_num(w.get('frequency_hz'), 'Hz')}, "
                f"{_fmt_num(w.get('amplitude_pp_bar'), 'bar p-p')}"
            )
        else:
            label = f"no limit cycle ({w.get('reason') or 'not sustained'})"
        out += [StepPhase(max(t0, end - steady), label), StepPhase(end, "")]
    if not out and "detected" in lc:  # a report without windows: the whole log
        label = "limit cycle" if lc.get("detected") else "no limit cycle"
        out = [StepPhase(0.0, f"{label} ({lc.get('reason') or 'whole log'})")]
    out.sort(key=lambda p: p.start_s)
    return out


def _fmt_num(value: Any, unit: str) -> str:
    number = _number(value)
    return f"{number:.3g} {unit}" if number is not None else f"— {unit}"
