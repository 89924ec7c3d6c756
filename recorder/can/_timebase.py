"""Whether the rig's ticks arrive at the rig's own pace: the time base of a bus log.

A bus log stamps its state rows in the rig's time, ``tick · P + offset`` with P the
declared period (:class:`SampleClock`). At the rig's pace the
offset is the least transport latency and follows it. Ticks that come faster or slower
than P (a replay or an emulation at ``--speed 3``, a rig declaring a rate it does not
keep) are not latency: followed, the offset fell with every frame and 30,000 ticks at
×3 were stamped as 15 s (the half-period floor), which an analysis read as a 2 kHz rig
with every time halved. So the pace is measured first, on the first
:data:`PACE_WINDOW_TICKS` ticks, and when it is off by more than
:data:`PACE_TOLERANCE` the clock keeps the rig's time (``SampleClock.rig_time``): each
row ``tick · P`` after the first one, whatever the arrivals; the log says so in a
``bus`` event and in ``can_arrival_speed``. The pace is then watched on, a
:data:`WATCH_WINDOW_TICKS` window at a time (wider edges: a false alarm would need every
frame of 0.2 s to come 0.2 s late), so a stream whose first ticks came at the rig's pace
(a replayer or emulator starved of CPU at its start) is switched to the rig's time from
the window where it is found off.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Final

__all__ = [
    "PACE_TOLERANCE",
    "PACE_WINDOW_TICKS",
    "WATCH_EDGE_TICKS",
    "WATCH_WINDOW_TICKS",
    "SampleClock",
    "arrival_speed",
]

#: Ticks of the rig's time over which the pace of the arrivals is measured.
PACE_WINDOW_TICKS: Final = 500
#: Ticks at each end of the window whose least latency is compared.
_EDGE_TICKS: Final = 100
#: A pace off the declared rate by more than this (relative) is another speed, not
#: jitter or clock drift: drift is ≤ 100 ppm, and a 20 ms latency burst over the
#: 0.5 s window moves the estimate by 4 %; ×2, ×3, ×0.5 are 50 % or more.
PACE_TOLERANCE: Final = 0.1
#: The windows and edges (ticks) over which the pace is watched after the first window.
WATCH_WINDOW_TICKS: Final = 2000
WATCH_EDGE_TICKS: Final = 200


def arrival_speed(
    ticks: Sequence[int],
    arrivals_ns: Sequence[int],
    period_ns: int,
    *,
    final: bool = False,
    window_ticks: int = PACE_WINDOW_TICKS,
    edge_ticks: int = _EDGE_TICKS,
) -> float | None:
    """How many times as fast as one tick per ``period_ns`` the ticks arrive (1.0 at the
    rig's own pace, 3.0 for a replay at ×3), from the least latency ``arrival − tick·P``
    in the first and in the last ``edge_ticks`` ticks of the rows given (in tick
    order). ``None`` while they span fewer than ``window_ticks`` ticks, unless
    ``final`` (the recording ends, or it has waited long enough): then whatever they
    span, 1.0 when that is too short to tell.
    """
    if not ticks:
        return 1.0 if final else None
    first, last = ticks[0], ticks[-1]
    span = last - first
    if span < window_ticks and not final:
        return None
    if span < 2 * edge_ticks:
        return 1.0
    head = min(
        a - k * period_ns for k, a in zip(ticks, arrivals_ns, strict=True) if k < first + edge_ticks
    )
    tail = min(
        a - k * period_ns for k, a in zip(ticks, arrivals_ns, strict=True) if k > last - edge_ticks
    )
    # latency = k·P·(1/s − 1) + c at speed s; the least of each end sits at an end of it
    # (the later one when the latency falls), so the two are span − edge ticks apart
    slope = (tail - head) / ((span - edge_ticks) * period_ns)
    return 1.0 / (1.0 + slope) if slope > -1.0 else float("inf")


class SampleClock:
    """Sample instants from arrival times: ``t = tick·P + offset``.

    The rig samples on its own clock at a fixed period P; frames reach the host after a
    varying latency (bus arbitration, adapter USB frames, host scheduling), sometimes in
    bursts. Stamping rows with arrival times would turn that jitter into irregular steps
    (and, to an analysis, into gaps). The offset is the least ``arrival − tick·P`` seen
    (the least transport latency): it drops at once when a frame comes in faster, and
    rises to the least value of the last second when that is higher (the rig's and the
    host's clocks drift apart by up to ~100 ppm); a jump of more than a second (rig
    restart, rate change) resets it. Steps are exactly P except where the offset moves,
    and never less than half a period per tick.

    ``rig_time`` (set when the ticks do not arrive at the rig's pace, ``_timebase``):
    the offset is that of the first row, kept (reset only when the tick goes back, a rig
    restart): every row is ``tick·P`` after the first, as the rig sampled it.
    """

    def __init__(self, *, window_ticks: int = 1000) -> None:
        self.window_ticks = window_ticks
        self.offset_ns: int | None = None
        self._tick: int | None = None
        self._time_ns: int | None = None
        self._win_min: int | None = None
        self._win_start = 0
        self.rig_time = False

    @property
    def last_tick(self) -> int | None:
        """The tick of the last row stamped (None before the first)."""
        return self._tick

    def _stamp_rig_time(
        self, ticks: list[int], arrivals_ns: list[int], period_ns: int
    ) -> list[int]:
        off, prev = self.offset_ns, self._tick
        if self._time_ns is not None and prev is not None:
            # on from the last stamp, which the half-period floor may have held above the
            # offset while the clock still followed the arrivals
            off = self._time_ns - prev * period_ns
        times = []
        for tick, arrival in zip(ticks, arrivals_ns, strict=True):
            if off is None or prev is None or tick <= prev:
                off = arrival - tick * period_ns
            times.append(tick * period_ns + off)
            prev = tick
        self.offset_ns, self._tick = off, prev
        self._time_ns = times[-1] if times else self._time_ns
        return times

    def stamp(self, ticks: list[int], arrivals_ns: list[int], period_ns: int) -> list[int]:
        if self.rig_time:
            return self._stamp_rig_time(ticks, arrivals_ns, period_ns)
        n = len(ticks)
        env = [0] * n
        off, prev = self.offset_ns, self._tick
        win_min, win_start = self._win_min, self._win_start
        for i in range(n):
            tick = ticks[i]
            lat = arrivals_ns[i] - tick * period_ns
            if off is None or prev is None or tick <= prev or abs(lat - off) > 1_000_000_000:
                off, win_min, win_start = lat, lat, tick
            else:
                off = min(off, lat)
                win_min = lat if win_min is None else min(win_min, lat)
                if tick - win_start >= self.window_ticks:
                    off = max(off, win_min)  # the latency floor rose: clock drift
                    win_min, win_start = None, tick
            env[i] = off
            prev = tick
        for i in range(n - 2, -1, -1):  # a drop later in the block bounds the rows before
            if ticks[i + 1] > ticks[i]:
                env[i] = min(env[i], env[i + 1])
        times = [t * period_ns + e for t, e in zip(ticks, env, strict=True)]
        last, last_tick = self._time_ns, self._tick
        for i in range(n):
            if last is not None and last_tick is not None and ticks[i] > last_tick:
                times[i] = max(times[i], last + (ticks[i] - last_tick) * period_ns // 2)
            last, last_tick = times[i], ticks[i]
        self.offset_ns, self._tick, self._time_ns = off, prev, last
        self._win_min, self._win_start = win_min, win_start
        return times
