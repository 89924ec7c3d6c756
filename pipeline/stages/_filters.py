"""Zero-phase removal of pump lines, per contiguous segment (shared by the stages).

The pump puts a periodic ripple on the pressure (the |sin| of a two-piston pump: a
fundamental near 23 Hz and its harmonics). A centred moving average over exactly one
period of the fundamental has a zero at the fundamental and at every harmonic, is
zero-phase (symmetric kernel), has no overshoot (its step response is a ramp) and, unlike
a notch or Butterworth filter run forwards and backwards, its pre-ringing is bounded: an
output sample depends only on input within half a period on either side (and the causal
variant, the window behind each sample, on none after it: the settling stage takes the
reaction time on it). The window length is fractional (``fs / f0`` samples is rarely an
integer): the average is taken over the linear interpolant of the samples, exactly one
period long.

Gaps and the ends of the data are never bridged: a log is split into contiguous segments
(time steps no longer than ``max_gap_factor`` times the median step, ``tick`` +1, finite
values; :func:`fill_short_invalid` first bridges lone non-finite samples), each is
filtered on its own, and output samples whose window would reach past a segment end are
NaN instead of being made up.

:func:`plan_removal` decides what to remove: the given lines, or the fundamental found in
the signal's own spectrum, tracked block by block when the pump speed changes (the comb's
length then follows it sample by sample), or, when no line stands out, a plain low-pass
(a centred moving average one cut-off period long). The returned :class:`RippleRemoval`
says which it did.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from enum import StrEnum

import numpy as np

from trials.wording import count

from ._spectral import local_floors, welch

__all__ = [
    "RemovalKind",
    "RippleRemoval",
    "apply_removal",
    "estimate_fundamental_hz",
    "fill_short_invalid",
    "fundamentals_of",
    "moving_average",
    "moving_average_varying",
    "plan_removal",
]


class RemovalKind(StrEnum):
    """How the pump lines were taken out."""

    GIVEN = "given"  # comb at lines handed in (e.g. by the harmonics stage)
    ESTIMATED = "estimated"  # comb at a fundamental found in the signal's own spectrum
    TRACKED = "tracked"  # comb whose period follows a fundamental that drifts over the log
    LOWPASS = "lowpass"  # no line found: a plain low-pass
    NONE = "none"  # nothing removed (asked for, or too little data)


@dataclass(frozen=True)
class RippleRemoval:
    """What was removed: one centred moving average per entry of ``periods_s``."""

    kind: RemovalKind
    fundamentals_hz: tuple[float, ...] = ()
    lowpass_hz: float | None = None
    #: TRACKED: sample indices (into the analysed array) and the fundamental there
    track_index: tuple[int, ...] = ()
    track_hz: tuple[float, ...] = ()

    @property
    def periods_s(self) -> tuple[float, ...]:
        if self.kind is RemovalKind.LOWPASS and self.lowpass_hz:
            return (1.0 / self.lowpass_hz,)
        if self.kind is RemovalKind.TRACKED and self.track_hz:
            return (1.0 / min(self.track_hz),)  # the longest window, for the bounds
        return tuple(1.0 / f for f in self.fundamentals_hz)

    @property
    def half_width_s(self) -> float:
        """How far (either side) an output sample reaches into the input."""
        return 0.5 * sum(self.periods_s)

    def describe(self) -> str:
        if self.kind is RemovalKind.LOWPASS and self.lowpass_hz:
            return (
                f"no pump line found: zero-phase moving average of {1e3 / self.lowpass_hz:.0f} ms"
                f" (low-pass, first zero at {self.lowpass_hz:g} Hz)"
            )
        if self.kind is RemovalKind.NONE:
            return "no ripple removal"
        if self.kind is RemovalKind.TRACKED:
            lo, hi = min(self.track_hz), max(self.track_hz)
            return (
                f"zero-phase one-period comb following the pump fundamental from {lo:.2f} to"
                f" {hi:.2f} Hz and harmonics (tracked in {count(len(self.track_hz), 'block')})"
            )
        lines = ", ".join(f"{f:.3f} Hz" for f in self.fundamentals_hz)
        origin = "given" if self.kind is RemovalKind.GIVEN else "estimated from the signal"
        return f"zero-phase one-period comb at {lines} and harmonics ({origin})"


def fill_short_invalid(x: np.ndarray, *, max_samples: int) -> tuple[np.ndarray, int]:
    """``x`` with runs of at most ``max_samples`` non-finite values between finite ones
    filled by linear interpolation, and how many were filled.

    A lone NaN (a sensor glitch) would otherwise split a segment and blank a filter
    width on each side of it; longer runs stay NaN and split the data as gaps do.
    """
    x = np.asarray(x, dtype=np.float64)
    bad = ~np.isfinite(x)
    if max_samples < 1 or not bad.any() or bad.all():
        return x, 0
    edges = np.diff(np.concatenate(([0], bad.astype(np.int8), [0])))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    short = (stops - starts <= max_samples) & (starts > 0) & (stops < x.shape[0])
    fill = np.zeros(x.shape[0], dtype=bool)
    for a, b in zip(starts[short], stops[short], strict=True):
        fill[a:b] = True
    if not fill.any():
        return x, 0
    good = np.flatnonzero(~bad)
    out = x.copy()
    out[fill] = np.interp(np.flatnonzero(fill), good, x[good])
    return out, int(np.count_nonzero(fill))


def moving_average(x: np.ndarray, length: float, *, causal: bool = False) -> np.ndarray:
    """Mean of the linear interpolant of ``x`` over a window ``length`` samples long.

    Centred (zero-phase) by default; ``causal`` puts the window behind each sample, so an
    output never depends on a later input. Samples whose window leaves the data are NaN.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if length <= 1.0:
        return x.copy()
    out = np.full(n, np.nan)
    if n < 2 or length > n - 1:
        return out
    # cumulative trapezoid integral F[j] = integral of the interpolant from 0 to j
    cum = np.empty(n)
    cum[0] = 0.0
    np.cumsum(0.5 * (x[1:] + x[:-1]), out=cum[1:])
    lo_off, hi_off = (-length, 0.0) if causal else (-0.5 * length, 0.5 * length)
    hi = _shifted_integral(cum, x, hi_off)
    lo = _shifted_integral(cum, x, lo_off)
    out[:] = (hi - lo) / length
    return out


def moving_average_varying(
    x: np.ndarray, length: np.ndarray, *, causal: bool = False
) -> np.ndarray:
    """:func:`moving_average` with a window length (in samples) per output sample."""
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    out = np.full(n, np.nan)
    if n < 2:
        return out
    cum = np.empty(n)
    cum[0] = 0.0
    np.cumsum(0.5 * (x[1:] + x[:-1]), out=cum[1:])
    k = np.arange(n, dtype=np.float64)
    lo, hi = (k - length, k) if causal else (k - 0.5 * length, k + 0.5 * length)
    inside = (lo >= 0.0) & (hi <= n - 1)
    out[inside] = _gathered_integral(cum, x, hi[inside]) - _gathered_integral(cum, x, lo[inside])
    out[inside] /= length[inside]
    return out


def _gathered_integral(cum: np.ndarray, x: np.ndarray, pos: np.ndarray) -> np.ndarray:
    j = np.minimum(np.floor(pos).astype(np.int64), x.shape[0] - 2)
    f = pos - j
    out: np.ndarray = cum[j] + x[j] * f + 0.5 * (x[j + 1] - x[j]) * f * f
    return out


def _shifted_integral(cum: np.ndarray, x: np.ndarray, offset: float) -> np.ndarray:
    """F(k + offset) for every sample k (NaN outside the data). The window length is
    the same for every sample, so the fractional part is too: plain shifted slices."""
    n = x.shape[0]
    whole = int(np.floor(offset))
    frac = offset - whole
    out = np.full(n, np.nan)
    start = max(0, -whole)
    stop = min(n, n - whole - (1 if frac > 0.0 else 0))
    if stop <= start:
        return out
    j0, j1 = start + whole, stop + whole
    base = x[j0:j1]
    out[start:stop] = cum[j0:j1] + base * frac
    if frac > 0.0:
        out[start:stop] += 0.5 * (x[j0 + 1 : j1 + 1] - base) * frac * frac
    return out


def fundamentals_of(lines_hz: Sequence[float], *, tolerance: float = 0.02) -> tuple[float, ...]:
    """The fewest fundamentals whose harmonics cover ``lines_hz`` (relative ``tolerance``).

    A one-period comb at ``f`` also zeroes ``2f, 3f, …``, so lines that are harmonics of a
    lower one need no filter of their own.
    """
    found: list[float] = []
    for f in sorted(float(v) for v in lines_hz if np.isfinite(v) and v > 0):
        if not any(abs(f / g - round(f / g)) < tolerance for g in found):
            found.append(f)
    return tuple(found)


def estimate_fundamental_hz(
    x: np.ndarray,
    fs_hz: float,
    *,
    band_hz: tuple[float, float] = (8.0, 200.0),
    min_prominence: float = 30.0,
) -> float | None:
    """The frequency of the strongest spectral line in ``band_hz``, or None if none stands out.

    Welch periodogram of ``x`` high-passed (a 0.2 s moving average subtracted, so step
    responses do not leak into the band); a line is a local maximum whose power exceeds
    ``min_prominence`` times the median power within ±5 Hz of it (so the broad hump of a
    limit cycle's harmonics is not a line, and does not hide one). The lower band edge,
    8 Hz, keeps a low-frequency oscillation of the loop from being taken for the pump
    (whose fundamental is 23 Hz on the paper's rig). The peak is refined on the
    Hann-windowed spectrum of the whole block (zero-padded FFT and a parabola on the log
    magnitude), which gives the frequency to about a mHz on 10 s of data. If the peak is
    a harmonic of a line at f/2 that also stands out (the shaft line of an unbalanced
    pump), f/2 is returned.
    """
    x = np.asarray(x, dtype=np.float64)
    n = x.shape[0]
    if n < 256 or not np.all(np.isfinite(x)):
        return None
    hp = x - _smooth_edges(x, 0.2 * fs_hz)
    nper = int(min(n, max(256, 2 ** int(np.log2(4 * fs_hz)))))
    freqs, power, _, _ = welch(hp, rate_hz=fs_hz, nperseg=nper)
    sel = (freqs >= band_hz[0]) & (freqs <= min(band_hz[1], 0.45 * fs_hz))
    if np.count_nonzero(sel) < 8:
        return None
    df = float(freqs[1] - freqs[0])
    idx = np.flatnonzero(sel)
    inner = idx[1:-1]
    local_max = inner[(power[inner] >= power[inner - 1]) & (power[inner] >= power[inner + 1])]
    candidates = local_max[np.argsort(power[local_max])[::-1][:12]]
    # the candidates' floors in one pass (one median each cost ~1 ms of a sweep's point)
    floors = local_floors(power, candidates, halfwidth_bins=_reach(df), guard_bins=2)
    lines = [
        int(j)
        for j, floor in zip(candidates, floors, strict=True)
        if _is_line(power, int(j), idx, df, min_prominence, floor=float(floor))
    ]
    if not lines:
        return None
    peak = lines[0]
    f0 = _refine_peak(hp, fs_hz, float(freqs[peak]), df)
    half = f0 / 2.0
    if half >= band_hz[0]:
        j = int(np.argmin(np.abs(freqs - half)))
        j = j - 1 + int(np.argmax(power[j - 1 : j + 2]))
        if _is_line(power, j, idx, df, min_prominence):
            return _refine_peak(hp, fs_hz, float(freqs[j]), df)
    return f0


def _reach(df_hz: float) -> int:
    """±5 Hz in bins: the neighbourhood whose median is a line's floor."""
    return max(4, int(5.0 / df_hz))


def _is_line(
    power: np.ndarray,
    j: int,
    band: np.ndarray,
    df_hz: float,
    min_prominence: float,
    *,
    floor: float | None = None,
) -> bool:
    """A local maximum inside the band, ``min_prominence`` times above the median power
    within ±5 Hz of it (its own ±2 bins left out): a line, not the slope of a spectrum.
    ``floor``: that median, when the caller has it (:func:`local_floors`; NaN: none)."""
    if j <= band[0] or j >= band[-1] or power[j] < power[j - 1] or power[j] < power[j + 1]:
        return False
    if floor is None:
        floor = float(
            local_floors(power, np.array([j]), halfwidth_bins=_reach(df_hz), guard_bins=2)[0]
        )
    if floor != floor:  # no neighbour
        floor = 0.0
    return bool(power[j] > min_prominence * max(floor, float(np.finfo(float).tiny)))


def _smooth_edges(x: np.ndarray, length: float) -> np.ndarray:
    """Centred moving average with the edges filled by the nearest valid value."""
    out = moving_average(x, min(length, x.shape[0] / 4.0))
    good = np.flatnonzero(np.isfinite(out))
    if good.size == 0:
        return np.full_like(x, float(np.mean(x)))
    out[: good[0]] = out[good[0]]
    out[good[-1] + 1 :] = out[good[-1]]
    return out


def _refine_peak(x: np.ndarray, fs_hz: float, guess_hz: float, width_hz: float) -> float:
    """The maximum of the Hann-windowed spectrum within ``guess_hz`` ± ``width_hz``: a
    16× zero-padded FFT, then a parabola through the log magnitudes around its peak bin
    (the Hann main lobe is close to a Gaussian there, so the residual bias is far below a
    padded bin)."""
    n = x.shape[0]
    xw = (x - x.mean()) * np.hanning(n)
    nfft = 1 << int(np.ceil(np.log2(16 * n)))
    mag = np.abs(np.fft.rfft(xw, nfft))
    df = fs_hz / nfft
    lo = max(1, int(np.floor((guess_hz - width_hz) / df)))
    hi = min(mag.shape[0] - 2, int(np.ceil((guess_hz + width_hz) / df)))
    if hi <= lo:
        return guess_hz
    j = lo + int(np.argmax(mag[lo : hi + 1]))
    y0, y1, y2 = np.log(mag[j - 1 : j + 2] + np.finfo(float).tiny)
    curve = y0 - 2.0 * y1 + y2
    shift = 0.5 * (y0 - y2) / curve if curve < 0 else 0.0
    return float((j + np.clip(shift, -0.5, 0.5)) * df)


def plan_removal(
    x: np.ndarray,
    runs: Sequence[slice],
    fs_hz: float,
    *,
    lines_hz: Sequence[float] = (),
    lowpass_hz: float | None = 20.0,
    band_hz: tuple[float, float] = (8.0, 200.0),
    max_estimate_s: float = 20.0,
    block_s: float = 4.0,
    probes: int = 9,
    steady_tolerance: float = 0.003,
) -> RippleRemoval:
    """Decide how to remove the pump lines from ``x`` (see the module docstring).

    The pump speed is probed in ``probes`` blocks of ``block_s`` spread over the data: if
    the fundamental found there varies by more than ``steady_tolerance`` (relative), it is
    tracked block by block and the comb's period follows it (also when ``lines_hz`` are
    given: one set of lines cannot fit a changing speed). ``lowpass_hz=None``: when no
    line is given or found, remove nothing.
    """
    given = fundamentals_of(lines_hz)
    blocks = _blocks(runs, int(block_s * fs_hz))
    if len(blocks) > probes:
        picks = np.linspace(0, len(blocks) - 1, probes).round().astype(int)
        probe_blocks = [blocks[i] for i in sorted(set(picks.tolist()))]
    else:
        probe_blocks = blocks
    band = (min(band_hz[0], *given) * 0.9, band_hz[1]) if given else band_hz
    probed = {
        (b.start, b.stop): estimate_fundamental_hz(x[b], fs_hz, band_hz=band) for b in probe_blocks
    }
    found = np.array([f for f in probed.values() if f is not None])
    varies = found.size >= 2 and float(np.ptp(found)) > steady_tolerance * float(np.median(found))
    if varies:
        # a probed block is not estimated twice: on a short log every block is a probe
        tracked = [
            (b, probed[b.start, b.stop])
            if (b.start, b.stop) in probed
            else (b, estimate_fundamental_hz(x[b], fs_hz, band_hz=band))
            for b in blocks
        ]
        points = [(b.start + (b.stop - b.start) // 2, f) for b, f in tracked if f is not None]
        return RippleRemoval(
            RemovalKind.TRACKED,
            fundamentals_hz=(float(np.median([f for _, f in points])),),
            track_index=tuple(int(i) for i, _ in points),
            track_hz=tuple(float(f) for _, f in points),
        )
    if given:
        return RippleRemoval(RemovalKind.GIVEN, fundamentals_hz=given)
    if runs:
        longest = max(runs, key=lambda r: r.stop - r.start)
        # 20 s give the line to a few mHz and keep an hour-long log cheap
        stop = min(longest.stop, longest.start + int(max_estimate_s * fs_hz))
        f0 = estimate_fundamental_hz(x[longest.start : stop], fs_hz, band_hz=band_hz)
        if f0 is not None:
            return RippleRemoval(RemovalKind.ESTIMATED, fundamentals_hz=(float(f0),))
    if lowpass_hz is None:
        return RippleRemoval(RemovalKind.NONE)
    return RippleRemoval(RemovalKind.LOWPASS, lowpass_hz=lowpass_hz)


def _blocks(runs: Sequence[slice], size: int) -> list[slice]:
    """Consecutive blocks of ``size`` samples inside the runs (each run's tail dropped)."""
    out: list[slice] = []
    for run in runs:
        for a in range(run.start, run.stop - size + 1, size):
            out.append(slice(a, a + size))
    return out


def apply_removal(
    x: np.ndarray,
    runs: Sequence[slice],
    fs_hz: float,
    removal: RippleRemoval,
    *,
    causal: bool = False,
) -> np.ndarray:
    """``x`` with the lines removed, each run filtered on its own; NaN outside the runs
    and where a window would reach past a run's end."""
    out = np.full(x.shape[0], np.nan)
    if removal.kind is RemovalKind.TRACKED:
        track_i = np.asarray(removal.track_index, dtype=np.float64)
        track_p = fs_hz / np.asarray(removal.track_hz, dtype=np.float64)
        for run in runs:
            length = np.interp(np.arange(run.start, run.stop, dtype=np.float64), track_i, track_p)
            out[run] = moving_average_varying(x[run], length, causal=causal)
        return out
    for run in runs:
        y = np.asarray(x[run], dtype=np.float64)
        lo, hi = 0, y.shape[0]
        for period_s in removal.periods_s:
            part = moving_average(y[lo:hi], period_s * fs_hz, causal=causal)
            y = np.full(y.shape[0], np.nan)
            y[lo:hi] = part
            good = np.flatnonzero(np.isfinite(part))
            if good.size == 0:
                break
            lo, hi = lo + int(good[0]), lo + int(good[-1]) + 1
        out[run] = y
    return out
