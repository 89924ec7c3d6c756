"""Long series in a static page: a decimated first view and the full data, packed.

A one-hour 1 kHz log has 3.6 million samples a column: drawn as they are, a browser
stalls and the file is hundreds of MB of JSON. So each plot of a long series gets

- an *overview*: at most ``OVERVIEW_POINTS`` samples picked by tsdownsample's
  MinMaxLTTB (the min and max of every bucket kept, so the ripple's envelope and every
  spike survive), the union over the columns the plot draws;
- the *full* data, packed: each column as integer multiples of a quantum (time 1 µs,
  values 1e-4 of their unit: below the rig's CAN resolution of 5e-4 bar, 1e-3 V,
  5e-4 deg, so a rig log loses nothing and a simulated one at most half a quantum),
  delta-coded (int32), byte-shuffled (the four byte planes one after the other, so the
  near-constant high bytes compress to almost nothing) and zlib-deflated, then base64.
  The page inflates it with the browser's own ``DecompressionStream`` (no library, no
  request), on the first zoom that needs it.

The CustomJS in :mod:`pipeline.html._plots` switches a plot's source to the full data as
soon as its x range holds at most ``FULL_POINTS`` samples, and back to the overview.
"""

from __future__ import annotations

import base64
import zlib
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np
from tsdownsample import MinMaxLTTBDownsampler

__all__ = ["FULL_POINTS", "OVERVIEW_POINTS", "Packed", "overview_indices", "pack"]

#: Samples in a plot's first view (a few per horizontal pixel of a wide screen).
OVERVIEW_POINTS: Final = 4000
#: A zoomed view with at most this many samples is drawn from the full data.
FULL_POINTS: Final = 20_000
#: Quantum of the packed time (seconds) and values (their unit).
TIME_QUANTUM_S: Final = 1e-6
VALUE_QUANTUM: Final = 1e-4


@dataclass(frozen=True)
class Packed:
    """A column as the page decodes it: ``value = (first + cumsum(deltas)) * quantum``.

    ``data`` is base64 of the zlib stream of the byte-shuffled int32 deltas (the first
    delta is 0); NaN samples are listed in ``nan_at`` (indices), their deltas are 0.
    """

    data: str
    first: int
    quantum: float
    length: int
    nan_at: tuple[int, ...]


def pack(values: np.ndarray, *, quantum: float) -> Packed:
    """``values`` packed as :class:`Packed`; a jump beyond int32 quanta raises ValueError."""
    x = np.asarray(values, dtype=np.float64)
    nan = ~np.isfinite(x)
    filled = x.copy()
    if nan.any():  # repeat the last finite value, so a NaN costs two zero deltas
        idx = np.where(~nan, np.arange(x.shape[0]), 0)
        np.maximum.accumulate(idx, out=idx)
        filled = x[idx]
        filled[~np.isfinite(filled)] = 0.0
    q = np.round(filled / quantum).astype(np.int64)
    first = int(q[0]) if q.shape[0] else 0
    deltas = np.diff(q, prepend=first)
    if deltas.shape[0] and int(np.abs(deltas).max()) >= 2**31:
        raise ValueError("a jump too large for int32 quanta")
    planes = deltas.astype("<i4").view(np.uint8).reshape(-1, 4).T.copy()
    data = base64.b64encode(zlib.compress(planes.tobytes(), 6)).decode("ascii")
    return Packed(data, first, quantum, int(x.shape[0]), tuple(np.flatnonzero(nan).tolist()))


def overview_indices(time_s: np.ndarray, columns: Sequence[np.ndarray], n_out: int) -> np.ndarray:
    """Sorted indices of at most about ``n_out`` samples per column (MinMaxLTTB), their
    union over ``columns``; all indices when the series is short already."""
    n = int(time_s.shape[0])
    if n <= n_out:
        return np.arange(n)
    picked = [np.array([0, n - 1])]
    down = MinMaxLTTBDownsampler()  # type: ignore[no-untyped-call]
    for col in columns:
        y = np.asarray(col, dtype=np.float64)
        finite = np.isfinite(y)
        if finite.sum() < 3:
            continue
        where = np.flatnonzero(finite)
        idx = down.downsample(time_s[where], y[where], n_out=n_out, parallel=False)
        picked.append(where[np.asarray(idx, dtype=np.int64)])
        picked.append(_gap_edges(y))
    return np.unique(np.concatenate(picked))


def _gap_edges(y: np.ndarray) -> np.ndarray:
    """The samples around each NaN run, so the overview breaks the line where data stop."""
    nan = ~np.isfinite(y)
    edges = np.flatnonzero(nan[1:] != nan[:-1])
    return np.unique(np.concatenate((edges, edges + 1)))
