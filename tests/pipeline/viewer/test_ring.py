"""The live view's shared-memory ring, and the child process behind it."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

import numpy as np
import pytest

from pipeline.viewer._child import ChildSink, _joined
from pipeline.viewer._layout import gather
from pipeline.viewer._ring import RingReader, RingWriter
from pipeline.viewer._sink_parts import SinkOptions
from tests.support.rrd import Recording
from trials.contract import NOZZLE_DTYPE, PLANT_DTYPE, STATE_DTYPE
from trials.errors import TrialError
from trials.source import Block, TrialEvent


def _block(rng: np.random.Generator, t0: int, rows: int, *, nozzles: int = 0) -> Block:
    def filled(dtype: np.dtype, n: int) -> np.ndarray:
        raw = rng.integers(0, 256, size=n * dtype.itemsize, dtype=np.uint8)
        out = raw.view(dtype).copy()
        out["time_ns"] = t0 + np.arange(n, dtype=np.int64) * 1_000_000
        return out

    events = [TrialEvent(t0, "note", f"at {t0}")] if nozzles else []
    return Block(
        state=filled(STATE_DTYPE, rows),
        plant=filled(PLANT_DTYPE, rows),
        nozzles=filled(NOZZLE_DTYPE, nozzles),
        events=events,
    )


def _pair(capacity_bytes: int) -> tuple[RingWriter, RingReader]:
    writer = RingWriter(capacity_bytes)
    return writer, RingReader(os.dup(writer.fd), capacity_bytes)


def _same(a: Block, b: Block) -> None:
    for name in ("state", "plant", "nozzles"):
        assert getattr(a, name).tobytes() == getattr(b, name).tobytes(), name
    assert a.events == b.events


def test_blocks_come_out_as_they_went_in_across_the_wrap_and_a_full_ring() -> None:
    rng = np.random.default_rng(7)
    writer, reader = _pair(64 * 1024)  # ~12 kB a record: it wraps every five
    sent: list[Block] = []
    got: list[Block] = []
    refused = 0
    for k in range(40):
        group = [_block(rng, k * 10**9, 37), _block(rng, k * 10**9 + 37, 60, nozzles=k % 3)]
        while not writer.put(group):  # full: nothing was written, the reader makes room
            refused += 1
            got.extend(reader.take(writer.write_pos))
        sent.append(_joined(group))
        if k % 6 == 5:
            got.extend(reader.take(writer.write_pos))
    got.extend(reader.take(writer.write_pos))
    assert refused > 0 and writer.write_pos > 4 * writer.capacity_bytes
    assert len(got) == len(sent)
    for a, b in zip(sent, got, strict=True):
        _same(a, b)
    assert reader.read_pos == writer.write_pos
    writer.close()
    reader.close()


def test_a_block_larger_than_the_ring_allows_is_cut_into_records_that_join_back() -> None:
    rng = np.random.default_rng(1)
    writer, reader = _pair(64 * 1024)
    big = _block(rng, 0, 1000, nozzles=2)  # 256 kB: four times the whole ring
    small = _block(rng, 10**9, 5)
    records = list(writer.records([big, small]))
    assert len(records) > 8
    _same(_joined([b for group in records for b in group]), Block(
        state=gather([big.state, small.state]),
        plant=gather([big.plant, small.plant]),
        nozzles=big.nozzles,
        events=big.events,
    ))  # fmt: skip
    for group in records:
        assert writer.put(group)
        assert len(list(reader.take(writer.write_pos))) == 1
    writer.close()
    reader.close()


def test_a_damaged_record_head_is_an_error_not_a_wild_read() -> None:
    writer, reader = _pair(64 * 1024)
    assert writer.put([_block(np.random.default_rng(2), 0, 10)])
    writer.set_head(0, 99)
    with pytest.raises(ValueError, match="corrupt"):
        list(reader.take(writer.write_pos))
    writer.close()
    reader.close()


def test_a_child_that_stops_reading_costs_dropped_batches_not_a_stalled_recording(
    tmp_path: Path,
) -> None:
    options = SinkOptions(
        metadata={"source": "sim"}, rrd=str(tmp_path / "stalled.rrd"), origin_ns=0
    )
    sink = ChildSink(options, batch_s=0.0, clock=time.monotonic, ring_bytes=128 * 1024)
    rng = np.random.default_rng(3)
    os.kill(sink._proc.pid, signal.SIGSTOP)  # a real child, really stopped
    try:
        t = time.monotonic()
        for k in range(12):  # ~12 kB each: the ring holds ten
            sink.on_block(_block(rng, k * 10**8, 97))
        held_s = time.monotonic() - t
    finally:
        os.kill(sink._proc.pid, signal.SIGCONT)
    assert sink.dropped_batches >= 2
    assert held_s < sink.dropped_batches * 1.0 + 2.0  # at most the full-ring wait each
    with pytest.raises(TrialError, match="batches dropped"):
        sink.close()
    rows = Recording(tmp_path / "stalled.rrd").rows("/sprayer/state")
    assert rows == sink.state_rows == 97 * (12 - sink.dropped_batches)


def test_the_writer_reuses_its_first_lap_while_the_reader_keeps_up_and_grows_it_when_not() -> None:
    rng = np.random.default_rng(4)
    writer, reader = _pair(8 * 1024 * 1024)
    first_lap = writer.lap_bytes
    assert first_lap < writer.capacity_bytes
    block = _block(rng, 0, 97)  # ~12 kB
    for _ in range(400):  # ~5 MB through a 1 MiB lap, taken as it goes
        assert writer.put([block])
        assert len(list(reader.take(writer.write_pos))) == 1
        assert writer.write_pos % writer.capacity_bytes <= first_lap
    assert writer.lap_bytes == first_lap and writer.write_pos > 4 * first_lap
    while writer.put([block]):  # the reader stops: the ring fills, the lap grows
        pass
    assert writer.lap_bytes == 2 * first_lap
    assert len(list(reader.take(writer.write_pos))) > 0
    big = _block(rng, 0, 3000)  # 384 kB: over a quarter of the lap
    assert writer.put([big]) and writer.lap_bytes >= 4 * 384_000
    _same(next(reader.take(writer.write_pos)), big)
    writer.close()
    reader.close()
