"""Stage 4: the pump's pressure harmonics.

The paper's pump has two pistons in anti-phase (eq 12, q ∝ |sin ωt|), so the pressure
ripple's fundamental is twice the shaft frequency and its harmonics are multiples of that
(23 Hz on the paper's rig, section VIII). This stage finds the fundamental, the amplitude
of each order, the ripple's peak-to-peak and THD, follows the fundamental over time, and
asks whether the voltage could have made the line (the paper's point: the 23 Hz is the
pump, not chattering).

The pump's whole line family: pistons that are not quite equal add lines at the orders
of the *shaft* frequency f/n (n pistons: f/2 for two, f/3 and 2f/3 for three), which a
later stage would otherwise take for a limit cycle. ``fundamental_hz`` stays the piston
line f; ``shaft_hz`` = f/n, with n from the log's ``pump_pistons`` metadata when it says,
else found (the largest n ≤ ``max_pistons`` with a line at f/n), else
``pulses_per_rev``; the shaft-order lines found are reported in ``shaft_lines`` and
included in :meth:`PumpHarmonics.line_frequencies_hz`, so that settling, delay and the
limit-cycle stage remove them with the rest.

For a renderer the result also carries the PSD the lines were found in (``psd``) and a
spectrogram of the pressure (``spectrogram``, computed on first access; windows of
``spectrogram_window_s``, at most ``spectrogram_max_windows``, up to
``spectrogram_max_hz``): a viewer or a page draws these and computes none of its own.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Self

import numpy as np

from pipeline.log import TrialLog
from pipeline.stages._check import Check, Status
from pipeline.stages._iir import sosfreqz
from pipeline.stages._pressure_spectra import LazySpectrogram, PressurePsd, Spectrogram
from pipeline.stages._result import build
from pipeline.stages._spectral import (
    Segments,
    butter_sos,
    excerpt,
    fit_harmonics,
    hann,
    harmonic_waveform_pp,
    local_floor_ratios,
    refine_fundamental,
    segments_of,
    sos_filter_segments,
    welch_segments,
)
from trials.wording import amount

from ._pump_family import (
    Harmonic,
    ShaftLine,
    SpeedSegment,
    TrackPoint,
    centre_span,
    finite_or_none,
    order_name,
    piston_count,
    shaft_amplitudes,
    shaft_dict,
    shaft_lines,
    speed_segments_of,
    window_amplitudes,
)

__all__ = [
    "Harmonic",
    "HarmonicsParams",
    "PressurePsd",
    "PumpHarmonics",
    "ShaftLine",
    "SpeedSegment",
    "TrackPoint",
    "pump_harmonics",
]


@dataclass(frozen=True)
class HarmonicsParams:
    """Parameters of :func:`pump_harmonics` (defaults cover 8–80 Hz pressure lines)."""

    #: Band searched for the fundamental (pressure line, not shaft), Hz.
    band_hz: tuple[float, float] = (8.0, 80.0)
    #: Orders fitted (1 = fundamental); orders at or above Nyquist are left out.
    orders: int = 6
    #: Pressure pulses per shaft revolution: 2 for the paper's two-piston pump. Used when
    #: the log has no ``pump_pistons`` metadata and no shaft-order line is found.
    pulses_per_rev: int = 2
    #: Largest piston count tried when looking for shaft-order lines at f/n.
    max_pistons: int = 5
    #: Shaft-order lines below this are not looked for (slow drift, limit cycles), Hz.
    min_shaft_hz: float = 3.0
    #: A line counts when its PSD bin exceeds the median of its ±2 Hz neighbourhood by this.
    min_line_snr: float = 20.0
    #: A fundamental smaller than this is not reported as pump ripple (a far harmonic of a
    #: large slow oscillation can stand out of the floor at micro-bar level), bar.
    min_amplitude_bar: float = 1e-3
    #: Welch resolution of the coarse search, Hz.
    psd_resolution_hz: float = 0.25
    #: Tracking: window and hop, s; at most this many windows (evenly spread).
    track_window_s: float = 2.0
    track_hop_s: float = 1.0
    max_track_windows: int = 240
    #: The speed is steady when the tracked fundamental spans (5–95 %) at most this, Hz.
    steady_tolerance_hz: float = 0.1
    #: A changing speed is cut into steady segments (neighbouring tracking windows within
    #: ``steady_tolerance_hz`` of each other) of at least this many windows, and ramps.
    min_segment_windows: int = 3
    #: Data used for the refined fundamental and the amplitude fit (centre of the log), s.
    fit_span_s: float = 30.0
    #: Data used for spectra and coherence on long logs, s.
    max_spectral_s: float = 120.0
    #: Origin verdict: the voltage explains the line when its bound reaches this fraction.
    explained_ratio_pump: float = 0.2
    #: ... and the control made it when the bound reaches this with this coherence.
    explained_ratio_control: float = 0.5
    min_coherence_control: float = 0.5
    #: The spectrogram a renderer draws: window, most windows (evenly spread), top, Hz.
    spectrogram_window_s: float = 1.0
    spectrogram_max_windows: int = 4000
    spectrogram_max_hz: float = 200.0

    def __post_init__(self) -> None:
        lo, hi = self.band_hz
        if not (
            0.0 < lo < hi
            and self.orders >= 1
            and self.psd_resolution_hz > 0.0
            and self.spectrogram_window_s > 0.0
            and self.spectrogram_max_windows >= 1
            and self.spectrogram_max_hz > 0.0
        ):
            msg = (
                "HarmonicsParams: need 0 < band low < high, orders >= 1, psd_resolution_hz > 0,"
                " spectrogram_window_s > 0, spectrogram_max_windows >= 1, spectrogram_max_hz > 0"
            )
            raise ValueError(msg)


@dataclass(frozen=True)
class PumpHarmonics:
    """Result of :func:`pump_harmonics`; ``None`` fields come with ``reason``."""

    fundamental_hz: float | None
    shaft_rpm: float | None
    ripple_pp_bar: float | None
    thd: float | None
    harmonics: tuple[Harmonic, ...]
    tracking: tuple[TrackPoint, ...]
    speed_steady: bool | None
    fundamental_range_hz: tuple[float, float] | None
    line_snr: float | None
    coherence_with_voltage: float | None
    voltage_explained_ratio: float | None
    origin: str | None  # "pump" | "control" | "undetermined"
    origin_reason: str
    reason: str | None
    params: HarmonicsParams = field(default=HarmonicsParams(), repr=False)
    shaft_hz: float | None = None
    pistons: int | None = None
    #: where ``pistons`` comes from: "metadata", "found" or "assumed" (``pulses_per_rev``)
    pistons_from: str | None = None
    shaft_lines: tuple[ShaftLine, ...] = ()
    #: the log cut into steady pump speeds and ramps (one steady segment when steady)
    speed_segments: tuple[SpeedSegment, ...] = ()
    #: the Welch PSD of the high-passed pressure the lines were searched in (not in JSON)
    psd: PressurePsd | None = field(default=None, compare=False, repr=False)
    spectrogram_source: LazySpectrogram | None = field(default=None, compare=False, repr=False)

    @property
    def spectrogram(self) -> Spectrogram | None:
        """The pressure's spectrogram (module docstring), computed on first access."""
        return None if self.spectrogram_source is None else self.spectrogram_source.get()

    def line_frequencies_hz(self) -> tuple[float, ...]:
        """The fundamental, its harmonics and the significant shaft-order lines (Hz),
        ascending; empty when no ripple was found."""
        shaft = [s.freq_hz for s in self.shaft_lines if s.significant]
        return tuple(sorted([h.freq_hz for h in self.harmonics] + shaft))

    def to_dict(self) -> dict[str, Any]:
        return {
            "fundamental_hz": finite_or_none(self.fundamental_hz),
            "shaft_hz": finite_or_none(self.shaft_hz),
            "shaft_rpm": finite_or_none(self.shaft_rpm),
            "pistons": self.pistons,
            "pistons_from": self.pistons_from,
            "shaft_lines": [shaft_dict(s) for s in self.shaft_lines],
            "speed_segments": [seg.to_dict() for seg in self.speed_segments],
            "ripple_pp_bar": finite_or_none(self.ripple_pp_bar),
            "thd": finite_or_none(self.thd),
            "harmonics": [
                {
                    "order": h.order,
                    "freq_hz": finite_or_none(h.freq_hz),
                    "amplitude_bar": finite_or_none(h.amplitude_bar),
                }
                for h in self.harmonics
            ],
            "tracking": [
                {
                    "time_s": finite_or_none(p.time_s),
                    "fundamental_hz": finite_or_none(p.fundamental_hz),
                    "amplitude_bar": finite_or_none(p.amplitude_bar),
                }
                for p in self.tracking
            ],
            "speed_steady": self.speed_steady,
            "fundamental_range_hz": (
                None if self.fundamental_range_hz is None else list(self.fundamental_range_hz)
            ),
            "line_snr": finite_or_none(self.line_snr),
            "coherence_with_voltage": finite_or_none(self.coherence_with_voltage),
            "voltage_explained_ratio": finite_or_none(self.voltage_explained_ratio),
            "origin": self.origin,
            "origin_reason": self.origin_reason,
            "reason": self.reason,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The result of :meth:`to_dict` (the parameters are not in it: the defaults)."""
        span = d["fundamental_range_hz"]
        return build(
            cls,
            d,
            harmonics=tuple(Harmonic(**h) for h in d["harmonics"]),
            tracking=tuple(TrackPoint(**p) for p in d["tracking"]),
            fundamental_range_hz=None if span is None else (span[0], span[1]),
            shaft_lines=tuple(ShaftLine(**s) for s in d["shaft_lines"]),
            speed_segments=tuple(SpeedSegment.from_dict(s) for s in d["speed_segments"]),
        )

    def to_dataframe(self) -> Any:
        """One row a harmonic of the fitted ripple: order, freq_hz, amplitude_bar."""
        import pandas as pd

        rows = [{"order": h.order, "freq_hz": h.freq_hz, "amplitude_bar": h.amplitude_bar}
                for h in self.harmonics]  # fmt: skip
        return pd.DataFrame(rows, columns=["order", "freq_hz", "amplitude_bar"])

    def checks(self) -> list[Check]:
        if self.fundamental_hz is None:
            return [Check("Pump ripple", Status.SKIP, self.reason or "no ripple found")]
        speed = f"{self.fundamental_hz:.2f} Hz (shaft {self.shaft_rpm:.0f} rpm)"
        if self.speed_steady is False and len(self.speed_segments) > 1:
            speed = f"median {self.fundamental_hz:.2f} Hz of a changing speed (see Pump speed)"
        thd = amount(100 * (self.thd or 0.0), "%", 0)
        head = f"{speed}, {self.ripple_pp_bar:.3f} bar p-p, THD {thd}"
        found = [s for s in self.shaft_lines if s.significant]
        if found and self.pistons:
            names = ", ".join(
                f"{order_name(s.order, self.pistons)} {s.freq_hz:.2f} Hz"
                f" ({amount(s.amplitude_bar, 'bar', 4)})"
                for s in found
            )
            head += f"; shaft-order lines (pump, {self.pistons} pistons): {names}"
        out = [Check("Pump ripple", Status.PASS, head)]
        if self.speed_steady is False and len(self.speed_segments) > 1:
            # a median describes neither end of a ramp: each segment as what it is
            parts = "; ".join(seg.describe(self.pistons or 2) for seg in self.speed_segments)
            out.append(Check("Pump speed", Status.WARN, f"not steady: {parts}"))
        elif self.speed_steady is False and self.fundamental_range_hz is not None:
            lo, hi = self.fundamental_range_hz
            out.append(Check("Pump speed", Status.WARN, f"varies: {lo:.2f}–{hi:.2f} Hz"))
        status = {"pump": Status.PASS, "control": Status.WARN}.get(self.origin or "", Status.SKIP)
        out.append(Check("Ripple comes from the pump", status, self.origin_reason))
        return out


def _none(
    reason: str,
    params: HarmonicsParams,
    spectra: tuple[PressurePsd | None, LazySpectrogram | None] = (None, None),
) -> PumpHarmonics:
    return PumpHarmonics(
        fundamental_hz=None,
        shaft_rpm=None,
        ripple_pp_bar=None,
        thd=None,
        harmonics=(),
        tracking=(),
        speed_steady=None,
        fundamental_range_hz=None,
        line_snr=None,
        coherence_with_voltage=None,
        voltage_explained_ratio=None,
        origin=None,
        origin_reason=reason,
        reason=reason,
        params=params,
        psd=spectra[0],
        spectrogram_source=spectra[1],
    )


def _strongest_line(
    f: np.ndarray,
    psd: np.ndarray,
    band: tuple[float, float],
    min_snr: float,
    *,
    resolution_hz: float,
) -> tuple[float, float] | None:
    """(frequency, snr) of the strongest significant local peak in the band, refined by
    a parabola through the log-PSD of the peak and its neighbours. The floor is the median
    of ±max(2 Hz, 6 bins) around the peak without the Hann main lobe (±3 bins)."""
    df = float(f[1] - f[0])
    guard = math.ceil(3 * resolution_hz / df)
    half = max(2 * guard, round(max(2.0, 6 * resolution_hz) / df))
    inb = np.flatnonzero((f >= band[0]) & (f <= band[1]))
    inb = inb[(inb > 0) & (inb < f.size - 1)]
    if inb.size == 0:
        return None
    peaks = inb[(psd[inb] >= psd[inb - 1]) & (psd[inb] > psd[inb + 1])]
    stride = max(1, round(resolution_hz / df))
    # The strongest significant peak: try peaks from the strongest down, stop at the first.
    order = peaks[np.argsort(psd[peaks])[::-1]]
    snrs = local_floor_ratios(psd, order, halfwidth_bins=half, guard_bins=guard, stride=stride)
    for i, snr in zip(order, snrs, strict=True):
        if not snr >= min_snr:
            continue
        snr = float(snr)
        a, b, c = np.log(np.maximum(psd[i - 1 : i + 2], 1e-300))
        den = a - 2 * b + c
        delta = 0.5 * (a - c) / den if den != 0 else 0.0
        return float(f[i] + np.clip(delta, -0.5, 0.5) * df), snr
    return None


def _track(
    t_s: np.ndarray,
    hp: np.ndarray,
    segs: Segments,
    rate_hz: float,
    orders: list[int],
    params: HarmonicsParams,
    *,
    min_found_frac: float = 0.0,
) -> tuple[list[TrackPoint], int]:
    """The fundamental in sliding windows, and how many windows were looked at. A caller
    that drops a tracking which found the line in fewer than ``min_found_frac`` of the
    windows gets what was found as soon as that is certain (on a log without a pump,
    most windows hold no line: half of them need not be searched)."""
    win = round(params.track_window_s * rate_hz)
    hop = max(1, round(params.track_hop_s * rate_hz))
    starts = [i for s, e in segs for i in range(s, e - win + 1, hop)]
    if not starts:
        return [], 0
    if len(starts) > params.max_track_windows:
        pick = np.linspace(0, len(starts) - 1, params.max_track_windows).astype(int)
        starts = [starts[i] for i in pick]
    nfft = 1 << math.ceil(math.log2(8 * win))  # zero padding: 8× finer peak grid
    window = hann(win)
    f = np.fft.rfftfreq(nfft, 1.0 / rate_hz)
    out: list[TrackPoint] = []
    need = min_found_frac * len(starts)
    for done, i in enumerate(starts):
        if len(out) + len(starts) - done < need:
            break
        seg = hp[i : i + win]
        spec = np.abs(np.fft.rfft((seg - seg.mean()) * window, nfft)) ** 2
        line = _strongest_line(
            f, spec, params.band_hz, params.min_line_snr, resolution_hz=rate_hz / win
        )
        if line is None:
            continue
        fit = fit_harmonics(t_s[i : i + win], seg, line[0], orders=orders[:1])
        out.append(
            TrackPoint(
                time_s=float(t_s[i + win // 2]),
                fundamental_hz=line[0],
                amplitude_bar=float(fit.amplitudes[0]),
            )
        )
    return out, len(starts)


def pump_harmonics(log: TrialLog, *, params: HarmonicsParams = HarmonicsParams()) -> PumpHarmonics:
    """The pump's ripple on ``/sprayer/state.pressure_bar``.

    Method: the pressure is high-passed (zero-phase Butterworth at half the band's lower
    edge, each gap-free segment on its own) to remove set-point steps. A Welch PSD finds
    the strongest line in ``band_hz`` standing ``min_line_snr`` above its local floor; the
    fundamental is refined by maximising the power a least-squares harmonic series
    explains (IEEE 1057 four-parameter fit, generalised to orders 1–``orders``) over up to
    ``fit_span_s`` of data; the amplitude of each order is the least-squares amplitude at
    the refined fundamental (no FFT scalloping), corrected for the high-pass gain.
    ``ripple_pp_bar`` is the peak-to-peak of the fitted waveform, ``thd`` =
    √(Σ_{k≥2} A_k²)/A_1 (IEEE 1057 / IEC 61000 "THD_F", relative to the fundamental),
    ``shaft_hz`` = f0/n and ``shaft_rpm`` = 60·``shaft_hz`` with n pistons (module
    docstring: from ``pump_pistons``, else found, else ``pulses_per_rev``); the shaft-order
    lines k·f0/n (k < 2n, not a multiple of n) get least-squares amplitudes at the shaft
    frequency and are ``significant`` when their PSD bin stands ``min_line_snr`` above the
    local floor and they reach ``min_amplitude_bar``. Tracking: the fundamental in sliding windows;
    when it is not steady the amplitudes are the medians of per-window fits.
    ``coherence_with_voltage`` is the magnitude-squared coherence of pressure and voltage
    at f0; ``voltage_explained_ratio`` bounds the valve motion the voltage's own line can
    cause (Km·U/(2πf0), eq 16, the dead zone only lowers it) against the motion the line
    shows in ``angle_meas_deg``. Below ``explained_ratio_pump`` the voltage cannot have
    made the line: its origin is the pump.
    """
    st = log.state
    if len(st) < 4 or "pressure_bar" not in st:
        return _none("fewer than 4 pressure samples", params)
    rate = log.timebase.rate_hz
    p = np.asarray(st["pressure_bar"], dtype=float)
    t_s = log.seconds(st.time_ns)
    segs = segments_of(log.timebase, p)
    nyq = 0.5 * rate
    lo_hz, hi_hz = params.band_hz[0], min(params.band_hz[1], 0.9 * nyq)
    if rate <= 0 or lo_hz >= hi_hz:
        return _none(f"sample rate {rate:.0f} Hz cannot resolve the {lo_hz:g} Hz band", params)
    orders = [k for k in range(1, params.orders + 1) if k * lo_hz < 0.95 * nyq]
    nperseg = 1 << math.ceil(math.log2(rate / params.psd_resolution_hz))
    longest = max((e - s for s, e in segs), default=0)
    while nperseg > longest and nperseg > 256:
        nperseg //= 2
    if longest < nperseg or longest < 4 * rate / lo_hz:
        return _none(f"no gap-free stretch of {4 / lo_hz:.2f} s or more in the pressure", params)

    sos = butter_sos(4, 0.5 * lo_hz, "highpass", rate)
    hp, segs = sos_filter_segments(p, segs, sos)
    spec_segs = excerpt(
        segs, max_samples=int(params.max_spectral_s * rate), piece_samples=4 * nperseg
    )
    v = np.asarray(st["voltage_v"], dtype=float) if "voltage_v" in st else None
    if v is not None and not all(np.all(np.isfinite(v[s:e])) for s, e in spec_segs):
        v = None
    w = welch_segments(hp, spec_segs, rate_hz=rate, nperseg=nperseg, y=v)
    if w is None:
        return _none("no gap-free stretch long enough for a spectrum", params)
    f, pxx, _, _, _ = w
    spectra = (
        PressurePsd(f, pxx),
        LazySpectrogram(
            st.time_ns,
            p,
            segs,
            origin_ns=log.start_ns,
            rate_hz=rate,
            window_s=params.spectrogram_window_s,
            max_windows=params.spectrogram_max_windows,
            max_hz=params.spectrogram_max_hz,
        ),
    )
    hp_rms = math.sqrt(float(np.sum(pxx[1:])) * float(f[1] - f[0]))
    if math.sqrt(2) * hp_rms < params.min_amplitude_bar:
        return _none(
            f"the pressure above {0.5 * lo_hz:g} Hz holds {hp_rms:.2g} bar rms, less than a "
            f"{params.min_amplitude_bar:g} bar line: no pump ripple",
            params,
            spectra,
        )
    line = _strongest_line(
        f, pxx, (lo_hz, hi_hz), params.min_line_snr, resolution_hz=rate / nperseg
    )
    # without a line in the average spectrum, a line in half the windows at least is one
    need = 0.5 if line is None else 0.0
    tracking, n_windows = _track(t_s, hp, segs, rate, orders, params, min_found_frac=need)
    if line is None and len(tracking) < need * n_windows:
        tracking = []  # a line in a few windows only is not a pump
    if line is None and not tracking:
        return _none(
            f"no line {params.min_line_snr:g}× above the noise floor in "
            f"{lo_hz:g}–{hi_hz:g} Hz: no pump ripple",
            params,
            spectra,
        )
    track_f = np.array([tp.fundamental_hz for tp in tracking])
    if track_f.size >= 3:
        lo_q, hi_q = (float(q) for q in np.percentile(track_f, [5, 95]))
    elif track_f.size:
        lo_q, hi_q = float(track_f.min()), float(track_f.max())
    else:
        lo_q = hi_q = line[0] if line else float("nan")
    steady = (hi_q - lo_q) <= params.steady_tolerance_hz
    if track_f.size:
        guess = float(np.median(track_f))
    elif line is not None:
        guess = line[0]
    else:  # unreachable: returned above when neither a line nor tracking was found
        return _none("no pump line", params, spectra)
    orders = [k for k in orders if k * guess < 0.95 * nyq]

    gain = sosfreqz(sos, [k * guess for k in orders], rate)
    hp_gain = np.abs(gain) ** 2  # filtfilt applies the filter twice
    if steady:
        fit_segs = centre_span(segs, int(params.fit_span_s * rate))
        idx = np.concatenate([np.arange(s, e) for s, e in fit_segs])
        span_s = float(t_s[idx[-1]] - t_s[idx[0]])
        # Search a few main-lobe widths around the tracked median (or the PSD peak).
        search = max(3.0 / span_s, hi_q - lo_q, 0.0 if track_f.size else rate / nperseg)
        f0 = refine_fundamental(t_s[idx], hp[idx], guess, orders=orders, search_hz=search)
        fit = fit_harmonics(t_s[idx], hp[idx], f0, orders=orders)
        amps = fit.amplitudes / hp_gain
        ripple_pp = harmonic_waveform_pp(replace(fit, amplitudes=amps))
    else:
        f0 = guess
        amps, ripple_pp = window_amplitudes(t_s, hp, tracking, rate, orders, params, hp_gain)
    if not amps[0] >= params.min_amplitude_bar:
        return _none(
            f"the strongest line ({f0:.2f} Hz) is {amps[0]:.2g} bar, below "
            f"{params.min_amplitude_bar:g} bar: no pump ripple",
            params,
            spectra,
        )
    thd = float(np.sqrt(np.sum(amps[1:] ** 2)) / amps[0])

    snr = line[1] if line else None
    coh, explained, origin, why = _origin(log, v, hp, spec_segs, f0, t_s, segs, rate, params)
    pistons, pistons_from, significant = piston_count(
        log, f, pxx, f0, rate_hz=rate, resolution_hz=rate / nperseg, params=params
    )
    shaft_hz = f0 / pistons
    shaft_orders = [k for k in range(1, 2 * pistons) if k % pistons and k * shaft_hz < 0.95 * nyq]
    shaft_amps = shaft_amplitudes(
        t_s, hp, segs, sos, rate, shaft_hz, shaft_orders, steady, tracking, pistons, params
    )
    lines = shaft_lines(
        dict(zip(shaft_orders, shaft_amps, strict=True)),
        shaft_hz,
        significant,
        min_amplitude_bar=params.min_amplitude_bar,
    )
    harmonics = tuple(
        Harmonic(order=k, freq_hz=k * f0, amplitude_bar=float(a))
        for k, a in zip(orders, amps, strict=True)
    )
    if steady:
        whole = (float(t_s[segs[0][0]]), float(t_s[segs[-1][1] - 1]))
        speed_segments: tuple[SpeedSegment, ...] = (
            SpeedSegment("steady", *whole, f0, 60.0 * shaft_hz, harmonics, shaft_lines=lines),
        )
    else:
        speed_segments = speed_segments_of(
            t_s, hp, segs, sos, rate, tracking, pistons, significant, params
        )
    return PumpHarmonics(
        fundamental_hz=f0,
        speed_segments=speed_segments,
        shaft_hz=shaft_hz,
        pistons=pistons,
        pistons_from=pistons_from,
        shaft_lines=lines,
        shaft_rpm=60.0 * shaft_hz,
        ripple_pp_bar=ripple_pp,
        thd=thd,
        harmonics=harmonics,
        tracking=tuple(tracking),
        speed_steady=steady,
        fundamental_range_hz=(lo_q, hi_q) if track_f.size else None,
        line_snr=snr,
        coherence_with_voltage=coh,
        voltage_explained_ratio=explained,
        origin=origin,
        origin_reason=why,
        reason=None,
        params=params,
        psd=spectra[0],
        spectrogram_source=spectra[1],
    )


def _origin(
    log: TrialLog,
    v: np.ndarray | None,
    hp: np.ndarray,
    spec_segs: Segments,
    f0: float,
    t_s: np.ndarray,
    segs: Segments,
    rate: float,
    params: HarmonicsParams,
) -> tuple[float | None, float | None, str, str]:
    """Coherence with the voltage at f0 and whether the voltage could have made the line."""
    if v is None:
        return None, None, "undetermined", "no usable voltage: origin not judged"
    # 1 Hz resolution: the line still owns its bin, and a 10 s log gives ~19 averages, so
    # the coherence estimate's bias (≈ 1/averages) stays small.
    nper = 1 << math.ceil(math.log2(rate / 1.0))
    w = welch_segments(hp, spec_segs, rate_hz=rate, nperseg=nper, y=v)
    coh: float | None = None
    if w is not None:
        f, pxx, pvv, ppv, n_avg = w
    if w is not None and pvv is not None and ppv is not None and n_avg >= 4:
        i = int(np.argmin(np.abs(f - f0)))
        with np.errstate(divide="ignore", invalid="ignore"):
            c = float(np.abs(ppv[i]) ** 2 / (pxx[i] * pvv[i]))
        coh = c if math.isfinite(c) else None
    st = log.state
    km = log.meta_float("Km_deg_per_vs")
    explained: float | None = None
    if km is not None and km > 0 and "angle_meas_deg" in st and "voltage_v" in st:
        fit_segs = centre_span(segs, int(params.fit_span_s * rate))
        idx = np.concatenate([np.arange(s, e) for s, e in fit_segs])
        ang = np.asarray(st["angle_meas_deg"], dtype=float)[idx]
        volt = np.asarray(st["voltage_v"], dtype=float)[idx]
        if np.all(np.isfinite(ang)) and np.all(np.isfinite(volt)):
            a_ang = fit_harmonics(t_s[idx], ang, f0, orders=[1], trend=True).amplitudes[0]
            a_u = fit_harmonics(t_s[idx], volt, f0, orders=[1], trend=True).amplitudes[0]
            if a_ang > 0:
                explained = float(km * a_u / (2 * np.pi * f0) / a_ang)
    coh_txt = "n/a" if coh is None else f"{coh:.2f}"
    if explained is not None:
        share = amount(100 * explained, "%", 0)
        bound = f"the voltage's {f0:.1f} Hz line can move the valve {share}"
        if explained < params.explained_ratio_pump:
            return (
                coh,
                explained,
                "pump",
                (f"{bound} of what the pressure shows (coherence {coh_txt}): the pump"),
            )
        if (
            coh is not None
            and coh >= params.min_coherence_control
            and explained >= params.explained_ratio_control
        ):
            return coh, explained, "control", f"{bound} and coherence is {coh_txt}: control"
        return coh, explained, "undetermined", f"{bound}, coherence {coh_txt}: undetermined"
    if coh is not None and coh < 0.3:
        return (
            coh,
            None,
            "pump",
            (f"pressure and voltage are incoherent at {f0:.1f} Hz ({coh_txt}): not the control"),
        )
    return (
        coh,
        None,
        "undetermined",
        (f"coherence {coh_txt} at {f0:.1f} Hz, no Km in the metadata to bound the voltage's part"),
    )
