"""The rig DBC and its codec, offline: encoder → decoder without a bus."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from recorder.can.codec import (
    DbcError,
    RigCodec,
    RigEncoder,
    frame_bits,
    rig_bus_load,
)
from recorder.can.decoder import RigDecoder
from recorder.sim import SimSource
from trials.contract import STATE_DTYPE, STATE_FIELDS
from trials.plans import load_plan
from trials.source import Block, CanFrame, TrialEvent

FIELDS = STATE_FIELDS[1:]
T0 = 1_700_000_000_000_000_000


@pytest.fixture(scope="module")
def codec() -> RigCodec:
    return RigCodec()


@pytest.fixture(scope="module")
def sim_blocks() -> tuple[dict[str, str], list[Block]]:
    plan = load_plan(
        "site-specific",
        [
            "duration_s=3.0",
            "nozzles.schedule=[[0.0, 127], [0.5, 63], [1.0, 31], [1.7, 127]]",
            "setpoint.schedule=[[0.0, 2.0], [1.5, 3.0]]",
        ],
    )
    src = SimSource(plan)
    return dict(src.metadata), list(src.blocks())


def _stamp(frames: list[CanFrame], offset_ns: int = T0) -> list[CanFrame]:
    return [f._replace(time_ns=f.time_ns + offset_ns) for f in frames]


def _decode(codec: RigCodec, frames: list[CanFrame], **kw: float) -> tuple[Block, RigDecoder]:
    dec = RigDecoder(codec, **kw)
    for f in frames:
        dec.feed(f)
    last = frames[-1].time_ns if frames else T0
    out = dec.take_block(last, final=True)
    return out, dec


def _state_block(ticks: np.ndarray, *, rate_hz: float = 1000.0) -> Block:
    state = np.zeros(len(ticks), dtype=STATE_DTYPE)
    state["tick"] = ticks.astype(np.uint64)
    state["time_ns"] = (ticks * round(1e9 / rate_hz)).astype(np.int64)
    rng = np.random.default_rng(3)
    state["pressure_bar"] = rng.uniform(0, 7, len(ticks))
    state["setpoint_bar"] = 2.0
    state["voltage_v"] = rng.uniform(-14, 14, len(ticks))
    state["angle_est_deg"] = rng.uniform(0, 90, len(ticks))
    state["angle_meas_deg"] = rng.uniform(0, 90, len(ticks))
    state["sliding_deg"] = rng.uniform(-5, 5, len(ticks))
    return Block(state=state)


def test_frame_bits_match_the_textbook_counts() -> None:
    # 8 data bytes, 11-bit id: 111 bits nominal, 135 worst case (Tindell & Burns)
    assert frame_bits(8, worst_case=False) == 111
    assert frame_bits(8) == 135
    assert frame_bits(8, extended=True) == 160
    assert frame_bits(0) == 55
    with pytest.raises(ValueError):
        frame_bits(9)


def test_the_rig_stream_fits_500_kbit_with_margin(codec: RigCodec) -> None:
    load = rig_bus_load(codec, bitrate=500_000)
    assert load.frames_per_s == pytest.approx(2011.0)
    assert load.worst < 0.6  # even fully stuffed, 40 % of the bus stays free
    assert load.nominal == pytest.approx(223_197 / 500_000)


def test_dbc_layout_is_what_the_docs_say(codec: RigCodec) -> None:
    assert codec.ids["ControllerStateA"] == 0x100 and codec.ids["ControllerStateB"] == 0x101
    assert all(codec.length(n) == 8 for n in ("ControllerStateA", "ControllerStateB"))
    res = {f: s.resolution for f, s in codec.state.items()}
    assert res == {
        "pressure_bar": 0.0005,
        "setpoint_bar": 0.0002,
        "voltage_v": 0.001,
        "angle_est_deg": 0.0005,
        "angle_meas_deg": 0.0005,
        "sliding_deg": 0.001,
    }


def test_quantisation_nan_and_clamping(codec: RigCodec) -> None:
    sig = codec.state["pressure_bar"]
    x = np.array([0.0, 1.23456, -3.3333, np.nan, 100.0, -100.0, np.inf])
    raw = sig.to_raw(x)
    back = np.array([sig.to_physical(int(r)) for r in raw])
    assert np.all(np.abs(back[:3] - x[:3]) <= sig.resolution / 2 + 1e-12)
    assert np.isnan(back[3])
    assert back[4] == pytest.approx(sig.raw_max * sig.scale)
    assert back[5] == pytest.approx(sig.raw_min * sig.scale)
    assert back[6] == pytest.approx(sig.raw_max * sig.scale)


def test_simulator_blocks_survive_encode_decode(
    codec: RigCodec, sim_blocks: tuple[dict[str, str], list[Block]]
) -> None:
    metadata, blocks = sim_blocks
    enc = RigEncoder(codec, metadata=metadata, sample_rate_hz=1000.0)
    frames = _stamp([f for b in blocks for f in enc.frames(b)])
    out, dec = _decode(codec, frames)
    want = np.concatenate([b.state for b in blocks])
    np.testing.assert_array_equal(out.state["tick"], want["tick"])
    for name in FIELDS:
        res = codec.state[name].resolution
        np.testing.assert_allclose(
            out.state[name], want[name], rtol=0, atol=res / 2 + 1e-9, err_msg=name
        )
    # time of a tick = arrival of its part A (here: the source's time + offset)
    np.testing.assert_array_equal(out.state["time_ns"], want["time_ns"] + T0)
    want_events = [(e.kind, e.detail) for b in blocks for e in b.events]
    assert [(e.kind, e.detail) for e in out.events if e.kind != "bus"] == want_events
    want_nz = np.concatenate([b.nozzles for b in blocks])
    assert len(want_nz) > 2  # the plan switches sections
    np.testing.assert_array_equal(out.nozzles["open_mask"], want_nz["open_mask"])
    np.testing.assert_array_equal(out.nozzles["time_ns"], want_nz["time_ns"] + T0)
    assert dec.controller == metadata["controller"]
    assert dec.params["E"] == pytest.approx(float(metadata["E"]), rel=1e-6)
    assert dec.counters.lost_ticks == 0 and dec.counters.malformed_frames == 0
    assert dec.rig_stopped


def test_lost_partial_and_duplicate_frames_are_counted(codec: RigCodec) -> None:
    enc = RigEncoder(codec, metadata={}, sample_rate_hz=1000.0)
    frames = _stamp(enc.frames(_state_block(np.arange(0, 400))))
    a, b = codec.ids["ControllerStateA"], codec.ids["ControllerStateB"]

    def tick_of(f: CanFrame) -> int:
        return (f.time_ns - T0) // 1_000_000

    kept = [f for f in frames if not 100 <= tick_of(f) < 150]  # 50 ticks lost
    kept = [f for f in kept if not (f.arbitration_id == b and tick_of(f) == 200)]  # B lost
    kept = [f for f in kept if not (f.arbitration_id == a and tick_of(f) == 300)]  # A lost
    dup = next(f for f in kept if f.arbitration_id == a and tick_of(f) == 250)
    i = kept.index(dup)
    kept.insert(i + 2, dup)  # part A of tick 250 again, after its part B
    out, dec = _decode(codec, kept)
    c = dec.counters
    assert c.lost_ticks == 50
    assert c.partial_ticks == 2
    assert c.duplicate_ticks == 1
    assert len(out.state) == 350
    row200 = out.state[out.state["tick"] == 200][0]
    assert np.isfinite(row200["pressure_bar"]) and np.isnan(row200["angle_est_deg"])
    row300 = out.state[out.state["tick"] == 300][0]
    assert np.isnan(row300["pressure_bar"]) and np.isfinite(row300["angle_est_deg"])
    details = [e.detail for e in out.events if e.kind == "bus"]
    assert any(d.startswith("lost ticks: 50 after tick 99") for d in details)


def test_unknown_malformed_remote_and_error_frames_are_counted_not_fatal(
    codec: RigCodec,
) -> None:
    enc = RigEncoder(codec, metadata={}, sample_rate_hz=1000.0)
    frames = _stamp(enc.frames(_state_block(np.arange(0, 50))))
    t = frames[10].time_ns

    def frame(arb: int, data: bytes, **kw: bool) -> CanFrame:
        return CanFrame(
            t,
            arb,
            kw.get("ext", False),
            kw.get("err", False),
            kw.get("rtr", False),
            len(data),
            data,
            "x",
        )

    junk = [
        frame(0x555, b"\x01\x02"),  # unknown id
        frame(0x556, b""),  # another unknown id
        frame(0x100, b"\x01\x02\x03"),  # ControllerStateA with 3 bytes: malformed
        frame(0x100, b"\0" * 8, ext=True),  # the A id as an extended id: unknown
        frame(0x101, b"", rtr=True),  # remote request on a rig id
        frame(0x04, b"\0" * 8, err=True),  # controller error (not bus-off)
        frame(0x121, b"\x09\x00abcdef"),  # event text with no header
    ]
    out, dec = _decode(codec, frames[:20] + junk + frames[20:])
    c = dec.counters
    assert (c.unknown_frames, c.unknown_ids, c.malformed_frames) == (3, 3, 2)
    assert (c.remote_frames, c.error_frames) == (1, 1)
    assert not dec.bus_off
    assert len(out.state) == 50 and c.lost_ticks == 0
    assert len(out.frames) == len(frames) + len(junk)  # every raw frame kept
    kinds = {e.detail.split(":")[0] for e in out.events if e.kind == "bus"}
    assert {"unknown id", "malformed frame", "remote frame", "error frame"} <= kinds
    _, dec2 = _decode(codec, [*frames[:5], frame(0x40, b"\0" * 8, err=True)])
    assert dec2.bus_off


def test_ticks_past_16_bits_are_anchored_on_the_heartbeat(codec: RigCodec) -> None:
    """A recorder joining a running rig at tick 200,000 logs the rig's own tick numbers,
    also for the rows that arrived before the first heartbeat."""
    enc = RigEncoder(codec, metadata={}, sample_rate_hz=1000.0)
    frames = _stamp(enc.frames(_state_block(np.arange(199_000, 202_500))))
    joined = [f for f in frames if f.time_ns - T0 >= 199_500 * 1_000_000]
    out, dec = _decode(codec, joined)
    assert out.state["tick"][0] == 199_500 and out.state["tick"][-1] == 202_499
    assert dec.counters.lost_ticks == 0
    # a silence of 200 s (three wraps of the 16-bit counter) is counted as lost ticks,
    # exactly: the arrival times say how many wraps passed
    before = [f for f in frames if (f.time_ns - T0) // 1_000_000 < 199_100]
    far = _stamp(enc.frames(_state_block(np.arange(400_000, 400_010))))
    out2, dec2 = _decode(codec, [*before, *far])
    assert int(out2.state["tick"][-1]) == 400_009
    assert dec2.counters.lost_ticks == 400_000 - 199_099 - 1
    assert dec2.counters.tick_jumps == 0
    # without the heartbeat of the far block, the times alone unwrap it the same way
    far_a_b = [f for f in far if f.arbitration_id in (0x100, 0x101)]
    out3, _ = _decode(codec, [*before, *far_a_b])
    assert int(out3.state["tick"][-1]) == 400_009
    # a rig restart (tick back to 0) is a jump, and logged as one
    restart = _stamp(enc.frames(_state_block(np.arange(0, 10))), T0 + 199_200 * 1_000_000)
    out4, dec4 = _decode(codec, [*before, *restart])
    assert dec4.counters.tick_jumps == 1
    assert list(out4.state["tick"][-10:]) == list(range(10))


def test_event_text_round_trips_unicode_and_long_details(codec: RigCodec) -> None:
    enc = RigEncoder(codec, metadata={}, sample_rate_hz=1000.0)
    block = _state_block(np.arange(0, 10))
    long = "x" * 500 + " ± 0.1 bar, Δp"
    block.events = [TrialEvent(3_000_000, "annotation", long), TrialEvent(5_000_000, "fault", "")]
    out, _ = _decode(codec, _stamp(enc.frames(block)))
    got = [(e.kind, e.detail) for e in out.events if e.kind != "bus"]
    assert got == [("annotation", long), ("fault", "")]


def test_bad_dbc_files_give_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="no such DBC"):
        RigCodec(tmp_path / "missing.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text("this is not a dbc {{{")
    with pytest.raises(DbcError, match=r"bad\.dbc"):
        RigCodec(bad)
    partial = tmp_path / "partial.dbc"
    text = Path(RigCodec().path).read_text()
    partial.write_text(text.replace("ControllerStateB", "SomethingElse"))
    with pytest.raises(DbcError, match="no message ControllerStateB"):
        RigCodec(partial)


def test_another_layout_in_a_user_dbc_works(tmp_path: Path) -> None:
    """The codec reads ids and scaling from the DBC, not from code."""
    text = Path(RigCodec().path).read_text()
    moved = tmp_path / "moved.dbc"
    moved.write_text(
        text.replace("BO_ 256 ", "BO_ 96 ")
        .replace("SG_ 256 ", "SG_ 96 ")
        .replace("BO_ 256\n", "BO_ 96\n")
        .replace("(0.0005,0) [-16.3835|16.3835]", "(0.001,0) [-32.767|32.767]")
        .replace("(0.1,0) [0|6553.5]", "(0.5,0) [0|32767.5]")  # RigStatus.SampleRate
    )
    codec = RigCodec(moved)
    assert codec.ids["ControllerStateA"] == 96
    assert codec.state["pressure_bar"].resolution == 0.001
    enc = RigEncoder(codec, metadata={}, sample_rate_hz=500.0)
    block = _state_block(np.arange(0, 20), rate_hz=500.0)
    frames = _stamp(enc.frames(block))
    out, dec = _decode(codec, frames, default_rate_hz=1000.0)
    assert dec.rate_hz == 500.0
    # on the wire as the DBC scales it, as any other DBC tool (or the rig) reads it
    status = [f for f in frames if f.arbitration_id == codec.ids["RigStatus"]]
    assert status
    physical = codec.db.decode_message(status[0].arbitration_id, status[0].data)
    assert physical["SampleRate"] == 500.0
    np.testing.assert_allclose(
        out.state["pressure_bar"], block.state["pressure_bar"], atol=0.0005 + 1e-9
    )


def test_sample_clock_removes_transport_jitter_and_follows_drift() -> None:
    """Arrivals = the rig's sample instant (its clock 80 ppm slow) + 0.2 ms of latency +
    jitter up to 3 ms, with bursts: stamps step by exactly one period almost everywhere,
    never come after the arrival, and stay within 0.25 ms of instant + least latency (the
    drift is caught up once a second: at most twice 80 µs behind)."""
    from recorder.can._timebase import SampleClock

    rng = np.random.default_rng(11)
    n, period = 20_000, 1_000_000
    ticks = np.arange(n)
    true_ns = T0 + np.round(ticks * period * (1 + 80e-6)).astype(np.int64)
    jitter = rng.exponential(300_000, n).astype(np.int64)
    jitter[rng.random(n) < 0.02] += 3_000_000  # late bursts
    arrivals = true_ns + 200_000 + jitter
    clock = SampleClock()
    stamps = []
    for k in range(0, n, 100):  # in blocks, as the decoder calls it
        stamps += clock.stamp(ticks[k : k + 100].tolist(), arrivals[k : k + 100].tolist(), period)
    stamps_a = np.array(stamps)
    steps = np.diff(stamps_a)
    assert np.mean(steps == period) > 0.95
    assert steps.min() >= period // 2
    assert np.all(stamps_a <= arrivals)
    err = stamps_a - (true_ns + 200_000)
    assert np.abs(err[1000:]).max() < 250_000, np.abs(err[1000:]).max()


def _paced(duration_s: float, arrival_ns: Callable[[np.ndarray], np.ndarray]) -> list[CanFrame]:
    """The rig's frames of paper-fig2 (a nozzle change at 0.6 s) arriving at
    ``arrival_ns(rig time)`` plus exponential jitter, in arrival order."""
    plan = load_plan(
        "paper-fig2", [f"duration_s={duration_s}", "nozzles.schedule=[[0.0, 127], [0.6, 63]]"]
    )
    src = SimSource(plan)
    enc = RigEncoder(RigCodec(), metadata=src.metadata, sample_rate_hz=1000.0)
    frames = [f for block in src.blocks() for f in enc.frames(block)]
    rng = np.random.default_rng(5)
    jitter = rng.exponential(200_000, len(frames)).astype(np.int64)
    rig_ns = np.array([f.time_ns for f in frames], dtype=np.int64)
    arrivals = np.maximum.accumulate(T0 + arrival_ns(rig_ns) + jitter)
    return [f._replace(time_ns=int(t)) for f, t in zip(frames, arrivals, strict=True)]


def _decode_in_blocks(frames: list[CanFrame]) -> tuple[RigDecoder, list[Block]]:
    dec = RigDecoder(RigCodec())
    blocks = []
    for k in range(0, len(frames), 40):  # a block every 40 frames, as the source takes them
        for f in frames[k : k + 40]:
            dec.feed(f)
        blocks.append(dec.take_block(frames[min(k + 39, len(frames) - 1)].time_ns))
    blocks.append(dec.take_block(frames[-1].time_ns, final=True))
    return dec, blocks


def test_a_stream_that_speeds_up_later_is_kept_in_the_rigs_time_from_there() -> None:
    """At the rig's pace for 1 s (a replayer starved at its start), then 3× as fast:
    found off in a later window, the rest is stamped one period a tick, with one note."""
    frames = _paced(5.0, lambda t: np.where(t < 1e9, t, 1e9 + (t - 1e9) / 3).astype(np.int64))
    dec, blocks = _decode_in_blocks(frames)
    time_ns = np.concatenate([b.state["time_ns"] for b in blocks]).astype(np.int64)
    assert len(time_ns) == 5000
    notes = [e for b in blocks for e in b.events if e.detail.startswith("time base: ")]
    assert len(notes) == 1, notes  # (its pace: that of the window it was found in)
    assert np.all(np.diff(time_ns) > 0)
    at = int(np.flatnonzero(time_ns == notes[0].time_ns)[0])  # the note sits on a state row
    assert at <= 1000 + 2 * 2000
    assert np.diff(time_ns[at:]).tolist() == [1_000_000] * (len(time_ns) - at - 1)
    assert dec.arrival_speed is not None and 1.1 < dec.arrival_speed <= 3.1


@pytest.mark.parametrize("speed", [0.5, 1.0, 2.0, 3.0])
def test_ticks_at_another_pace_are_stamped_in_the_rigs_time(speed: float) -> None:
    """A rig stream played at another speed (a replay, ``emulate --speed``): the ticks
    arrive ``speed`` times as fast, with jitter. The state is stamped in the rig's time
    (exactly one period a tick), the nozzle change and the events at their ticks' rows,
    and a ``bus`` event says the pace was off; at the rig's own pace nothing changes."""
    frames = _paced(1.2, lambda t: (t / speed).astype(np.int64))
    dec, blocks = _decode_in_blocks(frames)
    time_ns = np.concatenate([b.state["time_ns"] for b in blocks]).astype(np.int64)
    ticks = np.concatenate([b.state["tick"] for b in blocks]).astype(np.int64)
    nozzles = np.concatenate([b.nozzles for b in blocks])
    events = [e for b in blocks for e in b.events]
    assert ticks.tolist() == list(range(1200))
    notes = [e.detail for e in events if e.detail.startswith("time base: ")]
    if speed == 1.0:
        assert notes == [] and dec.arrival_speed == pytest.approx(1.0, rel=0.05)
        return
    assert np.diff(time_ns).tolist() == [1_000_000] * 1199
    assert dec.arrival_speed == pytest.approx(speed, rel=0.05)
    assert len(notes) == 1 and f"arrive {speed:g}× as fast" in notes[0], notes
    assert nozzles["open_mask"].tolist() == [127, 63]
    assert int(nozzles["time_ns"][1]) == int(time_ns[600])  # the change at 0.6 s
    stop = next(e for e in events if e.kind == "stop")
    assert stop.time_ns == int(time_ns[-1])


def test_an_emulated_rig_announces_its_controllers_design_model(codec: RigCodec) -> None:
    """A rig announces what its controller is configured with: of a simulated SMC with a
    design model apart from the plant, the design's u_d, Km, c0, c1, not the plant's."""
    plan = load_plan("paper-fig2", ["duration_s=0.01", "controller.design_Km_deg_per_vs=1.5"])
    sim = SimSource(plan)
    meta = dict(sim.metadata)
    assert meta["Km_deg_per_vs"] != meta["controller_design_Km_deg_per_vs"]
    enc = RigEncoder(codec, metadata=meta, sample_rate_hz=1000.0)
    frames = _stamp([f for b in sim.blocks() for f in enc.frames(b)])
    _out, dec = _decode(codec, frames)
    assert dec.params["Km_deg_per_vs"] == pytest.approx(1.5, rel=1e-6)
    assert dec.params["c0_v"] == pytest.approx(float(meta["controller_design_c0_v"]), rel=1e-6)
