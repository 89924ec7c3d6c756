"""The CAN path on python-can's virtual bus: emulate → record, replay, faults, CLI."""

from __future__ import annotations

import os
import signal
import subprocess
import threading
import time
import uuid
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from typer.testing import CliRunner

import recorder.can as rcan
from pipeline.loader import load, load_topic
from pipeline.log import frames_from_series
from recorder.can._bus import frame_from_message, message_from_frame
from recorder.can.codec import RigCodec
from recorder.can.decoder import RigDecoder
from recorder.can.emulator import run_emulation
from recorder.record import record
from recorder.sim import SimSource
from tests.support.processes import emulated_can_recording, trial_argv
from tests.support.waits import wait_for_ticks
from trials.cli import app
from trials.contract import STATE_FIELDS
from trials.plans import Plan, load_plan
from trials.source import CanFrame

FIELDS = STATE_FIELDS[1:]
#: The bus carries each field rounded to its DBC resolution (test_codec pins them).
RES = {name: sig.resolution for name, sig in RigCodec().state.items()}


def _channel() -> str:
    return f"test-{uuid.uuid4().hex[:8]}"


def _sender(channel: str, frames: Sequence[CanFrame | can.Message] = ()) -> Callable[[], None]:
    """Sends ``frames`` (default: one frame of an id the rig does not use) on ``channel``:
    an ``on_listening`` for ``open_source``, which waits for the bus's first frame."""

    def send() -> None:
        with can.Bus(interface="virtual", channel=channel) as bus:
            for f in frames or [can.Message(arbitration_id=0x7FF, is_extended_id=False)]:
                bus.send(f if isinstance(f, can.Message) else message_from_frame(f))

    return send


def _recording(channel: str, out: Path, **options: Any) -> tuple[threading.Thread, dict[str, Any]]:
    """``open_source`` + ``record`` of ``out`` from ``channel`` in a thread, returned once it
    listens (nothing sent from then on is missed); the thread leaves ``source``,
    ``summary`` or ``error`` in the dict."""
    result: dict[str, Any] = {}
    listening = threading.Event()

    def run() -> None:
        try:
            src = rcan.open_source(
                interface="virtual", channel=channel, on_listening=listening.set, **options
            )
            result["source"] = src
            result["summary"] = record(src, out)
        except BaseException as exc:
            result["error"] = exc
        finally:
            listening.set()

    thread = threading.Thread(target=run)
    thread.start()
    assert listening.wait(60)
    return thread, result


@pytest.fixture(scope="module")
def plan() -> Plan:
    return load_plan(
        "paper-fig2",
        [
            "duration_s=2.5",
            "setpoint.schedule=[[0.0, 2.0], [1.0, 3.0]]",
            "nozzles.schedule=[[0.0, 127], [1.5, 63]]",
        ],
    )


@pytest.fixture(scope="module")
def recorded(plan: Plan, tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The same plan recorded twice: straight from the simulator, and emulated on a
    virtual bus and recorded from it."""
    d = tmp_path_factory.mktemp("can")
    sim_path, can_path = d / "sim.mcap", d / "can.mcap"
    record(SimSource(plan), sim_path)
    src = rcan.open_source(interface="virtual", channel="", emulate_plan=plan)
    summary = record(src, can_path)
    return {"sim": sim_path, "can": can_path, "source": src, "summary": summary}


def test_emulate_then_record_equals_the_direct_simulator_record(
    plan: Plan, recorded: dict[str, Any]
) -> None:
    sim, bus = load(recorded["sim"]), load(recorded["can"])
    assert recorded["source"].end_reason == "rig sent stop"
    np.testing.assert_array_equal(bus.state["tick"], sim.state["tick"])  # tick for tick
    assert len(bus.state) == plan.ticks
    for name in FIELDS:
        np.testing.assert_allclose(
            bus.state[name], sim.state[name], rtol=0, atol=RES[name] / 2 + 1e-9, err_msg=name
        )
    assert bus.plant is None  # the bus carries no plant truth
    assert bus.quality.gaps == () and bus.quality.backward_times == 0
    assert bus.nozzles is not None and sim.nozzles is not None
    np.testing.assert_array_equal(bus.nozzles["open_mask"], sim.nozzles["open_mask"])
    rig_events = [(e.kind, e.detail) for e in bus.events if e.kind != "bus"]
    assert rig_events == [(e.kind, e.detail) for e in sim.events]
    # rig events carry their tick: stamped exactly like that tick's state row
    for ev_bus, ev_sim in zip([e for e in bus.events if e.kind != "bus"], sim.events, strict=True):
        k = int(np.searchsorted(sim.state.time_ns, ev_sim.time_ns))
        assert ev_bus.time_ns == int(bus.state.time_ns[k])
    # stamps are the rig's sample instants: one period apart, whatever the bus jitter
    steps = np.diff(bus.state.time_ns.astype(np.int64))
    assert steps.min() >= 500_000 and np.median(steps) == 1_000_000
    for key in ("controller", "E", "a", "h_hat_s", "u_d_deg_s", "sample_rate_hz", "plan"):
        want = sim.metadata[key]
        got = bus.metadata[key]
        if key in ("controller", "plan"):
            assert got == want
        else:
            assert float(got) == pytest.approx(float(want), rel=1e-6)
    assert bus.metadata["source"] == "can"
    summary = [e.detail for e in bus.events if e.kind == "bus" and "summary" in e.detail]
    assert len(summary) == 1 and "lost_ticks=0" in summary[0] and "malformed_frames=0" in summary[0]
    frames = load_topic(recorded["can"], "/can/frames")
    assert len(frames) == recorded["source"].counters["frames"] > 2 * plan.ticks


def test_replay_of_a_recording_records_the_same_frames_with_their_timing(
    recorded: dict[str, Any], tmp_path: Path
) -> None:
    original = list(frames_from_series(load_topic(recorded["can"], "/can/frames")))
    channel = _channel()
    result: dict[str, Any] = {}

    def play() -> None:
        result["summary"] = rcan.replay_frames(original, interface="virtual", channel=channel)

    player = threading.Thread(target=play)
    src = rcan.open_source(
        interface="virtual", channel=channel, announce_timeout_s=0.01, on_listening=player.start
    )
    record(src, tmp_path / "again.mcap")
    player.join()
    assert src.end_reason == "rig sent stop"
    again = list(frames_from_series(load_topic(tmp_path / "again.mcap", "/can/frames")))
    assert result["summary"].frames_sent == len(original) == len(again)

    def key(f: Any) -> tuple[Any, ...]:
        return (f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.dlc, f.data)

    assert [key(f) for f in again] == [key(f) for f in original]  # same frames, same order
    # How close to their recorded times they went out is bench/bench_can.py's to measure
    # (bench/README.md); a test on a shared machine asserts what arrived, not when.
    assert (
        load(tmp_path / "again.mcap").state["tick"].tolist()
        == load(recorded["can"]).state["tick"].tolist()
    )


def _junk() -> list[can.Message]:
    out = []
    for i in range(5):
        out += [
            can.Message(arbitration_id=0x555 + i, data=b"\x01\x02", is_extended_id=False),
            # state A with 3 bytes
            can.Message(arbitration_id=0x100, data=b"\x01\x02\x03", is_extended_id=False),
            can.Message(arbitration_id=0x101, is_remote_frame=True, dlc=8, is_extended_id=False),
            can.Message(
                arbitration_id=0x04, is_error_frame=True, dlc=8, data=bytes(8), is_extended_id=False
            ),
        ]
    return out


def test_unknown_malformed_remote_and_error_frames_are_counted_not_fatal(
    plan: Plan, tmp_path: Path
) -> None:
    channel = _channel()
    short = load_plan("paper-fig2", ["duration_s=1.2"])
    # the junk goes out once the recorder listens, before the emulated rig starts
    src = rcan.open_source(
        interface="virtual",
        channel=channel,
        emulate_plan=short,
        on_listening=_sender(channel, _junk()),
    )
    record(src, tmp_path / "junk.mcap")
    c = src.counters
    assert (c["unknown_frames"], c["unknown_ids"]) == (5, 5)
    assert (c["malformed_frames"], c["remote_frames"], c["error_frames"]) == (5, 5, 5)
    assert c["lost_ticks"] == 0 and c["ticks"] == short.ticks
    log = load(tmp_path / "junk.mcap")
    assert len(log.state) == short.ticks
    bus_notes = [e.detail for e in log.events if e.kind == "bus"]
    assert any(n.startswith("malformed frame: ControllerStateA with 3 bytes") for n in bus_notes)
    assert any("unknown_id_list=0x555,0x556,0x557,0x558,0x559" in n for n in bus_notes)


def test_silence_after_a_frame_ends_the_recording_with_a_finished_log_and_the_reason(
    tmp_path: Path,
) -> None:
    channel = _channel()
    src = rcan.open_source(
        interface="virtual", channel=channel, idle_timeout_s=0.4, announce_timeout_s=0.01,
        on_listening=_sender(channel),
    )  # fmt: skip
    with pytest.raises(rcan.BusFault, match="no traffic on the bus"):
        record(src, tmp_path / "idle.mcap")
    faults = [e for e in load_topic(tmp_path / "idle.mcap", "/sprayer/events").columns["kind"]]
    assert "fault" in faults and "bus" in faults


def test_bus_off_ends_the_recording(tmp_path: Path) -> None:
    channel = _channel()
    short = load_plan("paper-fig2", ["duration_s=5.0"])
    src = rcan.open_source(interface="virtual", channel=channel, emulate_plan=short)
    watch = can.Bus(interface="virtual", channel=channel)

    def bus_off() -> None:
        seen = 0
        while seen < 400:  # 200 ticks of the rig went out
            seen += watch.recv(10) is not None
        with can.Bus(interface="virtual", channel=channel) as bus:
            bus.send(
                can.Message(
                    arbitration_id=0x40,
                    is_error_frame=True,
                    dlc=8,
                    data=bytes(8),
                    is_extended_id=False,
                )
            )

    th = threading.Thread(target=bus_off)
    th.start()
    try:
        with pytest.raises(rcan.BusFault, match="bus-off"):
            record(src, tmp_path / "off.mcap")
    finally:
        th.join()
        watch.shutdown()
    log = load(tmp_path / "off.mcap")
    assert log.quality.finished
    assert 150 < len(log.state) < short.ticks
    assert any(e.kind == "fault" and "bus-off" in e.detail for e in log.events)


def test_cli_record_emulate_and_bad_input(tmp_path: Path) -> None:
    runner = CliRunner()
    out = tmp_path / "cli.mcap"
    res = runner.invoke(app, emulated_can_recording("0.5", out))
    assert res.exit_code == 0, res.output
    assert len(load(out).state) == 500
    res = runner.invoke(app, ["emulate", "--interface", "nonsense", "--channel", "x"])
    assert res.exit_code == 2 and "unknown CAN interface 'nonsense'" in res.output
    res = runner.invoke(
        app, ["emulate", "--interface", "virtual", "--channel", "x", "--plan", "no-such-plan"]
    )
    assert res.exit_code == 2 and "unknown plan" in res.output
    res = runner.invoke(
        app,
        [
            "emulate",
            "--interface",
            "virtual",
            "--channel",
            "x",
            "--dbc",
            str(tmp_path / "none.dbc"),
        ],
    )
    assert res.exit_code == 2 and "no such DBC" in res.output
    for line in res.output.splitlines():
        assert "Traceback" not in line


def test_cli_emulate_is_recorded_from_the_bus(tmp_path: Path) -> None:
    channel = _channel()
    th, result = _recording(channel, tmp_path / "emu.mcap", announce_timeout_s=0.01)
    res = CliRunner().invoke(
        app,
        [
            "emulate",
            "--interface",
            "virtual",
            "--channel",
            channel,
            "--duration",
            "0.6",
            "--speed",
            "2",
        ],
    )
    th.join(timeout=60)
    assert res.exit_code == 0, res.output
    assert "summary" in result, result
    assert "sent" in res.output and "600 ticks" in res.output
    log = load(tmp_path / "emu.mcap")
    assert log.state["tick"].tolist() == list(range(600))
    assert log.metadata["controller"] == "smc"  # announced after open returned: trial_update
    # at --speed 2 the 600 ticks came in 0.3 s; the log keeps the rig's time, and says so
    assert np.diff(log.state.time_ns.astype(np.int64)).tolist() == [1_000_000] * 599
    # (how much faster they came is the scheduler's: the emulator sends late frames at once)
    notes = [e.detail for e in log.events if e.detail.startswith("time base: the ticks arrive ")]
    assert len(notes) == 1 and "as fast as the rig's declared 1000 Hz" in notes[0], notes
    assert float(result["source"].summary_metadata()["can_arrival_speed"]) > 1.1


@pytest.mark.slow
def test_ctrl_c_leaves_a_finished_log_with_the_bus_summary(tmp_path: Path) -> None:
    out = tmp_path / "sigint.mcap"
    env = {**os.environ, "PYTHONUNBUFFERED": "1"}
    proc = subprocess.Popen(
        trial_argv(*emulated_can_recording("60", out)),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        wait_for_ticks(out, 600)
        proc.send_signal(signal.SIGINT)
        _, stderr = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert proc.returncode == 0, stderr
    log = load(out)
    assert log.quality.finished
    assert 500 < len(log.state) < 60_000
    assert log.quality.gaps == ()
    summary = [e.detail for e in log.events if e.kind == "bus" and "summary" in e.detail]
    assert len(summary) == 1 and "end='interrupted'" in summary[0]


def test_cli_replay_to_can_puts_the_frames_back_on_the_bus(
    recorded: dict[str, Any], tmp_path: Path
) -> None:
    channel = _channel()
    th, result = _recording(channel, tmp_path / "r.mcap", announce_timeout_s=0.01)
    res = CliRunner().invoke(
        app,
        [
            "replay",
            str(recorded["can"]),
            "--to",
            "can",
            "--interface",
            "virtual",
            "--channel",
            channel,
            # Far faster than the rig: a replayer starved of CPU on a loaded machine still
            # sends its first 500 ticks well off the rig's pace, so the clock keeps the
            # rig's time from the first row (at x4 a starved start looked like x1, and
            # rows before the switch had 0.5 ms steps, the half-period floor).
            "--speed",
            "50",
        ],
    )
    th.join(timeout=60)
    assert res.exit_code == 0, res.output
    assert "summary" in result, result
    n = len(load_topic(recorded["can"], "/can/frames"))
    assert f"replayed {n} frames" in res.output
    again, original = load(tmp_path / "r.mcap"), load(recorded["can"])
    assert again.state["tick"].tolist() == original.state["tick"].tolist()
    # replayed at ×50, recorded in the rig's time: the same 1 ms steps, and a note why
    assert np.diff(again.state.time_ns.astype(np.int64)).tolist() == [1_000_000] * (
        len(again.state) - 1
    )
    assert any(e.detail.startswith("time base: the ticks arrive ") for e in again.events)
    assert not any(e.detail.startswith("time base: ") for e in original.events)
    # the analysis sees the rig's rate and times
    assert again.quality.observed_rate_hz == pytest.approx(1000.0, rel=1e-6)
    res = CliRunner().invoke(
        app,
        ["replay", str(recorded["sim"]), "--to", "can", "--interface", "virtual", "--channel", "x"],
    )
    assert res.exit_code == 2 and "no topic /can/frames" in res.output


def test_a_rig_started_after_the_recorder_still_fills_the_metadata(
    plan: Plan, tmp_path: Path
) -> None:
    """Another node's frame starts the recording; the recorder gives up waiting for the
    announcement; the rig starts only then; its parameters still reach the log (a
    ``trial_update`` record), and the design check can run on it."""
    channel = _channel()
    src = rcan.open_source(
        interface="virtual", channel=channel, announce_timeout_s=0.05, on_listening=_sender(channel)
    )
    assert src.metadata["controller"] == "unknown" and src.metadata["E"] == "nan"
    done: dict[str, Any] = {}

    def rig() -> None:  # started once the recorder's wait is over
        done["summary"] = rcan.emulate(plan, interface="virtual", channel=channel)

    thread = threading.Thread(target=rig)
    thread.start()
    out = tmp_path / "late.mcap"
    record(src, out)
    thread.join()
    log = load(out)
    assert log.metadata["controller"] == plan.controller_kind
    assert float(log.metadata["E"]) == pytest.approx(float(plan.controller["E"]), rel=1e-6)
    assert log.metadata["source"] == "can" and log.metadata["can_dbc_version"] == "1"
    assert len(log.state) == plan.ticks
    from mcap.reader import make_reader

    with out.open("rb") as f:
        names = [m.name for m in make_reader(f).iter_metadata()]
    assert names == ["trial", "trial_update", "trial_end"]


def test_late_announcements_fill_only_unknown_keys_once(plan: Plan) -> None:
    from recorder.can.codec import RigEncoder

    channel = _channel()
    src = rcan.open_source(
        interface="virtual", channel=channel, announce_timeout_s=0.01, on_listening=_sender(channel)
    )
    try:
        assert src.metadata_update() is None  # nothing announced yet
        meta = {"controller": "smc", **{k: str(v) for k, v in plan.controller.items()}}
        frames = RigEncoder(src.codec, metadata=meta, sample_rate_hz=500.0)._periodic(0, 0)
        status, configs = frames[0], frames[1:]
        src.decoder.feed(status)  # the heartbeat only, no parameters yet
        src._next_look = 0.0
        first = src.metadata_update()
        assert first == {"controller": "smc", "sample_rate_hz": "500", "can_dbc_version": "1"}
        for f in configs:
            src.decoder.feed(f)
        assert src.metadata_update() is None  # looked less than 0.5 s ago
        src._next_look = 0.0
        second = src.metadata_update() or {}
        assert float(second["E"]) == pytest.approx(float(plan.controller["E"]), rel=1e-6)
        assert "controller" not in second and src.metadata["E"] == second["E"]
        src.decoder.params["E"] = 99.0  # a later, different value replaces nothing
        src._next_look = 0.0
        assert src.metadata_update() is None and src.metadata["E"] == second["E"]
    finally:
        src._stop_reader()


def test_a_stopped_emulation_counts_only_the_ticks_it_sent(tmp_path: Path) -> None:
    """Stopped mid-block, the summary's ticks are the ticks whose frames went out, the
    emulator stops between ticks (never between a part A and its part B) and its stop
    event carries the next tick."""
    channel = _channel()
    codec = rcan.RigCodec()
    plan = load_plan("paper-fig2", ["duration_s=5.0"])
    stop, done = threading.Event(), threading.Event()
    got: list[can.Message] = []
    with (
        can.Bus(interface="virtual", channel=channel) as listener,
        can.Bus(interface="virtual", channel=channel) as bus,
    ):

        def watch() -> None:  # asks for the stop once 200-odd ticks went out
            while (msg := listener.recv(0.05)) is not None or not done.is_set():
                if msg is not None:
                    got.append(msg)
                    if len(got) == 400:
                        stop.set()

        watcher = threading.Thread(target=watch)
        watcher.start()
        try:
            summary = run_emulation(SimSource(plan), bus, codec=codec, stop=stop)
        finally:
            done.set()
            watcher.join()
    assert summary.stopped_early and summary.stopped_by is None
    assert 150 < summary.ticks < plan.ticks  # 400 frames: 11 periodic, the rest ticks
    assert summary.frames_sent == len(got)
    ids = [m.arbitration_id for m in got]
    assert ids.count(0x100) == ids.count(0x101) == summary.ticks
    dec = RigDecoder(codec)
    for msg in got:
        dec.feed(frame_from_message(msg, channel))
    block = dec.take_block(time.time_ns(), final=True, cut=False)
    assert block.state["tick"].tolist() == list(range(summary.ticks))
    assert dec.counters.partial_ticks == 0
    assert [(e.kind, e.detail) for e in block.events if e.kind == "stop"] == [
        ("stop", "emulation interrupted")
    ]


def test_a_fault_after_a_part_a_still_logs_the_partial_tick(tmp_path: Path) -> None:
    """Only an end by choice leaves a half tick out: when the bus goes silent after a
    part A (a fault), the missing part B is the bus's loss and is counted."""
    from recorder.can.codec import RigEncoder

    channel = _channel()
    plan = load_plan("paper-fig2", ["duration_s=0.005"])
    sim = SimSource(plan)
    frames = [
        f
        for block in sim.blocks()
        for f in RigEncoder(rcan.RigCodec(), metadata=sim.metadata, sample_rate_hz=1000.0).frames(
            block
        )
        if f.arbitration_id != 0x120 and f.arbitration_id != 0x121  # no stop event
    ]
    frames = frames[:-1]  # the last tick's part B never comes
    src = rcan.open_source(
        interface="virtual", channel=channel, announce_timeout_s=0.01, idle_timeout_s=0.3,
        on_listening=_sender(channel, frames),
    )  # fmt: skip
    with pytest.raises(rcan.BusFault, match="no traffic"):
        record(src, tmp_path / "half.mcap")
    log = load(tmp_path / "half.mcap")
    assert log.state["tick"].tolist() == [0, 1, 2, 3, 4]
    assert np.isnan(log.state["angle_meas_deg"][-1])
    summary = next(e.detail for e in log.events if e.detail.startswith("summary:"))
    assert "partial_ticks=1" in summary


def test_a_bus_log_carries_the_dbc_it_was_decoded_with(recorded: dict[str, Any]) -> None:
    from mcap.reader import make_reader

    from recorder.can.codec import default_dbc_path

    with Path(recorded["can"]).open("rb") as f:
        attached = {a.name: (a.media_type, a.data) for a in make_reader(f).iter_attachments()}
    dbc = default_dbc_path()
    assert attached[dbc.name] == ("text/x-dbc", dbc.read_bytes())


def test_the_recorder_waits_for_a_rig_started_long_after_it(tmp_path: Path) -> None:
    """The idle timeout counts from the first frame: a recorder started well before the
    rig (three idle timeouts here) records the whole trial once the rig starts."""
    channel, out = _channel(), tmp_path / "late-rig.mcap"
    listening_at = time.monotonic()
    th, result = _recording(channel, out, announce_timeout_s=0.01, idle_timeout_s=0.3)
    while time.monotonic() - listening_at < 1.0:  # not a race: longer only makes it harder
        assert "error" not in result, result["error"]
        time.sleep(0.05)
    plan = load_plan("paper-fig2", ["duration_s=0.3"])
    rcan.emulate(plan, interface="virtual", channel=channel)
    th.join(60)
    assert "summary" in result, result
    assert result["source"].end_reason == "rig sent stop"
    assert load(out).state["tick"].tolist() == list(range(300))


def test_no_frame_within_wait_is_exit_3_and_leaves_no_log(tmp_path: Path) -> None:
    out = tmp_path / "nothing.mcap"
    args = ["record", "--source", "can", "--interface", "virtual", "--channel", _channel()]
    res = CliRunner().invoke(app, [*args, "--wait", "0.3", "-o", str(out)])
    assert res.exit_code == 3, res.output
    errors = [line for line in res.output.splitlines() if line.startswith("error")]
    assert errors == ["error: no frame came on the bus within 0.3 s: nothing was recorded"]
    assert not out.exists()
    res = CliRunner().invoke(app, [*args, "--wait", "0", "-o", str(out)])
    assert res.exit_code == 2 and "--wait: must be > 0 s" in res.output, res.output
    res = CliRunner().invoke(app, ["record", "--plan", "paper-fig2", "--wait", "1", "-o", str(out)])
    assert res.exit_code == 2 and "--source can" in res.output, res.output
    assert not out.exists()
