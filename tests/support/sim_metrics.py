"""Small, independent metrics for the simulator tests (not the analysis pipeline's)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from trials.plans import Plan, apply_overrides, parse_plan


def plan_from(doc: dict[str, Any], overrides: list[str] | None = None) -> Plan:
    """A plan from a dict (tests build their own small plans)."""
    base = {"name": "test", "duration_s": 1.0, "setpoint": {"schedule": [[0.0, 2.0]]}}
    base.update(doc)
    return parse_plan(apply_overrides(base, overrides or []), origin="test")


def ripple_free(pressure_bar: np.ndarray, *, pump_rpm: float, rate_hz: float) -> np.ndarray:
    """Pressure with the pump harmonic removed: a moving mean over one ripple period.

    A two-piston pump's |sin| repeats twice per shaft turn, so the period is 30/rpm s.
    """
    n = max(round(30.0 / pump_rpm * rate_hz), 1)
    kernel = np.ones(n) / n
    padded = np.concatenate(
        [np.full(n, pressure_bar[0]), pressure_bar, np.full(n, pressure_bar[-1])]
    )
    return np.convolve(padded, kernel, mode="same")[n:-n]


class StepMetrics(NamedTuple):
    start_s: float
    size_bar: float
    settling_s: float  # last time outside the band, from the step
    reaction_s: float  # first time 5 % of the step is covered
    tail_ptp_bar: float  # peak-to-peak over the last 2 s before the next step


def step_metrics(
    pressure_bar: np.ndarray, setpoint_bar: np.ndarray, *, rate_hz: float, band: float = 0.02
) -> list[StepMetrics]:
    """Settling (MATLAB stepinfo style: last exit from ±band·|step|) of every set-point step."""
    changes = np.flatnonzero(np.diff(setpoint_bar)) + 1
    ends = [*changes[1:], len(setpoint_bar)]
    out = []
    for k, end in zip(changes, ends, strict=True):
        target = setpoint_bar[k]
        size = target - setpoint_bar[k - 1]
        err = np.abs(pressure_bar[k:end] - target)
        outside = np.flatnonzero(err > band * abs(size))
        settling = (outside[-1] + 1) / rate_hz if len(outside) else 0.0
        moved = np.flatnonzero(
            np.sign(size) * (pressure_bar[k:end] - pressure_bar[k - 1]) > 0.05 * abs(size)
        )
        reaction = moved[0] / rate_hz if len(moved) else float("nan")
        tail = pressure_bar[max(end - int(2 * rate_hz), k) : end]
        out.append(StepMetrics(k / rate_hz, size, settling, reaction, float(np.ptp(tail))))
    return out


def amplitude_at(signal: np.ndarray, *, freq_hz: float, rate_hz: float) -> float:
    """Amplitude of the sinusoid at ``freq_hz`` (a Hann-windowed DFT, peak within ±10 %)."""
    x = signal - signal.mean()
    w = np.hanning(len(x))
    spec = np.abs(np.fft.rfft(x * w)) * 2.0 / w.sum()
    f = np.fft.rfftfreq(len(x), 1.0 / rate_hz)
    sel = (f > 0.9 * freq_hz) & (f < 1.1 * freq_hz)
    return float(spec[sel].max())


def oscillation_rad_s(signal: np.ndarray, *, rate_hz: float) -> float:
    """Angular frequency from the mean period between upward mean crossings."""
    x = signal - signal.mean()
    up = np.flatnonzero((x[:-1] < 0) & (x[1:] >= 0))
    if len(up) < 3:
        return float("nan")
    period_s = float(np.mean(np.diff(up))) / rate_hz
    return 2.0 * np.pi / period_s
