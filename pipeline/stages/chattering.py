"""Stage 5: chattering of the sliding-mode control.

Switching in u alone is not chattering: the paper's rig switched u at every sample while
"no vibrations were noticed" on the valve axle (section VIII), because the motor's own
dynamics filter the switching (a higher-order sliding mode, the paper's ref. [33]). So
this stage measures the switching in u, then asks what it leaves in the valve angle (when
the simulator logged it) and in the pressure, and gives a verdict with its reason.

For a renderer the result also carries the switching rate over time
(``switching_rate``: the same sign changes as ``switching_hz``, counted per
``rate_window_s`` window), not in the JSON.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any, Self

import numpy as np

from pipeline.log import TrialLog
from pipeline.stages._check import Check, Status
from pipeline.stages._result import build, one_row_frame
from pipeline.stages._spectral import (
    Segments,
    butter_sos,
    excerpt,
    line_mask,
    notch_sos,
    segments_of,
    sos_filter_segments,
    welch_segments,
)
from pipeline.stages.harmonics import PumpHarmonics
from trials.wording import amount

__all__ = ["Chattering", "ChatteringParams", "SwitchingRate", "chattering"]


@dataclass(frozen=True)
class ChatteringParams:
    """Parameters of :func:`chattering`."""

    #: Lower edge of the "high-frequency" band of u and of the oscillations, Hz.
    cutoff_hz: float = 20.0
    #: Pump lines are excluded within ± this, Hz (widened by the pump's speed range).
    line_halfwidth_hz: float = 1.0
    #: A sign change counts when u crosses from above +h to below −h (or back), V.
    hysteresis_v: float = 0.05
    #: u "switches" from this switching frequency on, Hz.
    min_switching_hz: float = 5.0
    #: The pressure oscillation the switching leaves is visible from this p-p, bar.
    visible_min_bar: float = 0.005
    #: ... and when the pressure's HF content is this coherent with u (0–1).
    min_coherence: float = 0.5
    #: Window of the median peak-to-peak of the high-passed valve angle and pressure, s.
    window_s: float = 1.0
    #: Welch segment, samples; at most this much data goes into the spectra, s.
    nperseg: int = 1024
    max_spectral_s: float = 120.0
    #: Window of the switching rate over time (``Chattering.switching_rate``), s.
    rate_window_s: float = 0.5

    def __post_init__(self) -> None:
        if not (self.cutoff_hz > 0.0 and self.window_s > 0.0 and self.rate_window_s > 0.0):
            msg = "ChatteringParams: need cutoff_hz > 0, window_s > 0 and rate_window_s > 0"
            raise ValueError(msg)


@dataclass(frozen=True, eq=False)
class SwitchingRate:
    """Sign changes of u / 2 per window: ``rate_hz[j]`` over the window starting at
    ``time_s[j]`` (s from the log start), windows without gap-free data left out."""

    time_s: np.ndarray
    rate_hz: np.ndarray


@dataclass(frozen=True)
class Chattering:
    """Result of :func:`chattering`; ``None`` fields come with ``reason``."""

    switching_hz: float | None
    sign_changes_per_s: float | None
    hf_power_ratio: float | None
    dominant_hf_hz: float | None
    total_variation_v_per_s: float | None
    switches: bool | None
    valve_oscillation_deg: float | None
    pressure_oscillation_bar: float | None
    pressure_coherent_bar: float | None
    hf_coherence: float | None
    visible_in_pressure: bool | None
    reason: str
    params: ChatteringParams = field(default=ChatteringParams(), repr=False)
    switching_rate: SwitchingRate | None = field(default=None, compare=False, repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {
            "switching_hz": _f(self.switching_hz),
            "sign_changes_per_s": _f(self.sign_changes_per_s),
            "hf_power_ratio": _f(self.hf_power_ratio),
            "dominant_hf_hz": _f(self.dominant_hf_hz),
            "total_variation_v_per_s": _f(self.total_variation_v_per_s),
            "switches": self.switches,
            "valve_oscillation_deg": _f(self.valve_oscillation_deg),
            "pressure_oscillation_bar": _f(self.pressure_oscillation_bar),
            "pressure_coherent_bar": _f(self.pressure_coherent_bar),
            "hf_coherence": _f(self.hf_coherence),
            "visible_in_pressure": self.visible_in_pressure,
            "cutoff_hz": self.params.cutoff_hz,
            "reason": self.reason,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self:
        """The result of :meth:`to_dict` (of the parameters, only ``cutoff_hz`` is in it)."""
        return build(cls, d, params=replace(ChatteringParams(), cutoff_hz=d["cutoff_hz"]))

    def to_dataframe(self) -> Any:
        return one_row_frame(self.to_dict())

    def checks(self) -> list[Check]:
        if self.visible_in_pressure is None:
            return [Check("No chattering in pressure", Status.SKIP, self.reason)]
        status = Status.FAIL if self.visible_in_pressure else Status.PASS
        return [Check("No chattering in pressure", status, self.reason)]


def _f(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


def _sign_changes(u: np.ndarray, segs: Segments, hysteresis_v: float) -> np.ndarray:
    """Indices of the crossings from > +h to < −h or back, within segments (samples
    inside ±h skipped): the sample where u arrived on the other side."""
    out = []
    for s, e in segs:
        sg = np.where(u[s:e] > hysteresis_v, 1, np.where(u[s:e] < -hysteresis_v, -1, 0))
        nz = np.flatnonzero(sg)
        flips = nz[1:][sg[nz[1:]] != sg[nz[:-1]]]
        out.append(s + flips)
    return np.concatenate(out) if out else np.zeros(0, np.int64)


def _switching_rate(
    log: TrialLog, changes: np.ndarray, segs: Segments, rate: float, window_s: float
) -> SwitchingRate:
    """The sign changes per window over the gap-free time covered in it, / 2."""
    t = log.state.time_ns
    window_ns = round(window_s * 1e9)
    bins_of = (t - log.start_ns) // window_ns
    n_bins = int(bins_of[-1]) + 1
    inside = np.zeros(t.shape[0], dtype=bool)
    for s, e in segs:
        inside[s:e] = True
    covered = np.bincount(bins_of[inside], minlength=n_bins)
    counts = np.bincount(bins_of[changes], minlength=n_bins).astype(np.float64)
    present = covered > 0
    with np.errstate(divide="ignore", invalid="ignore"):
        hz = 0.5 * counts / (covered / rate)
    return SwitchingRate(np.flatnonzero(present) * window_s, hz[present])


def _windowed_pp(x: np.ndarray, segs: Segments, win: int) -> float | None:
    """Median over windows of ``win`` samples of the peak-to-peak (robust to transients)."""
    pps = [float(np.ptp(x[i : i + win])) for s, e in segs for i in range(s, e - win + 1, win)]
    return float(np.median(pps)) if pps else None


def chattering(
    log: TrialLog,
    *,
    pump: PumpHarmonics | None,
    params: ChatteringParams = ChatteringParams(),
) -> Chattering:
    """Chattering metrics of ``/sprayer/state.voltage_v`` and what it leaves behind.

    - ``switching_hz``: sign changes of u per second / 2 (the frequency of the square wave
      with as many changes; u switching every sample at 1 kHz gives 500 Hz), counted with
      a ``hysteresis_v`` band, within gap-free segments.
    - ``hf_power_ratio``: Welch power of u above ``cutoff_hz`` over its AC power (DC
      excluded), the pump lines (± ``line_halfwidth_hz``) left out of both.
    - ``total_variation_v_per_s``: Σ|Δu| over the covered time (a bang-bang u at ±U
      switching at f gives 4·U·f).
    - ``valve_oscillation_deg`` (plant truth only) and ``pressure_oscillation_bar``: the
      median over ``window_s`` windows of the peak-to-peak of the signal high-passed at
      ``cutoff_hz`` (zero-phase) with the pump lines notched out.
    - ``pressure_coherent_bar``: the part of that pressure band which is linearly coherent
      with u (coherent output power, Σ γ²·Ppp, Bendat & Piersol), as a sinusoid's p-p
      (2√2·rms); ``hf_coherence`` is γ² averaged with u's power as weight.
    - Null with the reason when the log declares ``control_rate_hz`` (metadata) and is
      sampled below it: the switching of u cannot be seen then.
    - ``visible_in_pressure``: false when u does not switch; false when the valve's
      measured oscillation times the pressure-per-degree slope stays under
      ``visible_min_bar``; else true when the coherent pressure oscillation reaches
      ``visible_min_bar`` with ``hf_coherence`` ≥ ``min_coherence``.
    """
    st = log.state
    if len(st) < 4 or "voltage_v" not in st:
        return _none("fewer than 4 voltage samples", params)
    rate = log.timebase.rate_hz
    if params.cutoff_hz >= 0.45 * rate:
        return _none(f"cutoff {params.cutoff_hz:g} Hz is above a {rate:.0f} Hz log's band", params)
    control_hz = log.meta_float("control_rate_hz")
    # a u switching at every control tick and sampled slower is aliased or averaged away:
    # "u does not switch" would be a pass where the answer is "cannot tell" (1 % slack for
    # a rig's clock against the declared rate)
    if control_hz is not None and control_hz > 0 and rate < 0.99 * control_hz:
        return _none(
            f"the log is sampled at {rate:.0f} Hz, below the controller's {control_hz:g} Hz"
            " (control_rate_hz): its switching cannot be seen, chattering not judged",
            params,
        )
    u = np.asarray(st["voltage_v"], dtype=float)
    segs = segments_of(log.timebase, u)
    covered_s = sum(e - s - 1 for s, e in segs) / rate
    if covered_s <= 0:
        return _none("no gap-free voltage data", params)
    flips = _sign_changes(u, segs, params.hysteresis_v)
    changes = int(flips.shape[0])
    over_time = _switching_rate(log, flips, segs, rate, params.rate_window_s)
    tv = sum(float(np.sum(np.abs(np.diff(u[s:e])))) for s, e in segs) / covered_s
    sign_rate = changes / covered_s
    switching_hz = 0.5 * sign_rate

    lines, halfwidth = _pump_lines(pump, params)
    spec_segs = excerpt(
        segs, max_samples=int(params.max_spectral_s * rate), piece_samples=8 * params.nperseg
    )
    w = welch_segments(u, spec_segs, rate_hz=rate, nperseg=params.nperseg)
    base = {
        "switching_hz": switching_hz,
        "sign_changes_per_s": sign_rate,
        "total_variation_v_per_s": tv,
    }
    found = {"switching_rate": over_time}
    if w is None:
        return _none(
            f"no gap-free stretch of {params.nperseg / rate:.2f} s for a spectrum of u",
            params,
            found,
            **base,
        )
    f, puu, *_ = w
    # A line's Hann main lobe spans ±2 bins: exclude at least ±3 bins around each line.
    mask_hw = max(halfwidth, 3 * rate / params.nperseg)
    on_line = line_mask(f, lines, mask_hw)
    hf = ~on_line & (f >= params.cutoff_hz)
    df = float(f[1] - f[0])
    # The AC power from the time domain keeps what lies below the Welch resolution (slow
    # moves of u); the pump lines' power is left out of it as out of the numerator.
    ac = [float(np.var(u[s:e])) * (e - s) for s, e in spec_segs]
    ac_power = sum(ac) / sum(e - s for s, e in spec_segs)
    total = ac_power - float(np.sum(puu[on_line & (f > 0)])) * df
    hf_power = float(np.sum(puu[hf])) * df
    hf_ratio: float | None = None
    if ac_power > 0:
        # When nearly all of u's AC power sits on the pump lines, relate to all of it.
        hf_ratio = min(1.0, hf_power / (total if total > 0.01 * ac_power else ac_power))
    dominant = float(f[hf][np.argmax(puu[hf])]) if total > 0 and np.any(hf) else None
    switches = hf_ratio is not None and switching_hz >= params.min_switching_hz

    # What the switching leaves: high-passed, pump lines notched, zero-phase per segment.
    sos = butter_sos(4, params.cutoff_hz, "highpass", rate)
    notch = notch_sos(rate, lines, halfwidth)
    sos_all = np.vstack([sos, notch]) if notch.size else sos
    win = max(4, round(params.window_s * rate))
    valve_osc = _valve_oscillation(log, rate, sos_all, win, params.max_spectral_s)
    p = np.asarray(st["pressure_bar"], dtype=float)
    psegs = segments_of(log.timebase, p, u)
    psegs_x = excerpt(psegs, max_samples=int(params.max_spectral_s * rate), piece_samples=8 * win)
    p_hp, kept = sos_filter_segments(p, psegs_x, sos_all, min_samples=win)
    pressure_osc = _windowed_pp(p_hp, kept, win)

    wc = welch_segments(p, psegs_x, rate_hz=rate, nperseg=params.nperseg, y=u)
    coherent_bar = hf_coh = None
    fc, ppp, puu2, pup = (wc[0], wc[1], wc[2], wc[3]) if wc is not None else (None,) * 4
    if fc is not None and ppp is not None and puu2 is not None and pup is not None:
        band = (fc >= params.cutoff_hz) & ~line_mask(fc, lines, mask_hw)
        with np.errstate(divide="ignore", invalid="ignore"):
            gam = np.where(ppp * puu2 > 0, np.abs(pup) ** 2 / (ppp * puu2), 0.0)
        df = float(fc[1] - fc[0])
        coherent_bar = 2 * math.sqrt(2) * math.sqrt(float(np.sum(gam[band] * ppp[band])) * df)
        wsum = float(np.sum(puu2[band]))
        hf_coh = float(np.sum(gam[band] * puu2[band]) / wsum) if wsum > 0 else None

    visible, reason = _verdict(
        log, switches, switching_hz, hf_ratio, valve_osc, coherent_bar, hf_coh, params
    )
    return Chattering(
        switching_hz=switching_hz,
        sign_changes_per_s=sign_rate,
        hf_power_ratio=hf_ratio,
        dominant_hf_hz=dominant if switches else None,
        total_variation_v_per_s=tv,
        switches=switches if hf_ratio is not None else None,
        valve_oscillation_deg=valve_osc,
        pressure_oscillation_bar=pressure_osc,
        pressure_coherent_bar=coherent_bar,
        hf_coherence=hf_coh,
        visible_in_pressure=visible,
        reason=reason,
        params=params,
        switching_rate=over_time,
    )


def _pump_lines(pump: PumpHarmonics | None, params: ChatteringParams) -> tuple[list[float], float]:
    if pump is None or pump.fundamental_hz is None:
        return [], params.line_halfwidth_hz
    halfwidth = params.line_halfwidth_hz
    if pump.fundamental_range_hz is not None and pump.speed_steady is False:
        lo, hi = pump.fundamental_range_hz
        halfwidth = max(halfwidth, 0.5 * (hi - lo) * max(h.order for h in pump.harmonics))
    return list(pump.line_frequencies_hz()), halfwidth


def _valve_oscillation(
    log: TrialLog, rate: float, sos: np.ndarray, win: int, max_s: float
) -> float | None:
    plant = log.plant
    if plant is None or "valve_angle_deg" not in plant or len(plant) < win:
        return None
    x = np.asarray(plant["valve_angle_deg"], dtype=float)
    segs = segments_of(log.timebase, x, time_ns=plant.time_ns)
    segs = excerpt(segs, max_samples=int(max_s * rate), piece_samples=8 * win)
    hp, kept = sos_filter_segments(x, segs, sos, min_samples=win)
    return _windowed_pp(hp, kept, win)


def _bar_per_deg(log: TrialLog) -> float | None:
    """Slope of pressure against ``angle_meas_deg`` (eq 20 inverted) over the log."""
    st = log.state
    if "angle_meas_deg" not in st:
        return None
    # A slope needs no million points: every k-th sample, at most ~200 000.
    k = max(1, len(st) // 200_000)
    x = np.asarray(st["angle_meas_deg"], dtype=float)[::k]
    y = np.asarray(st["pressure_bar"], dtype=float)[::k]
    ok = np.isfinite(x) & np.isfinite(y) & (y > 0.1)
    x, y = x[ok], y[ok]
    if x.size < 10:
        return None
    dx = x - x.mean()
    var = float(np.dot(dx, dx))
    if var <= 0:
        return None
    slope = float(np.dot(dx, y - y.mean())) / var
    return abs(slope) if math.isfinite(slope) and slope != 0 else None


def _verdict(
    log: TrialLog,
    switches: bool,
    switching_hz: float,
    hf_ratio: float | None,
    valve_osc: float | None,
    coherent_bar: float | None,
    hf_coh: float | None,
    params: ChatteringParams,
) -> tuple[bool | None, str]:
    if hf_ratio is None:
        return None, "u is constant: nothing to judge"
    if not switches:
        return False, (
            f"u does not switch ({amount(switching_hz, 'Hz', 1)}, "
            f"{amount(100 * hf_ratio, '%', 1)} of its power "
            f"above {params.cutoff_hz:g} Hz): no chattering"
        )
    head = f"u switches at {switching_hz:.0f} Hz ({amount(100 * hf_ratio, '%', 0)} HF power)"
    slope = _bar_per_deg(log) if valve_osc is not None else None
    if valve_osc is not None and slope is not None:
        bound = valve_osc * slope
        if bound < params.visible_min_bar:
            return False, (
                f"{head}, but the valve moves only {amount(1000 * valve_osc, 'mdeg', 2)} p-p "
                f"(at most {amount(bound, 'bar', 4)} of pressure): not visible in pressure"
            )
    if coherent_bar is None or hf_coh is None:
        return None, f"{head}; the pressure's coherence with u could not be estimated"
    if coherent_bar >= params.visible_min_bar and hf_coh >= params.min_coherence:
        return True, (
            f"{head} and the pressure carries {amount(coherent_bar, 'bar', 4)} p-p coherent "
            "with it "
            f"(γ² {hf_coh:.2f}): visible in pressure"
        )
    return False, (
        f"{head}; the pressure's part coherent with u is {amount(coherent_bar, 'bar', 4)} p-p "
        f"(γ² {hf_coh:.2f}): not visible in pressure"
    )


def _none(
    reason: str,
    params: ChatteringParams,
    series: dict[str, SwitchingRate] | None = None,
    **known: float,
) -> Chattering:
    return Chattering(
        switching_hz=known.get("switching_hz"),
        sign_changes_per_s=known.get("sign_changes_per_s"),
        hf_power_ratio=None,
        dominant_hf_hz=None,
        total_variation_v_per_s=known.get("total_variation_v_per_s"),
        switches=None,
        valve_oscillation_deg=None,
        pressure_oscillation_bar=None,
        pressure_coherent_bar=None,
        hf_coherence=None,
        visible_in_pressure=None,
        reason=reason,
        params=params,
        switching_rate=(series or {}).get("switching_rate"),
    )
