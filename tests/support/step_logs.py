"""Synthetic trial logs with known truth for the steps, settling and delay stage tests."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from pipeline.log import DataQuality, Gap, Series, TrialLog
from trials.contract import METADATA_KEYS, PLANT_DTYPE, SCHEMA_VERSION, STATE_DTYPE

FS_HZ = 1000.0
START_NS = 1_700_000_000_000_000_000  # not zero: stages must use times relative to the log


def fopdt(
    t_s: np.ndarray,
    *,
    onsets_s: Sequence[float],
    levels_bar: Sequence[float],
    dead_s: float,
    tau_s: float,
    zeta: float | None = None,
) -> np.ndarray:
    """Response of a first-order-plus-dead-time (or, with ``zeta``, a second-order
    underdamped with natural period ~ 2π·tau) system to a staircase set point."""
    y = np.full(t_s.shape, float(levels_bar[0]))
    for onset, before, after in zip(onsets_s, levels_bar[:-1], levels_bar[1:], strict=True):
        x = np.clip(t_s - onset - dead_s, 0.0, None)
        if zeta is None:
            shape = 1.0 - np.exp(-x / tau_s)
        else:
            wn = 1.0 / tau_s
            wd = wn * np.sqrt(1.0 - zeta**2)
            shape = 1.0 - np.exp(-zeta * wn * x) * (
                np.cos(wd * x) + zeta / np.sqrt(1.0 - zeta**2) * np.sin(wd * x)
            )
        y += (after - before) * shape
    return y


def staircase(t_s: np.ndarray, onsets_s: Sequence[float], levels: Sequence[float]) -> np.ndarray:
    sp = np.full(t_s.shape, float(levels[0]))
    for onset, level in zip(onsets_s, levels[1:], strict=True):
        sp[t_s >= onset] = level
    return sp


def make_rows(
    t_s: np.ndarray,
    *,
    pressure_bar: np.ndarray,
    setpoint_bar: np.ndarray,
    angle_est_deg: np.ndarray | None = None,
    angle_meas_deg: np.ndarray | None = None,
    voltage_v: np.ndarray | None = None,
    plant_delay_s: np.ndarray | None = None,
    drop: slice | None = None,
) -> tuple[np.ndarray, np.ndarray | None]:
    """Rows of /sprayer/state (and /sprayer/plant) as a recorder hands them to the writer;
    ``drop`` removes samples (lost ticks: a gap)."""
    n = t_s.shape[0]
    rows = np.zeros(n, dtype=STATE_DTYPE)
    rows["time_ns"] = START_NS + np.round(t_s * 1e9).astype(np.int64)
    rows["tick"] = np.arange(n, dtype=np.uint64)
    rows["pressure_bar"] = pressure_bar
    rows["setpoint_bar"] = setpoint_bar
    rows["voltage_v"] = 0.0 if voltage_v is None else voltage_v
    rows["angle_est_deg"] = np.nan if angle_est_deg is None else angle_est_deg
    rows["angle_meas_deg"] = np.nan if angle_meas_deg is None else angle_meas_deg
    rows["sliding_deg"] = np.nan
    plant = None
    if plant_delay_s is not None:
        plant = np.zeros(n, dtype=PLANT_DTYPE)
        plant["time_ns"] = rows["time_ns"]
        plant["delay_s"] = plant_delay_s
    if drop is not None:
        keep = np.ones(n, dtype=bool)
        keep[drop] = False
        rows = rows[keep]
        plant = None if plant is None else plant[keep]
    return rows, plant


def log_from_rows(
    rows: np.ndarray, plant: np.ndarray | None, *, metadata: dict[str, str] | None = None
) -> TrialLog:
    """A TrialLog as the loader builds it (gaps found from ``tick``)."""
    tick = rows["tick"].astype(np.int64)
    jumps = np.flatnonzero(np.diff(tick) != 1)
    gaps = tuple(
        Gap(
            int(rows["time_ns"][j]),
            int(rows["time_ns"][j + 1] - rows["time_ns"][j]),
            int(tick[j + 1] - tick[j] - 1),
        )
        for j in jumps
    )
    state = Series(rows["time_ns"], {name: rows[name] for name in rows.dtype.names[1:]})
    plant_series = None
    if plant is not None:
        plant_series = Series(plant["time_ns"], {k: plant[k] for k in plant.dtype.names[1:]})
    return TrialLog(
        path="synthetic.mcap",
        metadata=full_metadata(metadata),
        state=state,
        plant=plant_series,
        nozzles=None,
        events=(),
        quality=DataQuality(gaps=gaps, declared_rate_hz=FS_HZ, observed_rate_hz=FS_HZ),
    )


def full_metadata(extra: dict[str, str] | None = None) -> dict[str, str]:
    """Every contract metadata key; controller gains "nan" unless given."""
    meta = {key: "nan" for key in METADATA_KEYS}
    meta.update(
        schema_version=str(SCHEMA_VERSION),
        source="test",
        plan="synthetic",
        plant="none",
        controller="none",
        sample_rate_hz=str(FS_HZ),
        seed="0",
        software_version="test",
        started_at="2026-01-01T00:00:00+00:00",
    )
    meta.update(extra or {})
    return meta


def make_log(
    t_s: np.ndarray, *, metadata: dict[str, str] | None = None, **columns: Any
) -> TrialLog:
    """Shorthand: :func:`make_rows` then :func:`log_from_rows`."""
    rows, plant = make_rows(t_s, **columns)
    return log_from_rows(rows, plant, metadata=metadata)


def write_and_load(
    path: Path,
    rows: np.ndarray,
    plant: np.ndarray | None,
    *,
    metadata: dict[str, str] | None = None,
) -> TrialLog:
    """Through the project's own writer and loader, as a recorded log would go."""
    from pipeline.loader import load
    from recorder.writer import write_log
    from trials.source import Block

    blocks = []
    for a in range(0, rows.shape[0], 5000):
        chunk_plant = plant[a : a + 5000] if plant is not None else np.zeros(0, PLANT_DTYPE)
        blocks.append(Block(state=rows[a : a + 5000], plant=chunk_plant))
    write_log(path, blocks, metadata=full_metadata(metadata))
    return load(path)


def ripple(t_s: np.ndarray, *, freq_hz: float, amplitude_bar: float) -> np.ndarray:
    """A two-piston pump's ripple: |sin| at ``freq_hz`` (its fundamental), zero mean."""
    wave = np.abs(np.sin(np.pi * freq_hz * t_s))
    return amplitude_bar * (wave - 2.0 / np.pi)


def reduced_smc(
    *,
    duration_s: float = 24.0,
    E: float = 5.0,
    a: float = 10.0,
    h_hat_s: float = 0.0,
    delay_s: float = 0.2,
    km: float = 10.0,
    c0_v: float = 1.0,
    c1_v: float = 1.0,
    u_d: float = 20.0,
    targets: Sequence[tuple[float, float]] = ((0.0, 69.91), (4.0, 71.46), (10.0, 69.91)),
) -> dict[str, np.ndarray]:
    """The paper's loop on its reduced model, sampled at 1 kHz: plant eq 16 with the dead
    zone of eq 17, a pure delay on the measured angle, observer eq 21, control law eq 39
    (ZOH, as a digital controller runs it). Angles in degrees, voltage in volts."""
    n = int(duration_s * FS_HZ)
    dt = 1.0 / FS_HZ
    t = np.arange(n) * dt
    target = np.zeros(n)
    for onset, value in targets:
        target[t >= onset] = value
    x1 = np.empty(n)
    xh = np.empty(n)
    meas = np.empty(n)
    u = np.empty(n)
    x1[0] = xh[0] = target[0]
    d, dh = round(delay_s * FS_HZ), round(h_hat_s * FS_HZ)
    for k in range(n):
        meas[k] = x1[max(k - d, 0)]
        s = xh[k] - target[k]
        innovation = meas[k] - xh[max(k - dh, 0)]
        uk = -(u_d * np.sign(s) + E * innovation + a * s) / km
        uk = min(14.0, max(-14.0, uk))
        u[k] = uk
        rate = 0.0 if abs(uk) < c1_v else km * (uk - c0_v * np.sign(uk))
        if k + 1 < n:
            x1[k + 1] = x1[k] + dt * rate
            xh[k + 1] = xh[k] + dt * (rate + E * innovation)
    return {"t_s": t, "valve_deg": x1, "est_deg": xh, "meas_deg": meas, "voltage_v": u}
