"""recorder.record: a Source driven into a finished log, whatever ends it."""

from __future__ import annotations

import os
import signal
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from recorder.record import END_METADATA_NAME, EndedBy, record
from recorder.sim import SimSource
from trials.contract import METADATA_KEYS, STATE_DTYPE, TOPIC_PLANT, TOPIC_STATE
from trials.errors import OutputExistsError, SimulationError
from trials.plans import load_plan
from trials.source import Block


class CountingSource:
    """A real Source of ``n_blocks`` blocks of 100 ticks (1 kHz), with optional gaps."""

    def __init__(self, n_blocks: int, *, skip_ticks: tuple[int, ...] = ()) -> None:
        self.metadata = {k: "x" for k in METADATA_KEYS} | {"sample_rate_hz": "1000"}
        self.expected_ticks: int | None = n_blocks * 100
        self.n_blocks = n_blocks
        self.skip = set(skip_ticks)
        self.closed = False
        self.produced = 0

    def block(self, b: int) -> Block:
        ticks = [t for t in range(b * 100, b * 100 + 100) if t not in self.skip]
        state = np.zeros(len(ticks), STATE_DTYPE)
        state["tick"] = ticks
        state["time_ns"] = np.array(ticks) * 1_000_000
        state["pressure_bar"] = 2.0
        return Block(state=state)

    def blocks(self) -> Iterator[Block]:
        try:
            for b in range(self.n_blocks):
                self.produced += 1
                yield self.block(b)
                self.after_block(b)
        finally:
            self.closed = True

    def after_block(self, b: int) -> None:
        pass


def end_metadata(path: Path) -> dict[str, str]:
    with path.open("rb") as f:
        records = {m.name: m.metadata for m in make_reader(f).iter_metadata()}
    return dict(records[END_METADATA_NAME])


def state_ticks(path: Path) -> list[int]:
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        assert reader.get_summary() is not None  # a finished file
        return [d.tick for _s, _c, _m, d in reader.iter_decoded_messages(topics=[TOPIC_STATE])]


def test_simulated_plan_is_recorded_whole(tmp_path: Path) -> None:
    plan = load_plan("paper-fig2", ["duration_s=2.0"])
    path = tmp_path / "fig2.mcap"
    seen: list[tuple[int, int | None]] = []
    summary = record(
        SimSource(plan),
        path,
        plan_text=plan.to_toml(),
        progress=lambda ticks, expected: seen.append((ticks, expected)),
    )
    assert summary.ended_by is EndedBy.COMPLETE
    assert summary.ticks == 2000 and summary.lost_ticks == 0
    assert summary.duration_s == pytest.approx(2.0)
    assert summary.size_bytes == path.stat().st_size
    assert state_ticks(path) == list(range(2000))
    assert seen[-1] == (2000, 2000) and len(seen) == 20
    with path.open("rb") as f:
        reader = make_reader(f)
        summary_rec = reader.get_summary()
        assert summary_rec is not None
        counts = summary_rec.statistics.channel_message_counts  # type: ignore[union-attr]
        by_topic = {c.topic: counts[c.id] for c in summary_rec.channels.values()}
        assert by_topic[TOPIC_PLANT] == 2000
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["trial"]
        assert set(METADATA_KEYS) <= set(meta)
        assert meta["plan"] == "paper-fig2"
        (plan_att,) = list(reader.iter_attachments())
        assert plan_att.data.decode() == plan.to_toml()
    assert "recorded 2000 ticks (2.000 s)" in summary.line()
    end = end_metadata(path)
    assert end["ended_by"] == "complete" and end["ticks"] == "2000" and end["lost_ticks"] == "0"
    assert end["messages"] == str(summary.messages) and "error" not in end


def test_gaps_in_the_tick_counter_are_counted(tmp_path: Path) -> None:
    # Lost ticks inside a block and across a block boundary.
    source = CountingSource(3, skip_ticks=(5, 6, 7, 99, 100, 101))
    summary = record(source, tmp_path / "g.mcap")
    assert summary.lost_ticks == 6 and summary.ticks == 294
    assert "6 lost ticks" in summary.line()


def test_source_error_finishes_the_file_then_propagates(tmp_path: Path) -> None:
    class Failing(CountingSource):
        def after_block(self, b: int) -> None:
            if b == 2:
                raise SimulationError("pressure became NaN at 0.3 s")

    path = tmp_path / "f.mcap"
    with pytest.raises(SimulationError, match="NaN") as info:
        record(Failing(10), path)
    assert any("300 ticks" in note for note in info.value.__notes__)
    assert state_ticks(path) == list(range(300))
    end = end_metadata(path)
    assert end["ended_by"] == "error" and end["ticks"] == "300"
    assert end["error"] == "SimulationError: pressure became NaN at 0.3 s"


class Raiser:
    def __init__(self, after: int) -> None:
        self.after = after
        self.blocks: list[int] = []
        self.closed = False

    def on_block(self, block: Block) -> None:
        if len(self.blocks) >= self.after:
            raise ConnectionResetError("viewer went away")
        self.blocks.append(len(block.state))

    def close(self) -> None:
        self.closed = True


def test_failing_sink_is_dropped_and_the_recording_goes_on(tmp_path: Path) -> None:
    good, bad = Raiser(after=10**9), Raiser(after=2)
    path = tmp_path / "s.mcap"
    summary = record(CountingSource(5), path, sinks=[bad, good])
    assert summary.ended_by is EndedBy.COMPLETE and summary.ticks == 500
    assert len(good.blocks) == 5 and len(bad.blocks) == 2
    assert good.closed and bad.closed
    assert len(summary.sink_errors) == 1 and "viewer went away" in summary.sink_errors[0]
    assert state_ticks(path) == list(range(500))


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_signal_finishes_the_file_and_stops_the_source(tmp_path: Path, signum: int) -> None:
    class Signalled(CountingSource):
        def after_block(self, b: int) -> None:
            if b == 3:
                os.kill(os.getpid(), signum)

    source = Signalled(1000)
    path = tmp_path / "sig.mcap"
    before = signal.getsignal(signum)
    summary = record(source, path)
    assert summary.ended_by == signal.Signals(signum).name
    assert source.closed and source.produced == 4  # interrupted inside the source
    assert state_ticks(path) == list(range(400))
    assert signal.getsignal(signum) is before  # handlers restored
    assert end_metadata(path)["ended_by"] == signal.Signals(signum).name


def test_a_source_s_last_words_are_recorded_after_an_early_stop(tmp_path: Path) -> None:
    class Bus(CountingSource):
        """Like the CAN source: holds frames when stopped, and has counters."""

        def after_block(self, b: int) -> None:
            if b == 1:
                os.kill(os.getpid(), signal.SIGTERM)

        def final_block(self) -> Block:
            return self.block(2)

        def summary_metadata(self) -> dict[str, str]:
            return {"can_error_frames": "4"}

    path = tmp_path / "bus.mcap"
    summary = record(Bus(100), path)
    assert summary.ended_by is EndedBy.SIGTERM
    assert state_ticks(path) == list(range(300))
    end = end_metadata(path)
    assert end["can_error_frames"] == "4" and end["ended_by"] == "SIGTERM"


def test_signal_while_writing_keeps_the_block(tmp_path: Path) -> None:
    class Sink:
        def on_block(self, block: Block) -> None:
            if block.state["tick"][0] == 200:
                os.kill(os.getpid(), signal.SIGINT)

        def close(self) -> None:
            pass

    path = tmp_path / "w.mcap"
    summary = record(CountingSource(50), path, sinks=[Sink()])
    assert summary.ended_by is EndedBy.SIGINT
    # The block being handed out when the signal came was written; no later one was.
    assert state_ticks(path) == list(range(300))


def test_existing_output_is_kept(tmp_path: Path) -> None:
    path = tmp_path / "o.mcap"
    path.write_bytes(b"old")
    with pytest.raises(OutputExistsError):
        record(CountingSource(1), path)
    assert path.read_bytes() == b"old"
    summary = record(CountingSource(1), path, force=True)
    assert summary.ticks == 100
