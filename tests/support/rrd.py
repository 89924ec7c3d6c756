"""Reading .rrd files back for the viewer tests (rerun.chunk.RrdReader, no viewer)."""

from __future__ import annotations

from collections import defaultdict
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
from rerun.chunk import RrdReader

from pipeline.log import DataQuality, Gap, LoggedEvent, Series, TrialLog
from trials.contract import PLANT_FIELDS

START_NS = 1_700_000_000_123_456_789  # not zero, not round: times must be relative


class Recording:
    """The temporal and static chunks of an .rrd's first recording, by entity path."""

    def __init__(self, path: str | Path) -> None:
        reader = RrdReader(path)
        self.recordings = reader.recordings()
        self.blueprints = reader.blueprints()
        self.temporal: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        self.static: dict[str, list[pa.RecordBatch]] = defaultdict(list)
        for chunk in reader.stream().to_chunks():
            target = self.static if chunk.is_static else self.temporal
            target[chunk.entity_path].append(chunk.to_record_batch())
        self.blueprint_text: list[str] = []
        for store in self.blueprints:
            for chunk in reader.stream(store=store).to_chunks():
                _strings(chunk.to_record_batch(), self.blueprint_text)

    def rows(self, entity: str) -> int:
        return sum(b.num_rows for b in self.temporal.get(entity, []))

    def _column(self, entity: str, name: str) -> pa.ChunkedArray:
        batches = self.temporal[entity]
        return pa.chunked_array([b.column(b.schema.get_field_index(name)) for b in batches])

    def times_ns(self, entity: str, timeline: str = "trial_time") -> np.ndarray:
        col = self._column(entity, timeline).combine_chunks()
        return np.asarray(col.cast(pa.int64()).to_numpy(zero_copy_only=False))

    def values(self, entity: str, component: str) -> np.ndarray:
        """One value per row (the component's list of length 1 flattened), in row order."""
        col = self._column(entity, component).combine_chunks()
        assert pa.types.is_list(col.type)
        lengths = np.diff(col.offsets.to_numpy())
        assert np.all(lengths == 1), f"{entity}:{component} has rows of several values"
        return np.asarray(col.flatten().to_numpy(zero_copy_only=False))

    def lists(self, entity: str, component: str, *, static: bool = False) -> list[Any]:
        batches = (self.static if static else self.temporal)[entity]
        out: list[Any] = []
        for b in batches:
            out += b.column(b.schema.get_field_index(component)).to_pylist()
        return out

    def components(self, entity: str) -> set[str]:
        names: set[str] = set()
        for b in self.temporal.get(entity, []) + self.static.get(entity, []):
            names |= {n for n in b.schema.names if ":" in n}
        return names


def _strings(batch: pa.RecordBatch, out: list[str]) -> None:
    for col in batch.columns:
        _leaf_strings(col, out)


def _leaf_strings(arr: pa.Array, out: list[str]) -> None:
    t = arr.type
    if pa.types.is_string(t) or pa.types.is_large_string(t):
        out += [s for s in arr.to_pylist() if s]
    elif pa.types.is_list(t) or pa.types.is_large_list(t) or pa.types.is_fixed_size_list(t):
        _leaf_strings(arr.flatten(), out)
    elif pa.types.is_struct(t):
        for i in range(t.num_fields):
            _leaf_strings(arr.field(i), out)


def synthetic_log(
    *,
    duration_s: float = 12.0,
    rate_hz: float = 1000.0,
    pump_hz: float = 17.3,
    step_s: float = 5.0,
    with_plant: bool = True,
    gap_at_s: float | None = 8.0,
    path: str = "/logs/synthetic-run.mcap",
) -> TrialLog:
    """A log with known content: a 2 → 3 bar step at ``step_s`` (first order, τ 0.3 s,
    dead time 0.2 s), a pump ripple at ``pump_hz``, u switching at 125 Hz, a gap."""
    n = round(duration_s * rate_hz)
    tick = np.arange(n, dtype=np.int64)
    if gap_at_s is not None:  # 100 ticks lost
        g = round(gap_at_s * rate_hz)
        tick = np.concatenate([tick[:g], tick[g + 100 :]])
    t_s = tick / rate_hz
    time_ns = START_NS + np.round(t_s * 1e9).astype(np.int64)
    setpoint = np.where(t_s < step_s, 2.0, 3.0)
    x = np.clip(t_s - step_s - 0.2, 0, None)
    pressure = 2.0 + (t_s >= step_s + 0.2) * (1 - np.exp(-x / 0.3))
    pressure = pressure + 0.04 * np.sin(2 * np.pi * pump_hz * t_s)
    voltage = 3.0 * np.sign(np.sin(2 * np.pi * 125.0 * t_s + 0.1))
    state = Series(
        time_ns,
        {
            "tick": tick.astype(np.uint64),
            "pressure_bar": pressure,
            "setpoint_bar": setpoint,
            "voltage_v": voltage,
            "angle_est_deg": 70 + 0.5 * np.sin(t_s),
            "angle_meas_deg": 70 + 0.5 * np.sin(t_s - 0.2),
            "sliding_deg": 0.1 * np.cos(t_s),
        },
    )
    plant = None
    if with_plant:
        plant = Series(
            time_ns,
            {name: np.linspace(k, k + 1, time_ns.shape[0]) for k, name in enumerate(PLANT_FIELDS)},
        )
    nozzles = Series(
        np.array([START_NS, START_NS + 3_000_000_000], dtype=np.int64),
        {"open_mask": np.array([0b1111111, 0b0110011], np.uint32), "sections": np.array([7, 7])},
    )
    gaps = ()
    if gap_at_s is not None:
        g = round(gap_at_s * rate_hz)
        gaps = (Gap(int(time_ns[g - 1]), 101_000_000, 100),)
    return TrialLog(
        path=path,
        metadata={"plan": "synthetic", "source": "sim" if with_plant else "can"},
        state=state,
        plant=plant,
        nozzles=nozzles,
        events=(
            LoggedEvent(START_NS, "start", "synthetic"),
            LoggedEvent(START_NS + round(step_s * 1e9), "setpoint", "3.0 bar"),
            LoggedEvent(START_NS + 9_000_000_000, "fault", "pretend"),
        ),
        quality=DataQuality(gaps=gaps, warnings=("100 ticks lost at 8.000 s",)),
    )
