"""What the viewer shows of the pump and the findings, prepared without rerun.

The spectra are the harmonics stage's (``report.pump.psd``, ``report.pump.spectrogram``),
the harmonics its fitted lines: the viewer cuts them to the band it shows and converts
them to dB, and computes no spectrum of its own. The PSD is drawn in dB above its floor
(the 10th percentile of the shown band): a bar chart has no log axis, and the harmonics
of a |sin| pump fall by orders of magnitude, so on a linear scale only the fundamental
would show.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

import numpy as np

from pipeline.log import TrialLog
from pipeline.report import Report
from pipeline.viewer import _data as vd
from pipeline.viewer._layout import entity_part
from trials.wording import count

__all__ = [
    "HarmonicMark",
    "PumpView",
    "chattering_text",
    "pump_tracking",
    "pump_view",
    "quality_lane",
]

#: Largest frequency shown in spectra when the report gives no fundamental.
DEFAULT_MAX_HZ: Final = 200.0
#: Most spectra sent for the "spectrum at the time cursor" view (rr.log costs ~1 ms).
CURSOR_SPECTRA: Final = 600
#: Orders of the pump line shown when the report gives its fundamental: up to 6.5 × f0.
_SHOWN_ORDERS: Final = 6.5


@dataclass(frozen=True)
class HarmonicMark:
    """A bar on the PSD at a harmonic the report found, labelled by its entity name."""

    order: int
    entity: str
    freq_hz: float
    height_db: float


@dataclass(frozen=True)
class PumpView:
    """The pressure spectrum, its harmonics and its spectrogram, all in dB above floor."""

    freq_hz: np.ndarray
    psd_db: np.ndarray
    bin_width_hz: float
    floor_bar2_per_hz: float
    harmonics: tuple[HarmonicMark, ...]
    #: Spectrogram: ``sg_db[i, j]`` at ``sg_freq_hz[i]``, window centred at ``sg_time_s[j]``.
    sg_time_s: np.ndarray
    sg_freq_hz: np.ndarray
    sg_db: np.ndarray
    #: Columns of the spectrogram also sent as "spectrum at the cursor".
    cursor_columns: np.ndarray


def _max_hz(fundamental_hz: float | None) -> float:
    if fundamental_hz is not None and math.isfinite(fundamental_hz) and fundamental_hz > 0:
        return max(50.0, _SHOWN_ORDERS * fundamental_hz)
    return DEFAULT_MAX_HZ


def pump_view(report: Report | None) -> PumpView | None:
    """The pump stage's spectra in dB above floor, or ``None`` when it has none."""
    pump = None if report is None else report.pump
    if pump is None or pump.psd is None:
        return None
    max_hz = _max_hz(pump.fundamental_hz)
    keep = pump.psd.freq_hz <= max_hz
    freq, psd = pump.psd.freq_hz[keep], pump.psd.psd_bar2_per_hz[keep]
    if freq.shape[0] == 0:
        return None
    positive = psd[psd > 0]
    floor = float(np.percentile(positive, 10)) if positive.size else 1.0

    def db(values: np.ndarray) -> np.ndarray:
        ratio = np.maximum(values, 1e-300) / floor
        return np.asarray(np.clip(10 * np.log10(ratio), 0, None), dtype=np.float32)

    marks: list[HarmonicMark] = []
    for h in pump.harmonics:
        f = h.freq_hz
        if not 0 < f <= freq[-1]:
            continue
        name = f"harmonic {h.order} at {f:.2f} Hz" + (
            f", {h.amplitude_bar:.4f} bar" if math.isfinite(h.amplitude_bar) else ""
        )
        height = float(db(np.interp([f], freq, psd))[0])
        marks.append(HarmonicMark(h.order, entity_part(name), float(f), height))
    sg = pump.spectrogram
    if sg is None:
        sg_t, sg_f, sg_db = np.zeros(0), np.zeros(0), np.zeros((0, 0), np.float32)
    else:
        rows = sg.freq_hz <= max_hz
        sg_t, sg_f, sg_db = sg.time_s, sg.freq_hz[rows], db(sg.psd_bar2_per_hz[rows])
    stride = max(1, math.ceil(sg_t.shape[0] / CURSOR_SPECTRA))
    return PumpView(
        freq_hz=freq.astype(np.float32),
        psd_db=db(psd),
        bin_width_hz=float(freq[1] - freq[0]) if freq.shape[0] > 1 else 1.0,
        floor_bar2_per_hz=floor,
        harmonics=tuple(marks),
        sg_time_s=sg_t,
        sg_freq_hz=sg_f.astype(np.float32),
        sg_db=sg_db,
        cursor_columns=np.arange(0, sg_t.shape[0], stride),
    )


def pump_tracking(report: Report | None) -> tuple[np.ndarray, np.ndarray]:
    """The pump's tracked fundamental as (time_s, fundamental_hz) arrays."""
    track = () if report is None or report.pump is None else report.pump.tracking
    good = [(p.time_s, p.fundamental_hz) for p in track if math.isfinite(p.fundamental_hz)]
    return np.array([a for a, _ in good], dtype=float), np.array([b for _, b in good], dtype=float)


def chattering_text(report: Report | None) -> str | None:
    """The chattering verdict in one line, or ``None`` when the report has none."""
    ch = None if report is None else report.chattering
    if ch is None:
        return None
    visible = ch.visible_in_pressure
    if visible is None:
        text = "chattering: undecided"
    else:
        text = "chattering visible in pressure" if visible else "switching, not in pressure"
    return f"{text}: {ch.reason}" if ch.reason else text


def quality_lane(log: TrialLog) -> list[vd.StepPhase]:
    """ "data ok" with each gap of lost ticks marked where it is."""
    lane = [vd.StepPhase(0.0, "data ok")]
    for g in log.quality.gaps:
        start = (g.time_ns - log.start_ns) * 1e-9
        lane.append(vd.StepPhase(start, f"gap: {count(g.missing_ticks, 'tick')} lost"))
        lane.append(vd.StepPhase(start + g.duration_ns * 1e-9, "data ok"))
    return lane
