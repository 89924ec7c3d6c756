"""What the viewer shows of the pump and the findings, prepared without rerun.

The PSD is drawn in dB above its floor (the 10th percentile of the shown band): a bar
chart has no log axis, and the harmonics of a |sin| pump fall by orders of magnitude,
so on a linear scale only the fundamental would show.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from pipeline.log import Series, TrialLog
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
    "rise_ends",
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
    #: Spectrogram: ``sg_db[i, j]`` at ``sg_freq_hz[i]``, window centred at ``sg_time_ns[j]``.
    sg_time_ns: np.ndarray
    sg_freq_hz: np.ndarray
    sg_db: np.ndarray
    #: Columns of the spectrogram also sent as "spectrum at the cursor".
    cursor_columns: np.ndarray


def _max_hz(report: Mapping[str, Any]) -> float:
    f0 = vd.dig(report, "pump", "fundamental_hz")
    if isinstance(f0, int | float) and math.isfinite(f0) and f0 > 0:
        return max(50.0, _SHOWN_ORDERS * float(f0))
    return DEFAULT_MAX_HZ


def pump_view(state: Series, report: Mapping[str, Any]) -> PumpView | None:
    """The spectra of ``state.pressure_bar``, or ``None`` when too short to transform."""
    if "pressure_bar" not in state or len(state) < 2:
        return None
    max_hz = _max_hz(report)
    spec = vd.pressure_spectrum(state.time_ns, state["pressure_bar"], max_hz=max_hz)
    if spec is None:
        return None
    positive = spec.psd_bar2_per_hz[spec.psd_bar2_per_hz > 0]
    floor = float(np.percentile(positive, 10)) if positive.size else 1.0

    def db(psd: np.ndarray) -> np.ndarray:
        ratio = np.maximum(psd, 1e-300) / floor
        return np.asarray(np.clip(10 * np.log10(ratio), 0, None), dtype=np.float32)

    freq = spec.freq_hz
    marks: list[HarmonicMark] = []
    for k, h in enumerate(vd.dig(report, "pump", "harmonics") or ()):
        f = vd.dig(h, "freq_hz")
        if not isinstance(f, int | float) or not 0 < f <= freq[-1]:
            continue
        order = vd.dig(h, "order")
        order = int(order) if isinstance(order, int | float) else k + 1
        amp = vd.dig(h, "amplitude_bar")
        name = f"harmonic {order} at {f:.2f} Hz" + (
            f", {amp:.4f} bar" if isinstance(amp, int | float) else ""
        )
        height = float(db(np.interp([f], freq, spec.psd_bar2_per_hz))[0])
        marks.append(HarmonicMark(order, entity_part(name), float(f), height))
    sg = vd.pressure_spectrogram(state.time_ns, state["pressure_bar"], max_hz=max_hz)
    if sg is None:
        sg_t, sg_f, sg_db = np.zeros(0, np.int64), np.zeros(0), np.zeros((0, 0), np.float32)
    else:
        sg_t, sg_f, sg_db = sg.time_ns, sg.freq_hz, db(sg.psd_bar2_per_hz)
    stride = max(1, math.ceil(sg_t.shape[0] / CURSOR_SPECTRA))
    return PumpView(
        freq_hz=freq.astype(np.float32),
        psd_db=db(spec.psd_bar2_per_hz),
        bin_width_hz=float(freq[1] - freq[0]) if freq.shape[0] > 1 else 1.0,
        floor_bar2_per_hz=floor,
        harmonics=tuple(marks),
        sg_time_ns=sg_t,
        sg_freq_hz=sg_f.astype(np.float32),
        sg_db=sg_db,
        cursor_columns=np.arange(0, sg_t.shape[0], stride),
    )


def pump_tracking(report: Mapping[str, Any]) -> tuple[np.ndarray, np.ndarray]:
    """``pump.tracking`` as (time_s, fundamental_hz) arrays (rows with nulls left out)."""
    rows = [
        (r.get("time_s"), r.get("fundamental_hz"))
        for r in vd.dig(report, "pump", "tracking") or ()
        if isinstance(r, Mapping)
    ]
    good = [(a, b) for a, b in rows if isinstance(a, int | float) and isinstance(b, int | float)]
    return np.array([a for a, _ in good], dtype=float), np.array([b for _, b in good], dtype=float)


def chattering_text(report: Mapping[str, Any]) -> str | None:
    """The chattering verdict in one line, or ``None`` when the report has none."""
    ch = vd.dig(report, "chattering")
    if not isinstance(ch, Mapping) or "visible_in_pressure" not in ch:
        return None
    visible = ch.get("visible_in_pressure")
    if not isinstance(visible, bool):
        text = "chattering: undecided"
    else:
        text = "chattering visible in pressure" if visible else "switching, not in pressure"
    reason = ch.get("reason")
    return f"{text}: {reason}" if reason else text


def quality_lane(log: TrialLog) -> list[vd.StepPhase]:
    """ "data ok" with each gap of lost ticks marked where it is."""
    lane = [vd.StepPhase(0.0, "data ok")]
    for g in log.quality.gaps:
        start = (g.time_ns - log.start_ns) * 1e-9
        lane.append(vd.StepPhase(start, f"gap: {count(g.missing_ticks, 'tick')} lost"))
        lane.append(vd.StepPhase(start + g.duration_ns * 1e-9, "data ok"))
    return lane


def rise_ends(
    log: TrialLog, steps: Sequence[Mapping[str, Any]], report: Mapping[str, Any]
) -> list[float | None]:
    """Per step, where its rise ends (the report's ``rise_end_s``, else the 90 % crossing
    of the pressure averaged over one pump period)."""
    state = log.state
    if "pressure_bar" not in state or len(state) < 2:
        return [None] * len(steps)
    f0 = vd.dig(report, "pump", "fundamental_hz")
    smooth_s = 1.0 / f0 if isinstance(f0, int | float) and f0 > 0 else 0.05
    t_s = log.seconds(state.time_ns)
    return [
        vd.rise_end(s, time_s=t_s, pressure_bar=state["pressure_bar"], smooth_s=smooth_s)
        for s in steps
    ]
