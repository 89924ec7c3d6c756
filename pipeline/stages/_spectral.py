"""Spectral helpers shared by the harmonics, chattering and limit-cycle stages.

Everything here works on float seconds and plain arrays and respects gaps: a log is cut
into *segments* (the log's gap-free segments, :mod:`pipeline.timebase`, cut where a
column is not finite),
filters and Welch estimates run on each segment on its own (so a gap or the end of the
log never rings into the result), and least-squares sinusoid fits use the true sample
times, so they need no uniform grid at all.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.timebase import Timebase

from . import _iir
from ._fminbound import minimize_bounded

__all__ = [
    "HarmonicFit",
    "Segments",
    "band_mask",
    "butter_sos",
    "correlate_valid",
    "excerpt",
    "fit_harmonics",
    "hann",
    "harmonic_waveform_pp",
    "line_mask",
    "local_floor_ratio",
    "local_floor_ratios",
    "local_floors",
    "periodogram_hann",
    "refine_fundamental",
    "segments_of",
    "sos_filter_segments",
    "welch",
    "welch_segments",
]

#: A segment is a half-open index range ``(start, stop)`` into the log's arrays.
Segments = list[tuple[int, int]]


def segments_of(
    timebase: Timebase,
    *columns: np.ndarray,
    time_ns: np.ndarray | None = None,
    start: int = 0,
    stop: int | None = None,
    min_samples: int = 2,
) -> Segments:
    """The log's gap-free segments (``timebase``) cut where any of ``columns`` is not
    finite: of the state's ``[start, stop)`` (indices from ``start``), or, given its
    ``time_ns``, of a series stamped on its own (:meth:`Timebase.project`)."""
    valid = None
    for col in columns:
        finite = np.isfinite(col)
        valid = finite if valid is None else valid & finite
    if time_ns is not None:
        found = timebase.project(time_ns, valid, min_samples=min_samples)
    else:
        found = timebase.where(valid, start=start, stop=stop, min_samples=min_samples)
    return [(s.start, s.stop) for s in found]


def excerpt(segments: Segments, *, max_samples: int, piece_samples: int) -> Segments:
    """At most ``max_samples`` of the segments, as evenly spread pieces (for long logs)."""
    total = sum(e - s for s, e in segments)
    if total <= max_samples:
        return list(segments)
    pieces: Segments = []
    for s, e in segments:
        k = (e - s) // piece_samples
        pieces.extend((s + i * piece_samples, s + (i + 1) * piece_samples) for i in range(k))
    keep = max(1, max_samples // piece_samples)
    if not pieces:
        return sorted(segments, key=lambda se: se[0] - se[1])[:1]
    idx = np.unique(np.linspace(0, len(pieces) - 1, num=min(keep, len(pieces))).astype(int))
    return [pieces[i] for i in idx]


def sos_filter_segments(
    x: np.ndarray, segments: Segments, sos: np.ndarray, *, min_samples: int | None = None
) -> tuple[np.ndarray, Segments]:
    """Zero-phase ``sos`` filtering of each segment; too-short segments are dropped."""
    out = np.full(x.shape, np.nan)
    pad = 3 * (2 * sos.shape[0] + 1)
    need = max(pad + 1, min_samples or 0)
    kept: Segments = []
    for s, e in segments:
        if e - s < need:
            continue
        out[s:e] = _iir.sosfiltfilt(sos, x[s:e])
        kept.append((s, e))
    return out, kept


def butter_sos(
    order: int, cutoff_hz: float | tuple[float, float], btype: str, rate_hz: float
) -> np.ndarray:
    """``scipy.signal.butter(order, cutoff_hz, btype, fs=rate_hz, output="sos")``
    (:func:`pipeline.stages._iir.butter`), designed once per process for each set of
    arguments (a copy, so that a caller may change it). The stages ask for the same few
    filters for every log of a campaign or a sweep."""
    return _butter_sos(order, cutoff_hz, btype, rate_hz).copy()


@functools.lru_cache(maxsize=256)
def _butter_sos(
    order: int, cutoff_hz: float | tuple[float, float], btype: str, rate_hz: float
) -> np.ndarray:
    return _iir.butter(order, cutoff_hz, btype, rate_hz)


def notch_sos(rate_hz: float, freqs_hz: Sequence[float], halfwidth_hz: float) -> np.ndarray:
    """A cascade of second-order band-stops, one per line below Nyquist."""
    sections = []
    for f in freqs_hz:
        lo, hi = f - halfwidth_hz, f + halfwidth_hz
        if lo <= 0 or hi >= 0.5 * rate_hz:
            continue
        sections.append(butter_sos(1, (lo, hi), "bandstop", rate_hz))
    if not sections:
        return np.empty((0, 6))
    return np.vstack(sections)


def welch(
    x: np.ndarray, *, rate_hz: float, nperseg: int, y: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None]:
    """``(f, Pxx, Pyy, Pxy)``: ``scipy.signal.welch`` of ``x`` (and of ``y``, and
    ``scipy.signal.csd(x, y)``) with its defaults: a periodic Hann window, 50 % overlap,
    each segment's mean removed, one-sided densities (the same numbers to rounding). One
    FFT of each signal's segments serves all three: scipy takes one for ``welch`` and two
    for ``csd``, through a general short-time FFT whose set-up costs more than these
    transforms (a ~2 ms a call on the 4 s blocks the ripple probe looks at)."""
    step = nperseg - nperseg // 2
    window = _hann(nperseg)
    scale = 1.0 / (rate_hz * float(np.sum(window * window)))

    def spectra(v: np.ndarray) -> np.ndarray:
        frames = np.lib.stride_tricks.sliding_window_view(v, nperseg)[::step]
        frames = frames - frames.mean(axis=1, keepdims=True)
        return np.fft.rfft(frames * window, axis=1)

    fx = spectra(np.asarray(x, dtype=np.float64))
    twice = slice(1, None if nperseg % 2 else -1)  # one-sided: all but DC and Nyquist
    pxx = np.mean(fx.real**2 + fx.imag**2, axis=0) * scale
    pxx[twice] *= 2
    f = np.fft.rfftfreq(nperseg, 1.0 / rate_hz)
    if y is None:
        return f, pxx, None, None
    fy = spectra(np.asarray(y, dtype=np.float64))
    pyy = np.mean(fy.real**2 + fy.imag**2, axis=0) * scale
    pxy = np.mean(np.conj(fx) * fy, axis=0) * scale
    pyy[twice] *= 2
    pxy[twice] *= 2
    return f, pxx, pyy, pxy


@functools.lru_cache(maxsize=16)
def _hann(n: int) -> np.ndarray:
    return hann(n, sym=False)


def hann(n: int, *, sym: bool = True) -> np.ndarray:
    """The Hann window of ``n`` samples: ``scipy.signal.windows.hann(n)`` (symmetric, zero
    at both ends), or with ``sym=False`` ``scipy.signal.get_window("hann", n)`` (periodic:
    the first ``n`` of ``n + 1``, for spectra). The same numbers: 0.5 + 0.5·cos of
    ``linspace(-π, π)``, as scipy's general cosine window computes them."""
    if n <= 1:
        return np.ones(max(n, 0))
    m = n if sym else n + 1
    window: np.ndarray = 0.5 + 0.5 * np.cos(np.linspace(-np.pi, np.pi, m))
    return window if sym else window[:-1]


def periodogram_hann(frames: np.ndarray, *, rate_hz: float) -> tuple[np.ndarray, np.ndarray]:
    """``(f, Pxx)``: ``scipy.signal.periodogram(frames, fs=rate_hz, window="hann",
    detrend="linear", axis=-1)``: each row's least-squares line removed, a periodic Hann
    taper, one-sided density (bar²/Hz for bar) scaled by 1/(fs·Σw²), all bins but DC and
    (for an even length) Nyquist doubled."""
    x = np.asarray(frames, dtype=np.float64)
    n = x.shape[-1]
    t = np.arange(n, dtype=np.float64) - 0.5 * (n - 1)
    mean = x.mean(axis=-1, keepdims=True)
    slope = (x @ t)[..., None] / float(t @ t) if n > 1 else np.zeros_like(mean)
    window = _hann(n)
    spec = np.fft.rfft((x - mean - slope * t) * window, axis=-1)
    pxx = (spec.real**2 + spec.imag**2) / (rate_hz * float(np.sum(window * window)))
    pxx[..., 1 : None if n % 2 else -1] *= 2
    return np.fft.rfftfreq(n, 1.0 / rate_hz), pxx


def correlate_valid(m: np.ndarray, r: np.ndarray) -> np.ndarray:
    """``scipy.signal.correlate(m, r, mode="valid")`` of 1-D real arrays, len(m) >=
    len(r): ``out[k] = Σ_n m[n + k]·r[n]`` for k = 0 .. len(m) - len(r). Direct sums
    (``np.correlate``) while they cost less than an FFT of the whole, as scipy chooses;
    above that by FFT (the same numbers to rounding)."""
    m = np.asarray(m, dtype=np.float64)
    r = np.asarray(r, dtype=np.float64)
    n_out = m.size - r.size + 1
    if n_out * r.size <= _DIRECT_MACS:
        out: np.ndarray = np.correlate(m, r, mode="valid")
        return out
    nfft = 1 << (m.size + r.size - 2).bit_length()
    full = np.fft.irfft(np.fft.rfft(m, nfft) * np.fft.rfft(r[::-1], nfft), nfft)
    return full[r.size - 1 : r.size - 1 + n_out]


#: Above this many multiply-adds an FFT correlation is cheaper (measured: ~4 M).
_DIRECT_MACS = 4_000_000


def welch_segments(
    x: np.ndarray,
    segments: Segments,
    *,
    rate_hz: float,
    nperseg: int,
    y: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None, np.ndarray | None, int] | None:
    """Welch auto-spectra (and cross-spectrum with ``y``) averaged over segments.

    Returns ``(f, Pxx, Pyy, Pxy, n_averages)`` (one-sided densities, Hann window, 50 %
    overlap, constant detrend), or None when no segment holds ``nperseg`` samples.
    """
    pxx_sum: np.ndarray | None = None
    pyy_sum: np.ndarray | None = None
    pxy_sum: np.ndarray | None = None
    f = np.empty(0)
    weight = 0
    for s, e in segments:
        n = e - s
        if n < nperseg:
            continue
        k = 1 + (n - nperseg) // (nperseg // 2)  # Welch averages in this segment
        f, pxx, pyy, pxy = welch(
            x[s:e], rate_hz=rate_hz, nperseg=nperseg, y=None if y is None else y[s:e]
        )
        pxx_sum = pxx * k if pxx_sum is None else pxx_sum + pxx * k
        if pyy is not None and pxy is not None:
            pyy_sum = pyy * k if pyy_sum is None else pyy_sum + pyy * k
            pxy_sum = pxy * k if pxy_sum is None else pxy_sum + pxy * k
        weight += k
    if pxx_sum is None:
        return None
    pyy = None if pyy_sum is None else pyy_sum / weight
    pxy = None if pxy_sum is None else pxy_sum / weight
    return f, pxx_sum / weight, pyy, pxy, weight


def line_mask(f: np.ndarray, lines_hz: Sequence[float], halfwidth_hz: float) -> np.ndarray:
    """True for frequencies within ``halfwidth_hz`` of any line."""
    mask = np.zeros(f.shape, dtype=bool)
    for line in lines_hz:
        mask |= np.abs(f - line) <= halfwidth_hz
    return mask


def band_mask(f: np.ndarray, lo_hz: float, hi_hz: float) -> np.ndarray:
    return (f >= lo_hz) & (f <= hi_hz)


def local_floor_ratio(
    psd: np.ndarray, i: int, *, halfwidth_bins: int, guard_bins: int, stride: int = 1
) -> float:
    """``psd[i]`` over the median of its neighbourhood without the peak's own bins.

    ``stride`` > 1 samples the neighbourhood of a zero-padded spectrum at its true
    resolution, so that the nulls between window sidelobes do not lower the floor."""
    lo, hi = max(0, i - halfwidth_bins), min(psd.size, i + halfwidth_bins + 1)
    left = psd[lo : max(lo, i - guard_bins)][::-1][::stride]
    neigh = np.concatenate((left, psd[i + guard_bins + 1 : hi][::stride]))
    if neigh.size == 0:
        return float("nan")
    floor = float(np.median(neigh))
    if floor <= 0:
        return float("inf") if psd[i] > 0 else float("nan")
    return float(psd[i] / floor)


def local_floors(
    psd: np.ndarray, idx: np.ndarray, *, halfwidth_bins: int, guard_bins: int
) -> np.ndarray:
    """The median of ``psd`` over each bin's neighbourhood ``[i - halfwidth_bins, i -
    guard_bins)`` and ``(i + guard_bins, i + halfwidth_bins]`` (cut at the spectrum's ends;
    NaN where that is empty): the same numbers as one median a bin, from one 2-D gather
    for the bins whose neighbourhood fits in the spectrum."""
    idx = np.asarray(idx, dtype=np.intp)
    out = np.full(idx.size, np.nan)
    offsets = np.arange(-halfwidth_bins, halfwidth_bins + 1)
    offsets = offsets[np.abs(offsets) > guard_bins]
    inner = (idx >= halfwidth_bins) & (idx + halfwidth_bins < psd.size)
    if offsets.size and inner.any():
        out[inner] = np.median(psd[idx[inner, None] + offsets[None, :]], axis=1)
    for j in np.flatnonzero(~inner):
        i = int(idx[j])
        lo, hi = max(0, i - halfwidth_bins), min(psd.size, i + halfwidth_bins + 1)
        neigh = np.concatenate((psd[lo : max(lo, i - guard_bins)], psd[i + guard_bins + 1 : hi]))
        if neigh.size:
            out[j] = float(np.median(neigh))
    return out


def local_floor_ratios(
    psd: np.ndarray, idx: np.ndarray, *, halfwidth_bins: int, guard_bins: int, stride: int = 1
) -> np.ndarray:
    """:func:`local_floor_ratio` of every bin in ``idx``, the same numbers in one pass.

    A stage that looks for the strongest significant peak may test hundreds of peaks
    (every one, on a log with no line at all); one median a peak in Python cost ~0.1 s a
    20 s log. Bins whose neighbourhood fits in the spectrum share one offset pattern and
    get their medians from one 2-D gather; the few near an edge go one by one."""
    offsets = np.arange(-halfwidth_bins, halfwidth_bins + 1)
    left = offsets[: max(0, halfwidth_bins - guard_bins)][::-1][::stride]
    offsets = np.concatenate((left, offsets[halfwidth_bins + guard_bins + 1 :][::stride]))
    idx = np.asarray(idx, dtype=np.intp)
    out = np.empty(idx.size)
    inner = (idx >= halfwidth_bins) & (idx + halfwidth_bins < psd.size)
    if offsets.size and inner.any():
        peak = psd[idx[inner]]
        floor = np.median(psd[idx[inner, None] + offsets[None, :]], axis=1)
        with np.errstate(divide="ignore", invalid="ignore"):
            ratio = peak / floor
        ratio[floor <= 0] = np.where(peak[floor <= 0] > 0, np.inf, np.nan)
        out[inner] = ratio
    for j in np.flatnonzero(~inner | (offsets.size == 0)):
        out[j] = local_floor_ratio(
            psd, int(idx[j]), halfwidth_bins=halfwidth_bins, guard_bins=guard_bins, stride=stride
        )
    return out


@dataclass(frozen=True)
class HarmonicFit:
    """Least-squares fit of ``c + Σ_k A_k cos(2π k f0 t + φ_k)`` (k = 1..orders)."""

    fundamental_hz: float
    orders: tuple[int, ...]
    amplitudes: np.ndarray  # one per order, same unit as the data
    phases_rad: np.ndarray
    residual_rms: float
    explained: float  # sum of squares the sinusoids explain


def _unit_phasor(phase_rad: np.ndarray) -> np.ndarray:
    """``exp(1j * phase_rad)``, as cos + i sin into one complex array: numpy's complex
    ``exp`` takes the general path (an ``exp`` of the real part too), ~1.7x the time of
    the two real functions, and the harmonic fits evaluate it dozens of times a log."""
    phase = np.asarray(phase_rad, dtype=np.float64).ravel()
    out = np.empty(phase.size, dtype=np.complex128)
    parts = out.view(np.float64).reshape(-1, 2)
    np.cos(phase, out=parts[:, 0])
    np.sin(phase, out=parts[:, 1])
    return out


def _design(t_s: np.ndarray, f0_hz: float, orders: Sequence[int], trend: bool) -> np.ndarray:
    """Columns 1, (t − t̄), cos kωt, sin kωt; the harmonics by complex powers of e^{iωt}
    (one exponential for all orders: the fit is evaluated many times by the search)."""
    n_lead = 2 if trend else 1
    a = np.empty((t_s.size, n_lead + 2 * len(orders)))
    a[:, 0] = 1.0
    if trend:
        a[:, 1] = t_s - t_s.mean()
    z1 = _unit_phasor(2 * np.pi * f0_hz * (t_s - t_s[0] if t_s.size else t_s))
    want = {k: i for i, k in enumerate(orders)}
    z = np.ones_like(z1)
    for k in range(1, max(orders, default=0) + 1):
        z = z * z1
        if k in want:
            j = n_lead + 2 * want[k]
            a[:, j] = z.real
            a[:, j + 1] = z.imag
    return a


def fit_harmonics(
    t_s: np.ndarray,
    x: np.ndarray,
    f0_hz: float,
    *,
    orders: Sequence[int],
    trend: bool = False,
) -> HarmonicFit:
    """Linear least squares at a fixed fundamental (IEEE 1057 three-parameter fit, extended
    to a harmonic series). Times need not be uniform: gaps are simply absent rows.

    Phases refer to the first sample's time ``t_s[0]``."""
    orders = tuple(orders)
    a = _design(t_s, f0_hz, orders, trend)
    # Normal equations: the columns are close to orthogonal over a period or more, so the
    # small Gram matrix is well conditioned; fall back to lstsq when it is singular.
    gram = a.T @ a
    try:
        coef = np.linalg.solve(gram, a.T @ x)
        if not np.all(np.isfinite(coef)):
            raise np.linalg.LinAlgError
    except np.linalg.LinAlgError:
        coef, *_ = np.linalg.lstsq(a, x, rcond=None)
    base = 2 if trend else 1
    c = coef[base::2]
    s = coef[base + 1 :: 2]
    sinus = a[:, base:] @ coef[base:]
    resid = x - a[:, :base] @ coef[:base] - sinus
    return HarmonicFit(
        fundamental_hz=float(f0_hz),
        orders=orders,
        amplitudes=np.hypot(c, s),
        phases_rad=np.arctan2(-s, c),
        residual_rms=float(np.sqrt(np.mean(resid**2))),
        explained=float(np.sum(sinus**2)),
    )


def refine_fundamental(
    t_s: np.ndarray,
    x: np.ndarray,
    f_guess_hz: float,
    *,
    orders: Sequence[int],
    search_hz: float,
    xatol_hz: float = 1e-5,
) -> float:
    """Fundamental that maximises the power a harmonic series explains (IEEE 1057 four-
    parameter fit, by search): a grid on the fundamental alone (spacing 1/8 of its main
    lobe) over ``f_guess_hz ± search_hz``, then Brent on the fit of all orders."""
    span_s = float(t_s[-1] - t_s[0]) if t_s.size > 1 else 0.0
    if span_s <= 0:
        return f_guess_hz
    step = 1.0 / (8.0 * span_s)
    n_grid = max(1, int(np.ceil(search_hz / step)))
    grid = f_guess_hz + step * np.arange(-n_grid, n_grid + 1)
    tt = t_s - t_s[0]
    xc = x - x.mean()
    # |Σ x e^{-iωt}|² along the grid: one complex multiply a grid point (e^{-iΔω t}).
    z = _unit_phasor(-2 * np.pi * grid[0] * tt)
    dz = _unit_phasor(-2 * np.pi * step * tt)
    power = np.empty(grid.size)
    for i in range(grid.size):
        power[i] = np.hypot(xc @ z.real, xc @ z.imag)  # two real dots: far faster than a mixed one
        z = z * dz
    power[grid <= 0] = -1.0
    best = float(grid[int(np.argmax(power))])
    res = minimize_bounded(
        lambda f: -fit_harmonics(t_s, x, f, orders=orders).explained,
        (best - step, best + step),
        xatol=xatol_hz,
    )
    return res.x if res.success else best


def harmonic_waveform_pp(fit: HarmonicFit, *, points: int = 1024) -> float:
    """Peak-to-peak of the fitted periodic waveform over one period (noise-free ripple)."""
    phase = np.linspace(0.0, 2 * np.pi, points, endpoint=False)
    wave = np.zeros(points)
    for k, amp, ph in zip(fit.orders, fit.amplitudes, fit.phases_rad, strict=True):
        wave += amp * np.cos(k * phase + ph)
    return float(wave.max() - wave.min())
