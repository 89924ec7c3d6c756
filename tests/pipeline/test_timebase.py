"""One time base: the rate and the gap-free segments every stage and the viewer read."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from pipeline.analyse import analyse
from pipeline.loader import load
from pipeline.log import TrialLog
from pipeline.replay import log_blocks
from pipeline.stages._spectral import segments_of
from pipeline.timebase import Timebase, timebase_of
from recorder.writer import write_log
from tests.support.paths import SAMPLES
from trials.source import Block

SAMPLE = SAMPLES / "site-specific.mcap"
MS = 1_000_000


def test_a_segment_ends_at_a_lost_tick_a_repeated_or_backward_time_and_a_clock_jump() -> None:
    t = np.array([0, 1, 2, 4, 5, 5, 6, 4, 5, 30, 31], dtype=np.int64) * MS
    tick = np.array([0, 1, 2, 4, 5, 6, 7, 8, 9, 10, 11])
    tb = timebase_of(t, tick=tick, declared_hz=1000.0)
    assert tb.rate_hz == 1000.0
    # lost tick (2→4), repeated time (5, 5), backward time (6→4), clock jump (5→30)
    spans = [(s.start, s.stop) for s in tb.segments]
    assert spans == [(0, 3), (3, 5), (5, 7), (7, 9), (9, 11)]
    # a column's NaNs cut further; short pieces can be left out
    valid = np.ones(11, dtype=bool)
    valid[1] = False
    assert tb.where(valid, min_samples=2) == (slice(3, 5), slice(5, 7), slice(7, 9), slice(9, 11))
    assert tb.where(start=4, stop=8) == (slice(0, 1), slice(1, 3), slice(3, 4))


def test_a_declared_rate_the_stamps_contradict_is_not_believed() -> None:
    t = np.arange(100, dtype=np.int64) * 2 * MS  # 500 Hz
    assert timebase_of(t, declared_hz=1000.0).rate_hz == pytest.approx(500.0)
    assert timebase_of(t, declared_hz=510.0).rate_hz == 510.0
    assert timebase_of(t[:1], declared_hz=None).rate_hz == 0.0


#: State ticks dropped from the sample log: three gaps, one inside a step's settling.
DROPPED = ((5_000, 5_040), (12_010, 12_300), (30_500, 30_501))


def _with_gaps(path: Path) -> Path:
    """The sample log written again with the ticks of DROPPED lost."""
    src = load(SAMPLE)
    tick = src.state["tick"]
    keep = np.ones(len(src.state), dtype=bool)
    for a, b in DROPPED:
        keep[(tick >= a) & (tick < b)] = False
    state = dataclasses.replace(
        src.state,
        time_ns=src.state.time_ns[keep],
        columns={k: v[keep] for k, v in src.state.columns.items()},
    )
    log = dataclasses.replace(src, state=state)
    start, end = int(src.state.time_ns[0]), int(src.state.time_ns[-1]) + 1
    blocks: list[Block] = list(log_blocks(log, start_ns=start, end_ns=end, block_s=0.5))
    return write_log(path, blocks, metadata=src.metadata, plan_text=src.plan_text)


def _chopped(log: TrialLog, *, every: int) -> TrialLog:
    """``log`` whose time base has a break every ``every`` samples (and its own rate)."""
    n = len(log.state)
    pieces = tuple(slice(a, min(a + every, n)) for a in range(0, n, every))
    out = dataclasses.replace(log)
    out.__dict__["timebase"] = Timebase(log.timebase.rate_hz, pieces, log.state.time_ns)
    return out


def test_every_place_agrees_on_where_the_gaps_are(tmp_path: Path) -> None:
    log = load(_with_gaps(tmp_path / "gaps.mcap"))
    tb = log.timebase
    assert len(tb.segments) == len(DROPPED) + 1
    # the data quality's gaps are the breaks of the time base, sample for sample
    after_gap = np.searchsorted(log.state.time_ns, [g.time_ns for g in log.quality.gaps]) + 1
    assert [s.start for s in tb.segments[1:]] == after_gap.tolist()
    assert sum(g.missing_ticks for g in log.quality.gaps) == sum(b - a for a, b in DROPPED)
    # the spectral helpers cut the same segments (the viewer cuts none of its own)
    p = log.state["pressure_bar"]
    assert segments_of(tb, p) == [(s.start, s.stop) for s in tb.segments]
    plant_segments = segments_of(tb, time_ns=log.plant.time_ns) if log.plant else []
    assert len(plant_segments) == len(tb.segments)


@pytest.mark.parametrize(
    ("name", "sections"),
    [
        ("site-specific", ("delay", "pump", "sections", "chattering", "limit_cycle")),
        ("paper-fig2", ("steps", "delay", "pump", "chattering", "limit_cycle")),
    ],
)
def test_every_stage_reads_the_log_s_time_base(name: str, sections: tuple[str, ...]) -> None:
    """A time base with a break every 40 ms changes what every stage that cuts segments
    finds (the steps' settling, the delay, the pump lines, the section changes, the
    chattering, the limit cycle): none of them finds its own."""
    log = load(SAMPLE.with_name(f"{name}.mcap"))
    before = analyse(log).to_dict()
    after = analyse(_chopped(log, every=40)).to_dict()
    for section in sections:
        assert before[section], section  # something to change
        assert after[section] != before[section], section
