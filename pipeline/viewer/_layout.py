"""The vocabulary of the viewer's layout: view kinds, signals, colours (no rerun here).

:mod:`pipeline.viewer` declares its default blueprint with these types, as data, at the
top of the module; what is here has no rerun import so that it can be tested and reused
without a viewer.
"""

from __future__ import annotations

import re
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from enum import Enum
from pathlib import Path
from typing import Final

import numpy as np

__all__ = [
    "COLORS",
    "HARMONIC_COLORS",
    "MARKERS",
    "Signal",
    "ViewKind",
    "ViewSpec",
    "entity_part",
    "fields",
    "gather",
    "run_labels",
]


class ViewKind(Enum):
    """The Rerun view a :class:`ViewSpec` becomes."""

    TIME_SERIES = "time_series"
    STATE_TIMELINE = "state_timeline"
    BAR_CHART = "bar_chart"
    TEXT_DOCUMENT = "text_document"
    TEXT_LOG = "text_log"
    TENSOR = "tensor"


@dataclass(frozen=True)
class Signal:
    """A field of a topic entity drawn as one line: ``topic`` is ``state`` or ``plant``."""

    topic: str
    field: str
    label: str
    #: Piecewise constant (the set point, the delay in effect): drawn as steps.
    steps: bool = False


@dataclass(frozen=True)
class ViewSpec:
    """One view: ``contents`` are entity paths under the run prefix (``/**`` allowed);
    ``signals`` are topic fields drawn in it (a line each, mapped from the topic entity).
    """

    name: str
    kind: ViewKind
    contents: tuple[str, ...] = ()
    signals: tuple[Signal, ...] = ()


#: One colour per signal, the same in every view and every run (RGB).
COLORS: Final[Mapping[str, tuple[int, int, int]]] = {
    "pressure_bar": (31, 119, 180),
    "setpoint_bar": (30, 30, 30),
    "settling_band": (160, 160, 160),
    "valve_pressure_bar": (158, 202, 225),
    "voltage_v": (255, 127, 14),
    "angle_est_deg": (44, 160, 44),
    "angle_meas_deg": (148, 103, 189),
    "valve_angle_deg": (23, 190, 207),
    "sliding_deg": (214, 39, 40),
    "delay_s": (140, 86, 75),
    "motor_current_a": (227, 119, 194),
    "pump_flow_lpm": (188, 189, 34),
    "return_flow_lpm": (127, 127, 127),
    "nozzle_flow_lpm": (23, 190, 207),
    "reaction": (255, 152, 0),
    "rise": (0, 150, 136),
    "settling": (76, 175, 80),
    "psd": (31, 119, 180),
    "u_switching_hz": (255, 127, 14),
    "open": (76, 175, 80),
    "closed": (189, 189, 189),
}
#: Colours of the marked pump harmonics, by order (1 first).
HARMONIC_COLORS: Final = (
    (214, 39, 40),
    (255, 127, 14),
    (148, 103, 189),
    (140, 86, 75),
    (227, 119, 194),
    (188, 189, 34),
    (23, 190, 207),
    (127, 127, 127),
)
#: Step markers on the pressure plot: (kind, entity under pressure/, legend, marker shape).
MARKERS: Final = (
    ("reaction", "at_reaction_bar", "reaction time", "Down"),
    ("rise", "at_rise_end_bar", "end of rise (90 %)", "Diamond"),
    ("settling", "at_settled_bar", "settled (in band)", "Circle"),
)


def entity_part(text: str) -> str:
    """``text`` as one safe entity-path part (letters, digits, ``_.-``)."""
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", text).strip("_")


def run_labels(paths: Sequence[str]) -> list[str]:
    """Entity-safe, unique run labels from file names (``smc.mcap`` → ``smc``)."""
    out: list[str] = []
    for p in paths:
        base = re.sub(r"[^A-Za-z0-9_-]+", "_", Path(p).stem).strip("_") or "run"
        label, k = base, 2
        while label in out:
            label, k = f"{base}_{k}", k + 1
        out.append(label)
    return out


def gather(arrays: Sequence[np.ndarray]) -> np.ndarray:
    """Same-dtype structured arrays joined into one.

    Joined as raw bytes: ``np.concatenate`` of structured arrays spends ~10 µs a block
    promoting their dtypes and slice assignment ~4 µs; bytes take ~1.5 µs.
    """
    dtype = arrays[0].dtype
    raw = [np.ascontiguousarray(a).view(np.uint8) for a in arrays]
    return np.concatenate(raw).view(dtype)


def fields(array: np.ndarray) -> dict[str, np.ndarray]:
    """The fields of a structured array by name (views, not copies)."""
    return {n: array[n] for n in array.dtype.names or ()}
