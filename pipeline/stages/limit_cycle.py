"""Stage 6: sustained oscillations (limit cycles) in the steady part of each step.

Theorem 2 of the paper: the error dynamics ė(t) = −E·e(t−h) (eq 24) are marginally
stable when E = π/(2h) (eqs 48–53), the oscillation then having angular frequency
σ_i = π/(2h), i.e. f = 1/(4h) Hz (1.25 Hz for h = 0.2 s). A design beyond the bound,
or a real delay longer than the designed one, shows up as a sustained oscillation of the
pressure near that frequency; this stage finds it and compares it with the prediction.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol, Self

import numpy as np

from pipeline.log import TrialLog
from pipeline.stages._check import Check, Status
from pipeline.stages._result import build
from pipeline.stages._spectral import (
    butter_sos,
    fit_harmonics,
    hann,
    harmonic_waveform_pp,
    notch_sos,
    refine_fundamental,
    segments_of,
    sos_filter_segments,
)
from pipeline.stages.harmonics import PumpHarmonics
from trials.wording import amount, count

__all__ = ["CycleWindow", "LimitCycle", "LimitCycleParams", "StepLike", "limit_cycle"]


class StepLike(Protocol):
    """What this stage needs of ``pipeline.stages.steps.StepWindow``."""

    @property
    def start_ns(self) -> int: ...
    @property
    def end_ns(self) -> int: ...
    @property
    def to_bar(self) -> float: ...


@dataclass(frozen=True)
class LimitCycleParams:
    """Parameters of :func:`limit_cycle`."""

    #: Band searched for an oscillation, Hz (well below the pump, above slow drift).
    band_hz: tuple[float, float] = (0.2, 15.0)
    #: The steady part is this last fraction of each step window ...
    steady_fraction: float = 0.5
    #: ... at least this long (else the window is skipped), at most the last this many s.
    min_steady_s: float = 2.0
    max_steady_s: float = 30.0
    #: At least this many periods must fit into the steady part.
    min_cycles: float = 2.0
    #: Pump lines are notched out within ± this, Hz.
    line_halfwidth_hz: float = 1.0
    #: A peak counts when it stands this far above the median of the band's periodogram.
    min_peak_ratio: float = 20.0
    #: Smallest oscillation reported, peak-to-peak, bar.
    min_amplitude_pp_bar: float = 0.01
    #: Sustained: the amplitude's half-life is longer than this (or it grows), s.
    min_half_life_s: float = 10.0
    #: Orders of the fitted waveform (a relay-type cycle is not a pure sinusoid).
    orders: int = 5


@dataclass(frozen=True)
class CycleWindow:
    """The oscillation found in the steady part of one step window."""

    time_s: float
    steady_s: float
    frequency_hz: float | None
    amplitude_pp_bar: float | None
    peak_ratio: float | None
    decay_per_s: float | None
    sustained: bool
    reason: str

    def to_dict(self) -> dict[str, Any]:
        return {
            "time_s": _f(self.time_s),
            "steady_s": _f(self.steady_s),
            "frequency_hz": _f(self.frequency_hz),
            "amplitude_pp_bar": _f(self.amplitude_pp_bar),
            "peak_ratio": _f(self.peak_ratio),
            "decay_per_s": _f(self.decay_per_s),
            "sustained": self.sustained,
            "reason": self.reason,
        }


@dataclass(frozen=True)
class LimitCycle:
    """Result of :func:`limit_cycle`; ``detected`` is None when nothing could be judged."""

    detected: bool | None
    frequency_hz: float | None
    amplitude_pp_bar: float | None
    predicted_hz: float | None
    predicted_from: str | None
    delay_s: float | None
    ratio_to_predicted: float | None
    windows: tuple[CycleWindow, ...]
    reason: str
    params: LimitCycleParams = field(default=LimitCycleParams(), repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "detected": self.detected,
            "frequency_hz": _f(self.frequency_hz),
            "amplitude_pp_bar": _f(self.amplitude_pp_bar),
            "predicted_hz": _f(self.predicted_hz),
            "predicted_from": self.predicted_from,
            "delay_s": _f(self.delay_s),
            "ratio_to_predicted": _f(self.ratio_to_predicted),
            "windows": [w.to_dict() for w in self.windows],
            "reason": self.reason,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The result of :meth:`to_dict` (the parameters are not in it: the defaults)."""
        return build(cls, d, windows=tuple(build(CycleWindow, w) for w in d["windows"]))

    def to_dataframe(self) -> Any:
        """One row a step window judged (time_s, steady_s, frequency_hz, …)."""
        import pandas as pd

        columns = [f.name for f in dataclasses.fields(CycleWindow)]
        return pd.DataFrame([w.to_dict() for w in self.windows], columns=columns)

    def checks(self) -> list[Check]:
        if self.detected is None:
            return [Check("No limit cycle", Status.SKIP, self.reason)]
        return [Check("No limit cycle", Status.FAIL if self.detected else Status.PASS, self.reason)]


def _f(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _prediction(
    log: TrialLog, delay_s: float | None
) -> tuple[float | None, str | None, float | None]:
    """Theorem 2's marginal frequency 1/(4h) and where h came from."""
    source = "argument"
    h = delay_s
    if h is None and log.plant is not None and "delay_s" in log.plant:
        d = np.asarray(log.plant["delay_s"], dtype=float)
        d = d[np.isfinite(d) & (d > 0)]
        if d.size:
            h, source = float(np.median(d)), "plant delay_s (median)"
    if h is None:
        h, source = log.meta_float("h_max_s"), "metadata h_max_s"
    if h is None or not h > 0:
        return None, None, None
    return 1.0 / (4.0 * h), source, h


def _split_at(wins: list[tuple[int, int]], cuts_ns: np.ndarray) -> list[tuple[int, int]]:
    out: list[tuple[int, int]] = []
    for a, b in wins:
        inner = [int(c) for c in cuts_ns if a < c < b]
        edges = [a, *inner, b]
        out.extend(itertools.pairwise(edges))
    return out


def limit_cycle(
    log: TrialLog,
    steps: Sequence[StepLike],
    *,
    pump: PumpHarmonics | None,
    params: LimitCycleParams = LimitCycleParams(),
    delay_s: float | None = None,
) -> LimitCycle:
    """A sustained oscillation of the pressure in the steady part of the step windows.

    For each window (the whole log when ``steps`` is empty) the steady part is its last
    ``steady_fraction`` (at least ``min_steady_s``, at most ``max_steady_s``). Its pressure
    is low-passed and pump-notched (zero-phase, each gap-free segment on its own),
    decimated, and linearly detrended; the strongest periodogram peak in ``band_hz``
    (with ``min_cycles`` periods in the window) must stand ``min_peak_ratio`` above the
    band's median. The frequency is refined by a least-squares sinusoid fit (IEEE 1057);
    the peak-to-peak is that of the fitted ``orders``-harmonic waveform; the decay rate is
    the slope of log-amplitude over sub-windows of two periods or more. An oscillation is
    sustained when it is significant, at least ``min_amplitude_pp_bar`` p-p, and its
    half-life exceeds ``min_half_life_s`` (or it grows).

    ``predicted_hz`` = (π/(2h))/(2π) = 1/(4h) from Theorem 2 (eq 53), with h = ``delay_s``
    when given, else the median of ``/sprayer/plant.delay_s``, else ``h_max_s``.
    """
    predicted, source, h = _prediction(log, delay_s)
    st = log.state
    if len(st) < 4 or "pressure_bar" not in st:
        return _result(None, (), predicted, source, h, "fewer than 4 pressure samples", params)
    rate = log.timebase.rate_hz
    wins: list[tuple[int, int]] = [(int(w.start_ns), int(w.end_ns)) for w in steps]
    if not wins:
        wins = [(int(st.time_ns[0]), int(st.time_ns[-1]) + 1)]
    # a nozzle-section change is a disturbance like a set-point step: its response is no
    # limit cycle, so the windows end there too
    wins = _split_at(wins, log.nozzle_changes_ns())
    lines: list[float] = []
    halfwidth = params.line_halfwidth_hz
    if pump is not None and pump.fundamental_hz is not None:
        lines = [f for f in pump.line_frequencies_hz() if f < 3 * params.band_hz[1]]
        if pump.speed_steady is False and pump.fundamental_range_hz is not None:
            lo, hi = pump.fundamental_range_hz
            halfwidth = max(halfwidth, 0.5 * (hi - lo) * 3)
    hi = min(params.band_hz[1], 0.2 * rate)
    sos = butter_sos(4, min(2 * hi, 0.4 * rate), "lowpass", rate)
    notch = notch_sos(rate, lines, halfwidth)
    sos = np.vstack([sos, notch]) if notch.size else sos
    results = [_window(log, a, b, rate, sos, params) for a, b in wins]
    judged = [r for r in results if r.frequency_hz is not None or r.peak_ratio is not None]
    sustained = [r for r in results if r.sustained]
    if sustained:
        top = max(sustained, key=lambda r: r.amplitude_pp_bar or 0.0)
        why = (
            f"sustained {top.frequency_hz:.2f} Hz, {top.amplitude_pp_bar:.3f} bar p-p in "
            f"{len(sustained)} of {count(len(results), 'step window')}"
        )
        if predicted is not None and top.frequency_hz is not None:
            why += f" (Theorem 2 predicts {predicted:.2f} Hz for h = {h:.3f} s)"
        return _result(top, tuple(results), predicted, source, h, why, params)
    if not judged:
        why = next((r.reason for r in results), "no step windows")
        return _result(None, tuple(results), predicted, source, h, why, params)
    return _result(
        None,
        tuple(results),
        predicted,
        source,
        h,
        f"no sustained oscillation in {count(len(judged), 'step window')}",
        params,
        detected=False,
    )


def _result(
    top: CycleWindow | None,
    windows: tuple[CycleWindow, ...],
    predicted: float | None,
    source: str | None,
    h: float | None,
    reason: str,
    params: LimitCycleParams,
    *,
    detected: bool | None = None,
) -> LimitCycle:
    freq = top.frequency_hz if top is not None else None
    return LimitCycle(
        detected=True if top is not None else detected,
        frequency_hz=freq,
        amplitude_pp_bar=top.amplitude_pp_bar if top is not None else None,
        predicted_hz=predicted,
        predicted_from=source,
        delay_s=h,
        ratio_to_predicted=freq / predicted if freq is not None and predicted else None,
        windows=windows,
        reason=reason,
        params=params,
    )


def _window(
    log: TrialLog,
    start_ns: int,
    end_ns: int,
    rate: float,
    sos: np.ndarray,
    params: LimitCycleParams,
) -> CycleWindow:
    st = log.state
    dur_s = (end_ns - start_ns) * 1e-9
    steady_s = min(params.steady_fraction * dur_s, params.max_steady_s)
    t0_s = (start_ns - log.start_ns) * 1e-9

    def skip(why: str) -> CycleWindow:
        return CycleWindow(t0_s, steady_s, None, None, None, None, False, why)

    if steady_s < params.min_steady_s:
        return skip(f"steady part {steady_s:.1f} s < {params.min_steady_s:g} s")
    a = int(np.searchsorted(st.time_ns, end_ns - round(steady_s * 1e9)))
    b = int(np.searchsorted(st.time_ns, end_ns))
    tn = st.time_ns[a:b]
    x = np.asarray(st["pressure_bar"], dtype=float)[a:b]
    segs = segments_of(log.timebase, x, start=a, stop=b)
    hi = min(params.band_hz[1], 0.2 * rate)
    lp, segs = sos_filter_segments(x, segs, sos)
    q = max(1, int(rate // (8 * hi)))
    idx = np.concatenate([np.arange(s, e, q) for s, e in segs]) if segs else np.empty(0, int)
    if idx.size < 16:
        return skip("too few gap-free samples in the steady part")
    t = (tn[idx] - log.start_ns) * 1e-9
    y = lp[idx]
    span = float(t[-1] - t[0])
    y = y - np.polyval(np.polyfit(t - t[0], y, 1), t - t[0])

    # Periodogram on the decimated grid (gaps as zeros), Hann window, 8× zero padding.
    rate_d = rate / q
    k = np.round((t - t[0]) * rate_d).astype(int)
    grid = np.zeros(k[-1] + 1)
    grid[k] = y
    grid *= hann(grid.size)
    nfft = 1 << math.ceil(math.log2(8 * grid.size))
    f = np.fft.rfftfreq(nfft, 1.0 / rate_d)
    pw = np.abs(np.fft.rfft(grid, nfft)) ** 2
    lo = max(params.band_hz[0], params.min_cycles / span)
    band = np.flatnonzero((f >= lo) & (f <= hi))
    if band.size < 3:
        return skip(f"steady part {span:.1f} s too short for {params.min_cycles:g} cycles")
    i = int(band[np.argmax(pw[band])])
    floor = float(np.median(pw[band][::8]))
    ratio = float(pw[i] / floor) if floor > 0 else (math.inf if pw[i] > 0 else 0.0)
    interior = band[0] < i < band[-1] and pw[i] >= pw[i - 1] and pw[i] >= pw[i + 1]
    f_peak = float(f[i])
    # Nothing to measure without a significant interior peak (most healthy windows).
    if not interior:
        why = f"the strongest content sits at the band edge ({f_peak:.2f} Hz): a drift"
        return CycleWindow(t0_s, span, None, None, ratio, None, False, why)
    if ratio < params.min_peak_ratio:
        why = f"no significant peak (ratio {ratio:.1f} < {params.min_peak_ratio:g})"
        return CycleWindow(t0_s, span, None, None, ratio, None, False, why)
    f_fit = refine_fundamental(t, y, f_peak, orders=[1], search_hz=1.0 / span, xatol_hz=1e-4)
    if not lo <= f_fit <= hi:
        f_fit = f_peak  # the fit slid out of the band, towards a drift: keep the peak
    orders = [m for m in range(1, params.orders + 1) if m * f_fit < 0.45 * rate_d]
    fit = fit_harmonics(t, y, f_fit, orders=orders, trend=True)
    pp = harmonic_waveform_pp(fit)
    decay = _decay_rate(t, y, f_fit)
    if pp < params.min_amplitude_pp_bar:
        why = (
            f"{f_fit:.2f} Hz at {amount(pp, 'bar', 4)} p-p, "
            f"below {params.min_amplitude_pp_bar:g} bar"
        )
    elif decay is not None and decay < -math.log(2) / params.min_half_life_s:
        why = f"{f_fit:.2f} Hz decaying (half-life {math.log(2) / -decay:.1f} s)"
    else:
        return CycleWindow(t0_s, span, f_fit, pp, ratio, decay, True, "sustained")
    return CycleWindow(t0_s, span, f_fit, pp, ratio, decay, False, why)


def _decay_rate(t: np.ndarray, y: np.ndarray, f_hz: float) -> float | None:
    """Slope (1/s) of log-amplitude at ``f_hz`` over sub-windows of ≥ 2 periods."""
    span = float(t[-1] - t[0])
    n_sub = int(min(8, span * f_hz / 2))
    if n_sub < 2:
        return None
    edges = np.searchsorted(t, t[0] + span * np.arange(n_sub + 1) / n_sub)
    centres, amps = [], []
    for a, b in itertools.pairwise(edges):
        if b - a < 8:
            continue
        amp = fit_harmonics(t[a:b], y[a:b], f_hz, orders=[1], trend=True).amplitudes[0]
        if amp > 0:
            centres.append(float(np.mean(t[a:b])))
            amps.append(math.log(amp))
    if len(amps) < 2:
        return None
    return float(np.polyfit(centres, amps, 1)[0])
