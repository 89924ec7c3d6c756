"""How the CAN commands end on SIGINT and SIGTERM, as real processes with real signals.

``trial emulate`` and ``trial replay --to can`` run on python-can's ``udp_multicast``
bus (a port of each test's own) and are watched from this process; each is started the
way a non-interactive shell starts ``cmd &``, with SIGINT inherited as ignored, which
they must not keep. ``trial record`` runs with its in-process emulator on the
``virtual`` bus. Plus the decoder's side of the end of a recording: a tick cut in two by
the end is not a partial tick, one missing its part B in the middle still is.
"""

from __future__ import annotations

import json
import os
import random
import re
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from types import CodeType, FrameType

import can
import numpy as np
import pytest

import recorder.can as rcan
from pipeline.loader import load, load_topic
from pipeline.log import frames_from_series
from recorder.can._bus import message_from_frame
from recorder.can._timebase import SampleClock
from recorder.can.codec import RigCodec, RigEncoder
from recorder.can.decoder import RigDecoder
from recorder.record import record
from recorder.sim import SimSource
from tests.support.processes import finish
from tests.support.waits import wait_for_ticks
from trials.contract import STATE_FIELDS
from trials.plans import load_plan
from trials.source import CanFrame

pytestmark = pytest.mark.slow

_SIGNALS = [signal.SIGINT, signal.SIGTERM]
_PART_A, _PART_B = 0x100, 0x101


def _port() -> int:
    return random.randrange(20000, 60000)


def _group() -> str:
    return f"239.255.{random.randrange(1, 255)}.{random.randrange(1, 255)}"


def _trial_in_background(*args: str, port: int) -> subprocess.Popen[str]:
    """``trial ARGS`` as ``sh -c 'trial ARGS &'`` starts it: SIGINT ignored (the shell's
    ``trap '' INT`` then ``exec``, so the pid is trial's own)."""
    return subprocess.Popen(
        ["sh", "-c", 'trap "" INT; exec "$0" "$@"', sys.executable, "-m", "trials", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, CAN_CONFIG=json.dumps({"port": port}), PYTHONUNBUFFERED="1"),
    )


class _Watcher(threading.Thread):
    """Every frame on the group, read as it comes (a UDP socket left unread drops)."""

    def __init__(self, group: str, port: int) -> None:
        super().__init__(daemon=True)
        self.bus = rcan.open_bus(interface="udp_multicast", channel=group, port=port)
        self.seen: list[can.Message] = []
        self.first = threading.Event()
        self.last_rx = time.monotonic()
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.is_set():
            msg = self.bus.recv(0.05)
            if msg is not None:
                self.seen.append(msg)
                self.last_rx = time.monotonic()
                self.first.set()

    def wait_for_frames(self, frames: int, timeout_s: float = 60.0) -> None:
        """Until at least ``frames`` frames came (polled; a generous overall timeout)."""
        if not self.first.wait(timeout_s):
            pytest.fail("nothing came on the bus")
        deadline = time.monotonic() + timeout_s
        while len(self.seen) < frames:
            if time.monotonic() > deadline:
                pytest.fail(f"only {len(self.seen)} of {frames} frames came")
            time.sleep(0.02)

    def quiet(self, quiet_s: float = 0.5) -> list[can.Message]:
        """What came, once nothing has for ``quiet_s``."""
        while time.monotonic() - self.last_rx < quiet_s:
            time.sleep(0.05)
        return list(self.seen)

    def __enter__(self) -> _Watcher:
        self.start()
        return self

    def __exit__(self, *_exc: object) -> None:
        self.done.set()
        self.join(2.0)
        self.bus.shutdown()


@pytest.fixture
def listening_recorder(tmp_path: Path) -> Iterator[tuple[subprocess.Popen[str], Path, str, int]]:
    """``trial record --source can`` on a fresh group and port, once it is listening."""
    port, group, out = _port(), _group(), tmp_path / "rec.mcap"
    rec = subprocess.Popen(
        [
            *(sys.executable, "-m", "trials", "record", "--source", "can"),
            *("--interface", "udp_multicast", "--channel", group, "-o", str(out)),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=dict(os.environ, CAN_CONFIG=json.dumps({"port": port})),
    )
    assert rec.stderr is not None
    first = rec.stderr.readline()
    if not first.startswith("listening on "):
        finish(rec, 5)
        pytest.fail(f"the recorder did not start listening: {first}")
    try:
        yield rec, out, group, port
    finally:
        if rec.poll() is None:
            rec.kill()
            rec.wait()


def _signal_once_sending(
    proc: subprocess.Popen[str], watcher: _Watcher, signum: int
) -> tuple[str, str, list[can.Message]]:
    """``signum`` to ``proc`` once 800 of its frames came; its output and the frames seen."""
    try:
        watcher.wait_for_frames(800)
        proc.send_signal(signum)
        stdout, stderr = finish(proc, 10)
        return stdout, stderr, watcher.quiet()
    finally:
        finish(proc, 1)


@pytest.mark.parametrize("signum", _SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_emulate_ends_on_a_signal_with_the_stop_event_and_counts_only_sent_ticks(
    listening_recorder: tuple[subprocess.Popen[str], Path, str, int], signum: int
) -> None:
    rec, out, group, port = listening_recorder
    name = signal.Signals(signum).name
    with _Watcher(group, port) as watcher:
        emu = _trial_in_background(
            "emulate", "--duration", "30", "--interface", "udp_multicast", "--channel", group,
            port=port,
        )  # fmt: skip
        stdout, stderr, seen = _signal_once_sending(emu, watcher, signum)
    assert emu.returncode == 0, stderr
    assert "Traceback" not in stderr
    line = stdout.strip().splitlines()[-1]
    assert f"stopped by {name}" in line, line
    match = re.match(r"sent (\d+) frames, (\d+) ticks", line)
    assert match is not None, line
    frames_sent, ticks_sent = int(match[1]), int(match[2])
    assert 300 < ticks_sent < 30_000
    # what the emulator says it sent is what went out: whole ticks, then the stop event
    ids = [m.arbitration_id for m in seen]
    assert len(seen) == frames_sent
    assert ids.count(_PART_A) == ids.count(_PART_B) == ticks_sent
    _, rec_err = finish(rec, 10)  # the rig's stop ends it at once, not an idle fault
    assert rec.returncode == 0, rec_err
    log = load(out)
    assert log.state["tick"].tolist() == list(range(ticks_sent))
    summary = next(e.detail for e in log.events if e.detail.startswith("summary:"))
    assert "end='rig sent stop'" in summary and "partial_ticks=0" in summary, summary
    stop = [e.detail for e in log.events if e.kind == "stop"]
    assert stop == ["emulation interrupted"]


@pytest.fixture(scope="module")
def can_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 3 s rig recording (6,000-odd frames), emulated at 4× on a virtual bus: its
    frames span 0.75 s, replayed at ×0.25 they take 3 s."""
    out = tmp_path_factory.mktemp("signals") / "rig.mcap"
    plan = load_plan("paper-fig2", ["duration_s=3.0"])
    record(rcan.open_source(interface="virtual", channel="", emulate_plan=plan, speed=4.0), out)
    return out


@pytest.mark.parametrize("signum", _SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_replay_to_can_ends_on_a_signal_with_its_summary_and_no_frame_of_its_own(
    can_log: Path, signum: int
) -> None:
    port, group = _port(), _group()
    name = signal.Signals(signum).name
    logged = list(frames_from_series(load_topic(can_log, "/can/frames")))
    with _Watcher(group, port) as watcher:
        player = _trial_in_background(
            "replay", str(can_log), "--to", "can", "--interface", "udp_multicast",
            "--channel", group, "--speed", "0.25", port=port,
        )  # fmt: skip
        stdout, stderr, seen = _signal_once_sending(player, watcher, signum)
    assert player.returncode == 0, stderr
    assert stderr.strip() == "", stderr
    line = stdout.strip().splitlines()[-1]
    match = re.match(r"replayed (\d+) frames in [\d.]+ s \(×0.25, at most [\d.]+ ms late", line)
    assert match is not None and line.endswith(f", stopped by {name})"), line
    sent = int(match[1])
    assert 0 < sent < len(logged)
    # exactly the log's first frames, nothing added (no stop event of the replayer's own)
    assert len(seen) == sent
    assert [(m.arbitration_id, bytes(m.data)) for m in seen] == [
        (f.arbitration_id, f.data) for f in logged[:sent]
    ]


@pytest.mark.parametrize("signum", _SIGNALS, ids=lambda s: signal.Signals(s).name)
def test_a_signal_to_record_leaves_no_partial_last_tick(tmp_path: Path, signum: int) -> None:
    out = tmp_path / "cut.mcap"
    proc = subprocess.Popen(
        [
            *(sys.executable, "-m", "trials", "record", "--source", "can", "--emulate"),
            *("--plan", "paper-fig2", "--duration", "60"),
            *("--interface", "virtual", "--channel", "", "-o", str(out)),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for_ticks(out, 400)  # a chunk of the recording is on disk
        proc.send_signal(signum)
        _, stderr = finish(proc, 10)
    finally:
        finish(proc, 1)
    assert proc.returncode == 0, stderr
    log = load(out)
    assert len(log.state) > 300
    for field in STATE_FIELDS[1:]:
        assert not np.isnan(log.state[field]).any(), field
    bus = [e.detail for e in log.events if e.kind == "bus"]
    assert not [d for d in bus if d.startswith("partial tick")], bus
    summary = next(d for d in bus if d.startswith("summary:"))
    assert "partial_ticks=0" in summary and "end='interrupted'" in summary, summary
    assert f"ticks={len(log.state)} " in summary
    # every frame is kept: a part A the interrupt cut from its part B is in /can/frames
    ids = load_topic(out, "/can/frames").columns["arbitration_id"]
    assert int(np.sum(ids == _PART_B)) == len(log.state)
    assert int(np.sum(ids == _PART_A)) - len(log.state) in (0, 1)
    info = subprocess.run(
        [sys.executable, "-m", "trials", "info", str(out)], capture_output=True, text=True
    )
    assert info.returncode == 0 and "NaN" not in info.stdout + info.stderr


def _rig_frames(ticks: int) -> list[CanFrame]:
    plan = load_plan("paper-fig2", [f"duration_s={ticks / 1000}"])
    src = SimSource(plan)
    encoder = RigEncoder(RigCodec(), metadata=src.metadata, sample_rate_hz=1000.0)
    return [f for block in src.blocks() for f in encoder.frames(block)]


def _without_part_b(frames: list[CanFrame], tick: int) -> list[CanFrame]:
    b = [i for i, f in enumerate(frames) if f.arbitration_id == _PART_B][tick]
    return frames[:b] + frames[b + 1 :]


@pytest.mark.parametrize("cut", [True, False], ids=["cut by us", "fault"])
def test_a_tick_cut_at_the_end_is_not_partial_one_in_the_middle_is(cut: bool) -> None:
    frames = _rig_frames(6)
    frames = _without_part_b(_without_part_b(frames, 5), 2)  # B of the last and of tick 2
    frames = frames[: max(i for i, f in enumerate(frames) if f.arbitration_id == _PART_A) + 1]
    dec = RigDecoder(RigCodec())
    for f in frames:
        dec.feed(f)
    block = dec.take_block(frames[-1].time_ns, final=True, cut=cut)
    ticks = block.state["tick"].tolist()
    assert ticks == ([0, 1, 2, 3, 4] if cut else [0, 1, 2, 3, 4, 5])
    assert len(block.frames) == len(frames)  # the cut tick's part A stays in /can/frames
    assert np.isnan(block.state["angle_meas_deg"][2])  # the mid-recording partial tick
    partial = [e.detail for e in block.events if e.detail.startswith("partial tick")]
    assert dec.counters.partial_ticks == (1 if cut else 2)
    assert partial[0] == "partial tick: tick 2 lacks part A or B"
    assert dec.counters.ticks == len(ticks)


def _interrupt_at(code: CodeType, *, nth: int, only: str | None = None) -> Callable[..., None]:
    """A profile hook that raises a real SIGINT in this process at the ``nth`` call of
    ``code`` (with local ``name == only``, when given), inside that call, then removes
    itself: the interleaving of a Ctrl-C that comes while the recorder decodes."""
    calls = 0

    def hook(frame: FrameType, event: str, _arg: object) -> None:
        nonlocal calls
        if event != "call" or frame.f_code is not code:
            return
        if only is not None and frame.f_locals.get("name") != only:
            return
        calls += 1
        if calls == nth:
            sys.setprofile(None)
            signal.raise_signal(signal.SIGINT)

    return hook


_INSIDE = {
    # between taking a part B off the reader's queue and feeding it to the decoder
    "feeding part B": (RigDecoder.feed.__code__, 100, None),
    # while a part B is decoded (its frame already kept, the row not yet complete)
    "decoding part B": (RigCodec.decode.__code__, 50, "ControllerStateB"),
    # while a block is taken (frames and events already moved out of the decoder)
    "taking a block": (SampleClock.stamp.__code__, 1, None),
}


@pytest.mark.parametrize("where", list(_INSIDE))
def test_ctrl_c_inside_the_decoder_loses_no_frame_and_leaves_no_half_tick(
    tmp_path: Path, where: str
) -> None:
    """A Ctrl-C that comes while frames are decoded, with more frames queued behind: the
    recording ends with every tick whole and every frame kept. (It used to be raised in
    the decoder's middle, which then went on with the queue: a NaN half tick, and frames
    or a whole block lost.)"""
    channel = f"race-{random.randrange(1 << 30):x}"
    frames = [f for f in _rig_frames(200) if f.arbitration_id not in (0x120, 0x121)]  # no stop
    junk = can.Message(arbitration_id=0x7FF, is_extended_id=False)  # starts the recording

    def send(*messages: can.Message) -> None:
        with can.Bus(interface="virtual", channel=channel) as bus:
            for m in messages:
                bus.send(m)

    src = rcan.open_source(
        interface="virtual", channel=channel, announce_timeout_s=0.01,
        on_listening=lambda: send(junk),
    )  # fmt: skip
    send(*(message_from_frame(f) for f in frames))
    deadline = time.monotonic() + 30
    while len(src._reader.queue) < len(frames) and time.monotonic() < deadline:
        time.sleep(0.01)  # every frame queued before the first block is decoded
    assert len(src._reader.queue) >= len(frames)  # (the first frame may be in it too)
    code, nth, only = _INSIDE[where]
    sys.setprofile(_interrupt_at(code, nth=nth, only=only))
    try:
        summary = record(src, tmp_path / "race.mcap")
    finally:
        sys.setprofile(None)
    assert summary.ended_by == "SIGINT"
    log = load(tmp_path / "race.mcap")
    assert log.state["tick"].tolist() == list(range(200))
    for field in STATE_FIELDS[1:]:
        assert not np.isnan(log.state[field]).any(), field
    assert len(load_topic(tmp_path / "race.mcap", "/can/frames")) == len(frames) + 1
    summary_event = next(e.detail for e in log.events if e.detail.startswith("summary:"))
    assert "partial_ticks=0" in summary_event and "end='interrupted'" in summary_event


def test_ctrl_c_before_the_first_frame_leaves_no_log(
    listening_recorder: tuple[subprocess.Popen[str], Path, str, int],
) -> None:
    """Stopped before the rig ever sent a frame, the recorder records nothing: no empty
    log blocks the next try (exit 130, ``interrupted``)."""
    rec, out, _group, _port = listening_recorder
    # past the 1.5 s wait for the rig's announcement (a recorder once started its log
    # then, and gave up 5 s later); not a race: any longer wait must end the same way
    time.sleep(2.0)  # not timing: any wait ends the same way
    rec.send_signal(signal.SIGINT)
    _, stderr = finish(rec, 30)
    assert rec.returncode == 130, stderr
    assert stderr.strip() == "interrupted: nothing written"
    assert not out.exists()
