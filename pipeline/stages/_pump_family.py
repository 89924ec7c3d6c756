"""The pump's line family, for :mod:`pipeline.stages.harmonics`: the records (lines,
shaft-order lines, speed segments), the piston count and shaft-order lines found in a
spectrum, and the cutting of a changing speed into steady segments and ramps."""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any, Self

import numpy as np

from pipeline.log import TrialLog
from pipeline.stages._iir import sosfreqz
from pipeline.stages._spectral import (
    Segments,
    fit_harmonics,
    harmonic_waveform_pp,
    local_floor_ratio,
)

if TYPE_CHECKING:
    from pipeline.stages.harmonics import HarmonicsParams


@dataclass(frozen=True)
class Harmonic:
    order: int
    freq_hz: float
    amplitude_bar: float


@dataclass(frozen=True)
class TrackPoint:
    time_s: float
    fundamental_hz: float
    amplitude_bar: float


@dataclass(frozen=True)
class ShaftLine:
    """A line at an order of the shaft frequency that is not a multiple of the pistons'."""

    order: int
    freq_hz: float
    amplitude_bar: float
    #: see :func:`shaft_lines`
    significant: bool


@dataclass(frozen=True)
class SpeedSegment:
    """A stretch of the log at one pump speed (``steady``) or a ramp between two.

    Times in s from the log start. Steady: ``fundamental_hz`` is the piston line there,
    ``harmonics`` and ``shaft_lines`` its lines fitted on that stretch alone. Ramp:
    ``from_hz`` → ``to_hz`` (tracked fundamental at its ends) and the mean rate."""

    kind: str  # "steady" | "ramp"
    start_s: float
    end_s: float
    fundamental_hz: float | None = None
    shaft_rpm: float | None = None
    harmonics: tuple[Harmonic, ...] = ()
    shaft_lines: tuple[ShaftLine, ...] = ()
    from_hz: float | None = None
    to_hz: float | None = None
    rate_hz_per_s: float | None = None

    def describe(self, pistons: int) -> str:
        span = f"{self.start_s:.1f}–{self.end_s:.1f} s"
        if self.kind == "ramp" and self.from_hz is not None and self.to_hz is not None:
            rpm = (60.0 * self.from_hz / pistons, 60.0 * self.to_hz / pistons)
            return (
                f"ramp {self.from_hz:.2f}→{self.to_hz:.2f} Hz ({rpm[0]:.0f}→{rpm[1]:.0f} rpm)"
                f" {span}"
            )
        return f"{self.fundamental_hz:.2f} Hz ({self.shaft_rpm:.0f} rpm) {span}"

    def to_dict(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "start_s": finite_or_none(self.start_s),
            "end_s": finite_or_none(self.end_s),
            "fundamental_hz": finite_or_none(self.fundamental_hz),
            "shaft_rpm": finite_or_none(self.shaft_rpm),
            "harmonics": [
                {
                    "order": h.order,
                    "freq_hz": finite_or_none(h.freq_hz),
                    "amplitude_bar": finite_or_none(h.amplitude_bar),
                }
                for h in self.harmonics
            ],
            "shaft_lines": [shaft_dict(s) for s in self.shaft_lines],
            "from_hz": finite_or_none(self.from_hz),
            "to_hz": finite_or_none(self.to_hz),
            "rate_hz_per_s": finite_or_none(self.rate_hz_per_s),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        return cls(
            kind=d["kind"],
            start_s=d["start_s"],
            end_s=d["end_s"],
            fundamental_hz=d["fundamental_hz"],
            shaft_rpm=d["shaft_rpm"],
            harmonics=tuple(Harmonic(**h) for h in d["harmonics"]),
            shaft_lines=tuple(ShaftLine(**s) for s in d["shaft_lines"]),
            from_hz=d["from_hz"],
            to_hz=d["to_hz"],
            rate_hz_per_s=d["rate_hz_per_s"],
        )


def finite_or_none(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def shaft_dict(s: ShaftLine) -> dict[str, Any]:
    return {
        "order": s.order,
        "freq_hz": finite_or_none(s.freq_hz),
        "amplitude_bar": finite_or_none(s.amplitude_bar),
        "significant": s.significant,
    }


def order_name(order: int, pistons: int) -> str:
    """The shaft order k as a fraction of the piston line f: f/2, 2f/3, 3f/2."""
    g = math.gcd(order, pistons)
    num, den = order // g, pistons // g
    return f"{'' if num == 1 else num}f/{den}" if den != 1 else f"{num}f"


def piston_count(
    log: TrialLog,
    f: np.ndarray,
    pxx: np.ndarray,
    f0: float,
    *,
    rate_hz: float,
    resolution_hz: float,
    params: HarmonicsParams,
) -> tuple[int, str, set[int]]:
    """The piston count n (and where it comes from) and the shaft orders k < 2n whose line
    at k·f0/n stands ``min_line_snr`` above its local floor.

    From the metadata when it says; else the largest n ≤ ``max_pistons`` with a line at
    f0/n (the lowest line of the family: a two-piston pump's shaft line is at f/2, a
    three-piston pump's at f/3); else ``pulses_per_rev``, assumed."""
    declared = log.meta_float("pump_pistons")
    if declared is not None and declared >= 1 and float(declared).is_integer():
        n = int(declared)
        return n, "metadata", _lines_at(f, pxx, f0, n, resolution_hz, params)
    for n in range(params.max_pistons, 1, -1):
        if f0 / n < params.min_shaft_hz:
            continue
        found = _lines_at(f, pxx, f0, n, resolution_hz, params)
        if 1 in found:
            return n, "found", found
    n = params.pulses_per_rev
    return n, "assumed", _lines_at(f, pxx, f0, n, resolution_hz, params)


def _lines_at(
    f: np.ndarray,
    pxx: np.ndarray,
    f0: float,
    pistons: int,
    resolution_hz: float,
    params: HarmonicsParams,
) -> set[int]:
    """The shaft orders k < 2·``pistons`` (not multiples of it) with a significant line at
    k·f0/pistons (the
    strongest bin within one resolution of it, against the floor ``_strongest_line``
    uses)."""
    df = float(f[1] - f[0])
    guard = math.ceil(3 * resolution_hz / df)
    half = max(2 * guard, round(max(2.0, 6 * resolution_hz) / df))
    stride = max(1, round(resolution_hz / df))
    out: set[int] = set()
    for k in (k for k in range(1, 2 * pistons) if k % pistons):
        target = k * f0 / pistons
        if target < params.min_shaft_hz or target >= f[-1]:
            continue
        near = np.flatnonzero(np.abs(f - target) <= resolution_hz)
        if near.size == 0:
            continue
        i = int(near[np.argmax(pxx[near])])
        snr = local_floor_ratio(pxx, i, halfwidth_bins=half, guard_bins=guard, stride=stride)
        if snr >= params.min_line_snr:
            out.add(k)
    return out


def shaft_amplitudes(
    t_s: np.ndarray,
    hp: np.ndarray,
    segs: Segments,
    sos: np.ndarray,
    rate: float,
    shaft_hz: float,
    orders: list[int],
    steady: bool,
    tracking: list[TrackPoint],
    pistons: int,
    params: HarmonicsParams,
) -> np.ndarray:
    """Least-squares amplitudes of the shaft orders (at the shaft frequency, corrected for
    the high-pass gain; medians of per-window fits when the speed is not steady)."""
    if not orders:
        return np.zeros(0)
    gain = sosfreqz(sos, [k * shaft_hz for k in orders], rate)
    hp_gain = np.maximum(np.abs(gain) ** 2, 1e-6)
    if steady:
        fit_segs = centre_span(segs, int(params.fit_span_s * rate))
        idx = np.concatenate([np.arange(s, e) for s, e in fit_segs])
        fit = fit_harmonics(t_s[idx], hp[idx], shaft_hz, orders=orders)
        out: np.ndarray = fit.amplitudes / hp_gain
        return out
    shaft_track = [replace(tp, fundamental_hz=tp.fundamental_hz / pistons) for tp in tracking]
    amps, _ = window_amplitudes(t_s, hp, shaft_track, rate, orders, params, hp_gain)
    return amps


def shaft_lines(
    amplitudes_bar: Mapping[int, float],
    shaft_hz: float,
    significant: set[int],
    *,
    min_amplitude_bar: float,
) -> tuple[ShaftLine, ...]:
    """The shaft lines of ``amplitudes_bar`` (by shaft order k, at k·``shaft_hz``). A line
    is significant when its spectrum bin is (order in ``significant``, from
    :func:`piston_count`) and its fitted amplitude reaches ``min_amplitude_bar``."""
    return tuple(
        ShaftLine(
            order=k,
            freq_hz=k * shaft_hz,
            amplitude_bar=float(a),
            significant=k in significant and a >= min_amplitude_bar,
        )
        for k, a in amplitudes_bar.items()
    )


def speed_segments_of(
    t_s: np.ndarray,
    hp: np.ndarray,
    segs: Segments,
    sos: np.ndarray,
    rate: float,
    tracking: list[TrackPoint],
    pistons: int,
    significant: set[int],
    params: HarmonicsParams,
) -> tuple[SpeedSegment, ...]:
    """Cut a changing pump speed into steady segments and ramps.

    A tracking window belongs to a steady stretch when its fundamental is within
    ``steady_tolerance_hz`` of a neighbour's; runs of at least ``min_segment_windows``
    such windows are steady segments (from the first window's start to the last one's
    end), their lines fitted on their own samples at their median fundamental; what lies
    between two steady segments is a ramp from the one's speed to the next's."""
    if len(tracking) < 2:
        return ()
    f = np.array([tp.fundamental_hz for tp in tracking])
    close = np.abs(np.diff(f)) <= params.steady_tolerance_hz
    flat = np.zeros(f.size, dtype=bool)
    flat[:-1] |= close
    flat[1:] |= close
    runs: list[tuple[int, int]] = []
    i = 0
    while i < f.size:
        j = i
        while j + 1 < f.size and flat[j] and flat[j + 1] and close[j]:
            j += 1
        if flat[i] and j - i + 1 >= params.min_segment_windows:
            runs.append((i, j))
        i = j + 1
    half_s = 0.5 * params.track_window_s
    nyq = 0.5 * rate
    out: list[SpeedSegment] = []
    for n, (a, b) in enumerate(runs):
        start_s, end_s = tracking[a].time_s - half_s, tracking[b].time_s + half_s
        if n > 0:
            pa = runs[n - 1][1]
            r0, r1 = tracking[pa].time_s + half_s, start_s
            if r1 < r0:  # windows overlap the ramp's ends: meet in the middle
                r0 = r1 = 0.5 * (r0 + r1)
            f_from, f_to = (
                float(np.median(f[runs[n - 1][0] : pa + 1])),
                float(np.median(f[a : b + 1])),
            )
            out.append(
                SpeedSegment(
                    "ramp",
                    r0,
                    r1,
                    from_hz=f_from,
                    to_hz=f_to,
                    rate_hz_per_s=(f_to - f_from) / max(r1 - r0, 1e-9),
                )
            )
        f0 = float(np.median(f[a : b + 1]))
        shaft = f0 / pistons
        ks = [k for k in range(1, pistons * params.orders + 1) if k * shaft < 0.95 * nyq]
        idx = np.concatenate(
            [np.arange(s, e) for s, e in segs if e > s],
        )
        idx = idx[(t_s[idx] >= start_s) & (t_s[idx] <= end_s)]
        if idx.size < 4 or not ks:
            amps = np.full(len(ks), np.nan)
        else:
            gain = sosfreqz(sos, [k * shaft for k in ks], rate)
            fit = fit_harmonics(t_s[idx], hp[idx], shaft, orders=ks)
            amps = fit.amplitudes / np.maximum(np.abs(gain) ** 2, 1e-6)
        by_k = dict(zip(ks, amps, strict=True))
        out.append(
            SpeedSegment(
                "steady",
                start_s,
                end_s,
                f0,
                60.0 * shaft,
                harmonics=tuple(
                    Harmonic(order=k // pistons, freq_hz=k * shaft, amplitude_bar=float(a))
                    for k, a in by_k.items()
                    if k % pistons == 0
                ),
                shaft_lines=shaft_lines(
                    {k: a for k, a in by_k.items() if k % pistons and k < 2 * pistons},
                    shaft,
                    significant,
                    min_amplitude_bar=params.min_amplitude_bar,
                ),
            )
        )
    return tuple(out)


def centre_span(segs: Segments, max_samples: int) -> Segments:
    """The samples within ``max_samples`` around the middle of the data."""
    total = sum(e - s for s, e in segs)
    if total <= max_samples:
        return list(segs)
    skip = (total - max_samples) // 2
    out: Segments = []
    seen = 0
    for s, e in segs:
        lo = max(s, s + skip - seen)
        hi = min(e, s + skip + max_samples - seen)
        if hi > lo:
            out.append((lo, hi))
        seen += e - s
    return out


def window_amplitudes(
    t_s: np.ndarray,
    hp: np.ndarray,
    tracking: list[TrackPoint],
    rate: float,
    orders: list[int],
    params: HarmonicsParams,
    hp_gain: np.ndarray,
) -> tuple[np.ndarray, float]:
    """Medians over tracking windows of the amplitudes (and of the waveform p-p) fitted
    at each window's own fundamental."""
    half = round(params.track_window_s * rate) // 2
    rows = []
    pps = []
    for tp in tracking:
        c = int(np.searchsorted(t_s, tp.time_s))
        sl = slice(max(0, c - half), c + half)
        if any(k * tp.fundamental_hz >= 0.475 * rate for k in orders):
            continue
        fit = fit_harmonics(t_s[sl], hp[sl], tp.fundamental_hz, orders=orders)
        amps = fit.amplitudes / hp_gain
        rows.append(amps)
        pps.append(harmonic_waveform_pp(replace(fit, amplitudes=amps)))
    if not rows:
        return np.full(len(orders), np.nan), float("nan")
    return np.median(np.array(rows), axis=0), float(np.median(pps))
