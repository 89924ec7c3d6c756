"""The time base of a log: its sample rate and its gap-free segments, defined once.

Every stage, the viewer and the HTML report read the log's :class:`Timebase`
(:attr:`pipeline.log.TrialLog.timebase`, computed once per log by :func:`timebase_of`),
so they cannot disagree on where the gaps are:

* ``rate_hz``, the nominal sample rate: the declared ``sample_rate_hz`` when the median
  spacing of the stamps agrees with it within 10 %, else the median spacing's (a log
  whose declared rate is wrong is analysed at the rate it was sampled at; the data
  quality warns about the mismatch);
* ``segments``, the maximal runs of ``/sprayer/state`` samples in which each sample
  follows the one before it: a time step above 0 and at most 1.5 nominal periods, and
  (when the log has it) a ``tick`` one more. A lost sample, a repeated or backward time,
  or a jump in the clock ends a segment.

A stage that needs the segments of one of its columns (finite values only) cuts these
further with :meth:`Timebase.where`; a series stamped on its own (``/sprayer/plant``)
takes them through :meth:`Timebase.project`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["GAP_FACTOR", "Timebase", "timebase_of"]

#: A time step longer than this many nominal periods is a gap.
GAP_FACTOR = 1.5
#: A declared rate the stamps' median spacing is within this fraction of is believed.
_DECLARED_TOLERANCE = 0.1
#: A median needs no million samples: every k-th spacing, at most this many of them.
_MEDIAN_SAMPLES = 100_000


@dataclass(frozen=True)
class Timebase:
    """``rate_hz`` (0.0 when it cannot be told: fewer than two samples, no positive
    step, no declared rate) and ``segments``, half-open index slices into the state's
    arrays (see the module docstring)."""

    rate_hz: float
    segments: tuple[slice, ...]
    #: The stamps of the state topic the segments index (int64 ns).
    time_ns: np.ndarray = field(repr=False, compare=False)

    @property
    def samples(self) -> int:
        return int(self.time_ns.shape[0])

    def where(
        self,
        valid: np.ndarray | None = None,
        *,
        start: int = 0,
        stop: int | None = None,
        min_samples: int = 1,
    ) -> tuple[slice, ...]:
        """The segments within ``[start, stop)`` of the state (indices from ``start``),
        cut further where ``valid`` (shape ``(stop - start,)``) is false; those shorter
        than ``min_samples`` left out."""
        stop = self.samples if stop is None else stop
        ok = None if valid is None else np.asarray(valid, dtype=bool)
        out: list[slice] = []
        for seg in self.segments:
            a, b = max(seg.start, start) - start, min(seg.stop, stop) - start
            if b <= a:
                continue
            pieces = [(a, b)] if ok is None else _runs(ok[a:b], offset=a)
            out.extend(slice(p, q) for p, q in pieces if q - p >= min_samples)
        return tuple(out)

    def project(
        self, time_ns: np.ndarray, valid: np.ndarray | None = None, *, min_samples: int = 1
    ) -> tuple[slice, ...]:
        """The segments of another series of the log stamped on its own (``time_ns``
        increasing): its samples from the first to the last stamp of each state segment,
        cut further where ``valid`` is false."""
        other = np.asarray(time_ns, dtype=np.int64)
        out: list[slice] = []
        ok = None if valid is None else np.asarray(valid, dtype=bool)
        for seg in self.segments:
            first, last = self.time_ns[seg.start], self.time_ns[seg.stop - 1]
            a = int(np.searchsorted(other, first, side="left"))
            b = int(np.searchsorted(other, last, side="right"))
            pieces = [(a, b)] if ok is None else _runs(ok[a:b], offset=a)
            out.extend(slice(p, q) for p, q in pieces if q - p >= min_samples)
        return tuple(out)


def _runs(ok: np.ndarray, *, offset: int) -> list[tuple[int, int]]:
    """Half-open runs of true values in ``ok``, shifted by ``offset``."""
    if ok.shape[0] == 0:
        return []
    edges = np.flatnonzero(np.diff(ok.astype(np.int8))) + 1
    starts = np.concatenate(([0], edges))
    stops = np.concatenate((edges, [ok.shape[0]]))
    keep = ok[starts]
    return [
        (int(a) + offset, int(b) + offset) for a, b in zip(starts[keep], stops[keep], strict=True)
    ]


def _median_rate_hz(time_ns: np.ndarray) -> float:
    n = time_ns.shape[0]
    if n < 2:
        return 0.0
    k = max(1, n // _MEDIAN_SAMPLES)
    diffs = time_ns[k::k] - time_ns[k - 1 : -1 : k]
    diffs = diffs[diffs > 0]
    return 1e9 / float(np.median(diffs)) if diffs.size else 0.0


def timebase_of(
    time_ns: np.ndarray, *, tick: np.ndarray | None = None, declared_hz: float | None = None
) -> Timebase:
    """The time base of a state topic (``time_ns`` int64, ``tick`` its counter when the
    log has one, ``declared_hz`` the metadata's ``sample_rate_hz``): the one definition
    of the rate and the segments (module docstring)."""
    t = np.asarray(time_ns, dtype=np.int64)
    n = int(t.shape[0])
    observed = _median_rate_hz(t)
    plausible = declared_hz is not None and np.isfinite(declared_hz) and declared_hz > 0
    if (
        plausible
        and declared_hz is not None
        and (observed == 0.0 or abs(observed - declared_hz) < _DECLARED_TOLERANCE * declared_hz)
    ):
        rate_hz = float(declared_hz)
    else:
        rate_hz = observed
    if n == 0:
        return Timebase(rate_hz, (), t)
    dt = np.diff(t)
    brk = dt <= 0
    if rate_hz > 0:
        brk |= dt > GAP_FACTOR * 1e9 / rate_hz
    if tick is not None and tick.shape[0] == n:
        brk |= np.diff(np.asarray(tick, dtype=np.int64)) != 1
    edges = np.flatnonzero(brk) + 1
    starts = np.concatenate(([0], edges)).tolist()
    stops = np.concatenate((edges, [n])).tolist()
    segments = tuple(slice(int(a), int(b)) for a, b in zip(starts, stops, strict=True))
    return Timebase(rate_hz, segments, t)
