"""Synthetic trial logs with known truth for the harmonics, chattering, limit-cycle and
design stage tests: pump ripple on set-point steps, built as real :class:`TrialLog` objects
from arrays, never written to disk."""

from __future__ import annotations

import itertools
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from pipeline.log import DataQuality, Series, TrialLog

#: Table II of the paper, as the ``trial`` metadata record carries it.
TABLE2_META: dict[str, str] = {
    "schema_version": "1",
    "source": "synthetic",
    "plan": "test",
    "plant": "reduced",
    "controller": "smc",
    "E": "7",
    "a": "10",
    "h_hat_s": "0",
    "u_d_deg_s": "6.84",
    "Km_deg_per_vs": "1.71",
    "c0_v": "2.72",
    "c1_v": "2.72",
    "h_min_s": "0.1",
    "h_max_s": "0.2",
    "sample_rate_hz": "1000",
    "seed": "1",
    "software_version": "test",
    "started_at": "2026-01-01T00:00:00Z",
}

#: About 0.64 bar a degree near 2–3 bar (docs: simulator study).
BAR_PER_DEG = 0.64


@dataclass(frozen=True)
class StepWin:
    """A stand-in with the attributes of ``pipeline.stages.steps.StepWindow``."""

    start_ns: int
    end_ns: int
    from_bar: float
    to_bar: float


def make_log(
    t_s: np.ndarray,
    pressure_bar: np.ndarray,
    *,
    voltage_v: np.ndarray | None = None,
    setpoint_bar: np.ndarray | None = None,
    angle_meas_deg: np.ndarray | None = None,
    valve_angle_deg: np.ndarray | None = None,
    delay_s: float | None = None,
    metadata: Mapping[str, str] | None = None,
    t0_ns: int = 1_700_000_000_000_000_000,
) -> TrialLog:
    """A log whose ``/sprayer/state`` holds the given columns (times in seconds)."""
    n = t_s.size
    time_ns = t0_ns + np.round(t_s * 1e9).astype(np.int64)
    zeros = np.zeros(n)
    if angle_meas_deg is None:
        angle_meas_deg = 65.41 + pressure_bar / BAR_PER_DEG
    cols = {
        "tick": np.round(t_s * 1000).astype(np.uint64),
        "pressure_bar": pressure_bar.astype(float),
        "setpoint_bar": zeros if setpoint_bar is None else setpoint_bar,
        "voltage_v": zeros if voltage_v is None else voltage_v,
        "angle_est_deg": angle_meas_deg,
        "angle_meas_deg": angle_meas_deg,
        "sliding_deg": zeros,
    }
    plant = None
    if valve_angle_deg is not None:
        plant = Series(
            time_ns=time_ns,
            columns={
                "valve_angle_deg": valve_angle_deg,
                "delay_s": np.full(n, 0.0 if delay_s is None else delay_s),
            },
        )
    return TrialLog(
        path="synthetic.mcap",
        metadata=dict(TABLE2_META if metadata is None else metadata),
        state=Series(time_ns=time_ns, columns=cols),
        plant=plant,
        nozzles=None,
        events=(),
        quality=DataQuality(declared_rate_hz=1000.0, observed_rate_hz=1000.0),
    )


def ripple(
    t_s: np.ndarray, f0_hz: float, amplitudes_bar: list[float], *, seed: int = 0
) -> np.ndarray:
    """A harmonic series with random phases."""
    rng = np.random.default_rng(seed)
    out = np.zeros_like(t_s)
    for k, a in enumerate(amplitudes_bar, start=1):
        out += a * np.cos(2 * np.pi * k * f0_hz * t_s + rng.uniform(0, 2 * np.pi))
    return out


def steps_profile(t_s: np.ndarray, levels: list[tuple[float, float]], tau_s: float) -> np.ndarray:
    """First-order responses to set-point changes ``[(time_s, level_bar), ...]``."""
    out = np.full_like(t_s, levels[0][1])
    for (t0, _), (t1, lvl) in itertools.pairwise(levels):
        prev = out[np.searchsorted(t_s, t1) - 1] if t1 > t_s[0] else levels[0][1]
        m = t_s >= t1
        out[m] = lvl + (prev - lvl) * np.exp(-(t_s[m] - t1) / tau_s)
        del t0
    return out
