"""LiveSink, replay and the `trial view` / `trial replay` commands (.rrd files only)."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from pipeline.loader import load
from pipeline.replay import log_blocks, play, replay_window
from pipeline.viewer import LiveSink
from recorder.writer import write_log
from tests.support.rrd import Recording, synthetic_log
from trials.cli import app
from trials.contract import METADATA_KEYS
from trials.errors import TrialError
from trials.source import Block

runner = CliRunner()


class FakeClock:
    """A wall clock that only moves when told to (or when slept on)."""

    def __init__(self) -> None:
        self.now = 0.0
        self.slept: list[float] = []

    def __call__(self) -> float:
        return self.now

    def sleep(self, seconds: float) -> None:
        self.slept.append(seconds)
        self.now += seconds


class Collect:
    """A BlockSink that records when each block arrived."""

    def __init__(self, clock: FakeClock) -> None:
        self.clock = clock
        self.arrivals: list[tuple[float, Block]] = []
        self.closed = False

    def on_block(self, block: Block) -> None:
        self.arrivals.append((self.clock(), block))

    def close(self) -> None:
        self.closed = True


@pytest.fixture(scope="module")
def mcap_path(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A real log through the project's writer: the synthetic trial, 6 s with a gap."""
    log = synthetic_log(duration_s=6.0, step_s=3.0, gap_at_s=4.0)
    path = tmp_path_factory.mktemp("live") / "synthetic.mcap"
    written_by_writer = ("schema_version", "software_version", "started_at")
    meta = {k: "" for k in METADATA_KEYS if k not in written_by_writer}
    meta |= dict(log.metadata) | {"sample_rate_hz": "1000"}
    start, end = replay_window(log, from_s=None, to_s=None)
    write_log(path, log_blocks(log, start_ns=start, end_ns=end, block_s=0.1), metadata=meta)
    return path


def test_log_blocks_give_back_the_window_exactly() -> None:
    log = synthetic_log(duration_s=4.0, gap_at_s=2.0)
    start, end = replay_window(log, from_s=1.0, to_s=3.5)
    blocks = list(log_blocks(log, start_ns=start, end_ns=end, block_s=0.025))
    state = np.concatenate([b.state for b in blocks])
    inside = (log.state.time_ns >= start) & (log.state.time_ns < end)
    np.testing.assert_array_equal(state["time_ns"], log.state.time_ns[inside])
    np.testing.assert_array_equal(state["pressure_bar"], log.state["pressure_bar"][inside])
    np.testing.assert_array_equal(state["tick"], log.state["tick"][inside])
    # The nozzle state in force at 1 s (set at 0 s) comes with the first block.
    assert blocks[0].nozzles.shape[0] == 1 and blocks[0].nozzles["open_mask"][0] == 0b1111111
    assert sum(b.nozzles.shape[0] for b in blocks) == 2  # and the change at 3 s
    assert [e.kind for b in blocks for e in b.events] == []  # events at 0 s and 5 s are outside


def test_play_keeps_a_scaled_wall_clock_schedule() -> None:
    log = synthetic_log(duration_s=2.0, gap_at_s=None)
    start, end = replay_window(log, from_s=0.5, to_s=None)
    clock = FakeClock()
    sink = Collect(clock)
    stats = play(
        log_blocks(log, start_ns=start, end_ns=end, block_s=0.1), sink, speed=4.0,
        start_ns=start, clock=clock, sleep=clock.sleep,
    )  # fmt: skip
    assert sink.closed and stats.blocks == len(sink.arrivals) == 15
    for arrived, block in sink.arrivals:  # each block when its last sample is due at ×4
        due = (int(block.state["time_ns"][-1]) - start) * 1e-9 / 4.0
        assert arrived == pytest.approx(due, abs=1e-9)
    assert stats.max_late_s == 0.0
    assert stats.log_s == pytest.approx(1.499, abs=1e-9)


def test_play_refuses_a_speed_that_is_not_positive() -> None:
    log = synthetic_log(duration_s=1.0, gap_at_s=None)
    with pytest.raises(TrialError, match="speed"):
        play(iter(()), Collect(FakeClock()), speed=0.0, start_ns=log.start_ns)


@pytest.mark.parametrize(("from_s", "to_s"), [(2.0, 1.0), (5.0, None), (-1.0, None), (0.0, 0.0)])
def test_replay_window_outside_the_log_is_one_clear_error(from_s: Any, to_s: Any) -> None:
    log = synthetic_log(duration_s=2.0, gap_at_s=None)
    with pytest.raises(TrialError, match="replay"):
        replay_window(log, from_s=from_s, to_s=to_s)


def test_live_sink_batches_on_the_wall_clock(tmp_path: Path) -> None:
    log = synthetic_log(duration_s=1.2, gap_at_s=None)
    clock = FakeClock()
    # In this process: the child batches on its own wall clock (test below).
    sink = LiveSink(
        metadata=log.metadata,
        rrd=tmp_path / "live.rrd",
        batch_s=0.09375,
        clock=clock,
        in_process=True,
    )
    start, end = replay_window(log, from_s=None, to_s=None)
    for block in log_blocks(log, start_ns=start, end_ns=end, block_s=0.1):
        clock.now += 0.03125  # three blocks make one batch
        sink.on_block(block)
    sink.close()
    sink.close()  # idempotent
    rec = Recording(tmp_path / "live.rrd")
    assert len(rec.temporal["/sprayer/state"]) == 4  # 12 blocks, one send_columns per 3
    assert rec.rows("/sprayer/state") == sink.state_rows == len(log.state)
    np.testing.assert_array_equal(
        rec.values("/sprayer/state", "state:pressure_bar"), log.state["pressure_bar"]
    )
    np.testing.assert_array_equal(rec.times_ns("/sprayer/state"), log.state.time_ns - start)
    assert rec.rows("/sprayer/plant") == len(log.state)
    assert rec.rows("/nozzles/sections") == 1  # the change at 3 s is after this log's end
    assert "Events" in rec.blueprint_text and "Report" not in rec.blueprint_text
    assert "state:voltage_v" in rec.blueprint_text and "plant:delay_s" in rec.blueprint_text


def test_live_sink_of_a_rig_waits_for_a_state_sample_to_anchor_time(tmp_path: Path) -> None:
    sink = LiveSink(
        metadata={"source": "can"}, rrd=tmp_path / "rig.rrd", batch_s=0.0, in_process=True
    )
    sink.on_block(Block())  # nothing yet: no time origin
    log = synthetic_log(duration_s=0.5, gap_at_s=None, with_plant=False)
    start, end = replay_window(log, from_s=None, to_s=None)
    for block in log_blocks(log, start_ns=start, end_ns=end):
        sink.on_block(block)
    sink.close()
    rec = Recording(tmp_path / "rig.rrd")
    assert rec.times_ns("/sprayer/state")[0] == 0
    assert "/sprayer/plant" not in rec.temporal
    assert not [s for s in rec.blueprint_text if s.startswith("plant:")]


def test_live_sink_in_its_child_process_delivers_every_row(tmp_path: Path) -> None:
    log = synthetic_log(duration_s=2.0, gap_at_s=None)
    sink = LiveSink(metadata=log.metadata, rrd=tmp_path / "child.rrd", batch_s=0.05)
    start, end = replay_window(log, from_s=None, to_s=None)
    for block in log_blocks(log, start_ns=start, end_ns=end, block_s=0.1):
        sink.on_block(block)
    sink.close()
    assert sink.state_rows == len(log.state)
    rec = Recording(tmp_path / "child.rrd")
    # 20 blocks handed over at once: the child sends them in one or two batches
    assert 1 <= len(rec.temporal["/sprayer/state"]) <= 3
    np.testing.assert_array_equal(
        rec.values("/sprayer/state", "state:sliding_deg"), log.state["sliding_deg"]
    )
    assert "Events" in rec.blueprint_text


def test_live_sink_child_failure_is_a_trial_error(tmp_path: Path) -> None:
    # The parent's checks pass (the folder exists); the child cannot create a file
    # where a directory is, and its error comes back as one line.
    sink = LiveSink(metadata={}, rrd=tmp_path, batch_s=0.0)
    log = synthetic_log(duration_s=0.3, gap_at_s=None)
    start, end = replay_window(log, from_s=None, to_s=None)
    with pytest.raises(TrialError, match=r"live view: cannot open the viewer outputs.*directory"):
        for block in log_blocks(log, start_ns=start, end_ns=end):
            sink.on_block(block)
            time.sleep(0.05)
        sink.close()


def test_live_sink_refuses_outputs_that_cannot_work(tmp_path: Path) -> None:
    with pytest.raises(TrialError, match="nothing to show"):
        LiveSink(metadata={})
    with pytest.raises(TrialError, match="not a Rerun viewer URL"):
        LiveSink(metadata={}, connect="localhost:9876")


def test_cli_replay_plays_the_window_into_an_rrd(mcap_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "replay.rrd"
    args = ["replay", str(mcap_path), "--speed", "50", "--from", "1.5", "--to", "3.5"]
    result = runner.invoke(app, [*args, "--rrd", str(out)])
    assert result.exit_code == 0, result.output
    assert "replayed 1.999 s of log" in result.output  # to the last sample before 3.5 s
    wall_s = float(result.output.split(" in ")[1].split(" s ")[0])
    assert wall_s >= 1.999 / 50  # paced, not as fast as possible
    log = load(mcap_path)
    rec = Recording(out)
    t = rec.times_ns("/sprayer/state")
    assert t[0] == 1_500_000_000 and t[-1] == 3_499_000_000  # trial_time from the log start
    assert rec.rows("/sprayer/state") == 2000
    inside = (log.seconds(log.state.time_ns) >= 1.5) & (log.seconds(log.state.time_ns) < 3.5)
    np.testing.assert_array_equal(
        rec.values("/sprayer/state", "state:voltage_v"), log.state["voltage_v"][inside]
    )
    again = runner.invoke(app, [*args, "--rrd", str(out)])
    assert again.exit_code == 2 and "exists" in again.output


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        (["--to", "nowhere"], "neither a time in seconds nor a replay target"),
        (["--speed", "0"], "--speed"),
        (["--from", "4", "--to", "2"], "nothing to replay"),
        (["--to", "nan"], "finite"),
    ],
)
def test_cli_replay_bad_options_exit_2_with_one_line(
    mcap_path: Path, tmp_path: Path, extra: list[str], message: str
) -> None:
    result = runner.invoke(
        app, ["replay", str(mcap_path), "--rrd", str(tmp_path / "x.rrd"), *extra]
    )
    assert result.exit_code == 2
    assert message in result.output
    assert "Traceback" not in result.output


def test_cli_replay_of_a_file_that_is_not_a_log(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mcap"
    bad.write_text("not an mcap file")
    result = runner.invoke(app, ["replay", str(bad), "--rrd", str(tmp_path / "x.rrd")])
    assert result.exit_code == 2 and "Traceback" not in result.output
    assert len(result.output.strip().splitlines()) == 1


def test_cli_view_two_logs_side_by_side(mcap_path: Path, tmp_path: Path) -> None:
    out = tmp_path / "view.rrd"
    result = runner.invoke(app, ["view", str(mcap_path), str(mcap_path), "--rrd", str(out)])
    assert result.exit_code == 0, result.output
    rec = Recording(out)
    log = load(mcap_path)
    for run in ("synthetic", "synthetic_2"):
        assert rec.rows(f"/runs/{run}/sprayer/state") == len(log.state)
        doc = rec.lists(f"/runs/{run}/report", "TextDocument:text", static=True)[0]
        assert "## Checks" in (doc[0] if isinstance(doc, list) else doc)
    assert "/runs/synthetic/findings/data_quality" in rec.temporal


def test_replay_targets_are_one_read_only_table(mcap_path: Path) -> None:
    """The targets are named in one place (trials/cli/view.py), not added by another
    module at import time; ``--to`` with another name lists them."""
    from trials.cli.view import REPLAY_TARGETS

    assert sorted(REPLAY_TARGETS) == ["can", "viewer"]
    with pytest.raises(TypeError):
        REPLAY_TARGETS["probe"] = lambda log, request: None  # type: ignore[index]
    result = runner.invoke(app, ["replay", str(mcap_path), "--to", "probe"])
    assert result.exit_code == 2
    assert "neither a time in seconds nor a replay target (can, viewer)" in result.stderr
