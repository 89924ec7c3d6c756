"""The pressure spectra the harmonics stage carries for a renderer: its PSD and a spectrogram.

The PSD is the Welch estimate the stage searched its lines in (high-passed pressure, the
stage's resolution and excerpt). The spectrogram is the short-time PSD of the pressure
over the whole log; it is computed only when first asked for (``trial analyse`` without a
viewer or a page never needs it) from the arrays the stage already holds, and kept.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ._spectral import Segments, periodogram_hann

__all__ = ["LazySpectrogram", "PressurePsd", "Spectrogram", "window_samples"]


@dataclass(frozen=True, eq=False)
class PressurePsd:
    """Welch PSD of the pressure: ``psd_bar2_per_hz`` at ``freq_hz`` (both shape (m,))."""

    freq_hz: np.ndarray
    psd_bar2_per_hz: np.ndarray


@dataclass(frozen=True, eq=False)
class Spectrogram:
    """``psd_bar2_per_hz[i, j]`` (float32) at ``freq_hz[i]`` for the window centred at
    ``time_s[j]`` (s from the log start)."""

    time_s: np.ndarray
    freq_hz: np.ndarray
    psd_bar2_per_hz: np.ndarray


def window_samples(rate_hz: float, window_s: float) -> int:
    """A power of two near ``rate_hz · window_s`` (at least 16): FFTs stay fast at any rate."""
    return int(2 ** max(4, round(math.log2(max(16.0, rate_hz * window_s)))))


class LazySpectrogram:
    """The spectrogram of one pressure column, computed on the first :meth:`get`.

    Windows of ``window_s`` (a power of two of samples), one after the other inside each
    gap-free segment (a window never spans a gap), each with its linear trend removed and
    a Hann taper; when the log holds more than ``max_windows`` windows, evenly spread ones
    are kept, so an hours-long log gives a few MB. Frequencies up to ``max_hz``.
    """

    def __init__(
        self,
        time_ns: np.ndarray,
        pressure_bar: np.ndarray,
        segments: Segments,
        *,
        origin_ns: int,
        rate_hz: float,
        window_s: float,
        max_windows: int,
        max_hz: float,
    ) -> None:
        # the log's own arrays (no copy): keeping them costs nothing while the log lives
        self._time_ns, self._pressure_bar, self._segments = time_ns, pressure_bar, list(segments)
        self._origin_ns, self._rate_hz = origin_ns, rate_hz
        self._window_s, self._max_windows, self._max_hz = window_s, max_windows, max_hz
        self._value: Spectrogram | None = None
        self._done = False

    def get(self) -> Spectrogram | None:
        """The spectrogram, or None when no segment holds one window."""
        # no lock: two threads asking at once both compute the same value, and it stays
        # picklable
        if not self._done:
            self._value = self._compute()
            self._done = True
        return self._value

    def _compute(self) -> Spectrogram | None:
        nper = window_samples(self._rate_hz, self._window_s)
        starts = np.array(
            [i for s, e in self._segments for i in range(s, e - nper + 1, nper)], np.int64
        )
        if starts.size == 0:
            return None
        if starts.size > self._max_windows:
            pick = np.linspace(0, starts.size - 1, self._max_windows).astype(np.int64)
            starts = starts[pick]
        frames = self._pressure_bar[starts[:, None] + np.arange(nper)[None, :]]
        freq, pxx = periodogram_hann(frames, rate_hz=self._rate_hz)
        keep = freq <= self._max_hz
        centres = self._time_ns[starts + nper // 2]
        return Spectrogram(
            time_s=(centres - self._origin_ns) * 1e-9,
            freq_hz=freq[keep],
            psd_bar2_per_hz=np.ascontiguousarray(pxx[:, keep].T, dtype=np.float32),
        )
