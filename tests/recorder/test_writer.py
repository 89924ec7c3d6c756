"""The MCAP writer, checked only with public readers (mcap, mcap-ros2-support, Rerun)."""

from __future__ import annotations

import io
import tempfile
import time
import zlib
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import NonSeekingReader, make_reader
from mcap.stream_reader import CRCValidationError, StreamReader
from mcap_ros2.decoder import DecoderFactory

from recorder.writer import LogWriter, write_log
from trials.contract import (
    CAN_FRAME_SCHEMA,
    METADATA_KEYS,
    MSGDEF,
    NOZZLE_DTYPE,
    PLANT_DTYPE,
    PLANT_FIELDS,
    SCHEMA_NAME,
    STATE_DTYPE,
    STATE_FIELDS,
    TOPIC_CAN_FRAMES,
    TOPIC_EVENTS,
    TOPIC_NOZZLES,
    TOPIC_PLANT,
    TOPIC_STATE,
)
from trials.errors import OutputExistsError, TrialError
from trials.source import Block, CanFrame, TrialEvent

META = {
    k: f"value-{k}"
    for k in METADATA_KEYS
    if k not in ("schema_version", "software_version", "started_at")
}
MS = 1_000_000


def make_blocks(
    n_blocks: int,
    *,
    ticks: int = 100,
    t0_ns: int = 0,
    plant: bool = True,
    sparse_every: int = 0,
    seed: int = 0,
) -> Iterator[Block]:
    rng = np.random.default_rng(seed)
    for b in range(n_blocks):
        tick = b * ticks + np.arange(ticks)
        t = t0_ns + tick * MS
        state = np.zeros(ticks, STATE_DTYPE)
        state["time_ns"] = t
        state["tick"] = tick
        for name in STATE_FIELDS[1:]:
            state[name] = rng.normal(size=ticks)
        block = Block(state=state)
        if plant:
            block.plant = np.zeros(ticks, PLANT_DTYPE)
            block.plant["time_ns"] = t
            for name in PLANT_FIELDS:
                block.plant[name] = rng.normal(size=ticks)
        if sparse_every and b % sparse_every == 0:
            block.nozzles = np.array([(t[1], b % 128, 7)], dtype=NOZZLE_DTYPE)
            block.events = [
                TrialEvent(int(t[2]), "setpoint", f"{b} bar" * (b % 3)),
                TrialEvent(int(t[2]), "annotation", "é" * (b % 5)),
            ]
            block.frames = [
                CanFrame(
                    int(t[3]),
                    0x18FF0000 + b,
                    True,
                    False,
                    False,
                    b % 9,
                    bytes(range(b % 9)),
                    "can0",
                ),
            ]
        yield block


def read_all(path: Path) -> list[tuple[str, object, object]]:
    with path.open("rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(c.topic, m, d) for _s, c, m, d in reader.iter_decoded_messages()]


@pytest.fixture(scope="module")
def full_log(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, list[Block]]:
    blocks = list(make_blocks(30, sparse_every=4))
    path = tmp_path_factory.mktemp("w") / "full.mcap"
    write_log(path, blocks, metadata=META, plan_text='name = "p"\n')
    return path, blocks


def test_every_field_round_trips_through_public_decoders(
    full_log: tuple[Path, list[Block]],
) -> None:
    path, blocks = full_log
    decoded: dict[str, list[tuple[object, object]]] = {}
    for topic, msg, dec in read_all(path):
        decoded.setdefault(topic, []).append((msg, dec))
    state = np.concatenate([b.state for b in blocks])
    plant = np.concatenate([b.plant for b in blocks])
    nozzles = np.concatenate([b.nozzles for b in blocks])
    events = [e for b in blocks for e in b.events]
    frames = [f for b in blocks for f in b.frames]
    assert len(decoded[TOPIC_STATE]) == len(state)
    for (msg, dec), row in zip(decoded[TOPIC_STATE], state, strict=True):
        assert msg.log_time == msg.publish_time == row["time_ns"]  # type: ignore[attr-defined]
        assert dec.stamp.sec * 10**9 + dec.stamp.nanosec == row["time_ns"]  # type: ignore[attr-defined]
        for name in STATE_FIELDS:
            assert getattr(dec, name) == row[name]
    for (_msg, dec), row in zip(decoded[TOPIC_PLANT], plant, strict=True):
        for name in PLANT_FIELDS:
            assert getattr(dec, name) == row[name]
    got_nozzles = [(d.open_mask, d.sections) for _m, d in decoded[TOPIC_NOZZLES]]  # type: ignore[attr-defined]
    assert got_nozzles == [(int(r["open_mask"]), int(r["sections"])) for r in nozzles]
    got_events = [(m.log_time, d.kind, d.detail) for m, d in decoded[TOPIC_EVENTS]]  # type: ignore[attr-defined]
    assert got_events == [(e.time_ns, e.kind, e.detail) for e in events]
    got_frames = [
        (m.log_time, d.arbitration_id, d.is_extended_id, d.dlc, bytes(d.data), d.channel)  # type: ignore[attr-defined]
        for m, d in decoded[TOPIC_CAN_FRAMES]
    ]
    assert got_frames == [
        (f.time_ns, f.arbitration_id, f.is_extended_id, f.dlc, f.data, f.channel) for f in frames
    ]
    # Sequence numbers count the messages of each channel.
    assert [m.sequence for m, _ in decoded[TOPIC_STATE]] == list(range(len(state)))  # type: ignore[attr-defined]


def test_summary_schemas_metadata_and_attachment(full_log: tuple[Path, list[Block]]) -> None:
    path, _ = full_log
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        stats = summary.statistics
        by_topic = {c.topic: c for c in summary.channels.values()}
        assert set(by_topic) == {
            TOPIC_STATE,
            TOPIC_PLANT,
            TOPIC_NOZZLES,
            TOPIC_EVENTS,
            TOPIC_CAN_FRAMES,
        }
        for topic, channel in by_topic.items():
            schema = summary.schemas[channel.schema_id]
            name = CAN_FRAME_SCHEMA if topic == TOPIC_CAN_FRAMES else SCHEMA_NAME[topic]
            assert (schema.name, schema.encoding, channel.message_encoding) == (
                name,
                "ros2msg",
                "cdr",
            )
            assert schema.data.decode() == MSGDEF[name]
        assert stats.channel_message_counts[by_topic[TOPIC_STATE].id] == 3000
        assert stats.message_count == sum(stats.channel_message_counts.values())
        assert stats.message_start_time == 0 and stats.message_end_time == 2999 * MS
        meta = {m.name: m.metadata for m in reader.iter_metadata()}["trial"]
        assert set(METADATA_KEYS) <= set(meta)
        assert meta["plan"] == "value-plan" and meta["schema_version"] == "1"
        assert meta["started_at"].endswith("+00:00")
        (attachment,) = list(reader.iter_attachments())
        assert (attachment.name, attachment.media_type) == ("plan.toml", "application/toml")
        assert attachment.data == b'name = "p"\n'
        assert reader.get_header().profile == "ros2"


def test_reading_in_time_order_forward_backward_and_by_topic(
    full_log: tuple[Path, list[Block]],
) -> None:
    path, _ = full_log
    with path.open("rb") as f:
        reader = make_reader(f)
        forward = [m.log_time for _s, _c, m in reader.iter_messages(log_time_order=True)]
        backward = [m.log_time for _s, _c, m in reader.iter_messages(reverse=True)]
        window = [
            m.log_time
            for _s, _c, m in reader.iter_messages(
                topics=[TOPIC_PLANT], starting_at=1000 * MS, ending_before=1500 * MS
            )
        ]
    assert forward == sorted(forward) and backward == sorted(forward, reverse=True)
    assert window == [t * MS for t in range(1000, 1500)]
    # In file order too, messages come in time order (streaming tools play them so).
    with path.open("rb") as f:
        streamed = [
            m.log_time for _s, _c, m in NonSeekingReader(f).iter_messages(log_time_order=False)
        ]
    assert streamed == forward


def test_crcs_hold_for_chunks_data_section_and_summary(full_log: tuple[Path, list[Block]]) -> None:
    path, _ = full_log
    data = path.read_bytes()
    records = list(StreamReader(io.BytesIO(data), validate_crcs=True).records)  # chunk + data
    assert type(records[-1]).__name__ == "Footer"
    footer = records[-1]
    # The footer's summary CRC covers the summary section and the footer up to the CRC.
    crc_at = len(data) - 8 - 4
    assert footer.summary_crc == zlib.crc32(data[footer.summary_start : crc_at])
    damaged = bytearray(data)
    damaged[len(data) // 3] ^= 0x01
    with pytest.raises(CRCValidationError):
        list(StreamReader(io.BytesIO(bytes(damaged)), validate_crcs=True).records)


def test_chunks_respect_size_and_log_time_limits(tmp_path: Path) -> None:
    path = tmp_path / "c.mcap"
    # One block of 10 s (10 000 ticks, ~2 MB): the writer must split it.
    write_log(path, make_blocks(1, ticks=10_000), metadata=META)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    chunks = summary.chunk_indexes
    assert len(chunks) >= 10
    for chunk in chunks:
        assert chunk.compression == "zstd"
        assert chunk.uncompressed_size <= 256 * 1024
        assert chunk.message_end_time - chunk.message_start_time < 10**9
    small = tmp_path / "small.mcap"
    write_log(small, make_blocks(1, ticks=1000), metadata=META)
    with LogWriter(tmp_path / "s2.mcap", metadata=META, chunk_size_bytes=4096) as writer:
        for block in make_blocks(1, ticks=1000):
            writer.write(block)
    with (tmp_path / "s2.mcap").open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert all(c.uncompressed_size <= 4096 for c in summary.chunk_indexes)
    assert len(read_all(tmp_path / "s2.mcap")) == 2000


def _streamed_count(data: bytes) -> int:
    count = 0
    try:
        for _ in NonSeekingReader(io.BytesIO(data), validate_crcs=True).iter_messages(
            log_time_order=False
        ):
            count += 1
    except Exception:  # the torn tail of an unfinished file
        pass
    return count


def _streamed_record_kinds(data: bytes) -> list[str]:
    kinds: list[str] = []
    try:
        for record in StreamReader(io.BytesIO(data)).records:
            kinds.append(type(record).__name__)
    except EndOfFile:
        pass
    return kinds


def test_unfinished_file_holds_everything_up_to_the_last_flush(tmp_path: Path) -> None:
    path = tmp_path / "open.mcap"
    blocks = list(make_blocks(35))  # 3.5 s of log time
    started = time.monotonic()
    writer = LogWriter(path, metadata=META)
    for block in blocks:
        writer.write(block)
    # Chunks close at each second of log time: 3 s are on disk before any flush() call
    # (unless a stalled machine took a second of wall time, which flushes too).
    if time.monotonic() - started < 1.0:
        assert _streamed_count(path.read_bytes()) == 3 * 2000
    writer.flush()
    data = path.read_bytes()
    assert _streamed_count(data) == 7000
    kinds = _streamed_record_kinds(data)
    assert kinds[:3] == ["Header", "Metadata", "Schema"]  # no plan given: no attachment
    assert "Attachment" not in kinds and "Footer" not in kinds
    writer.close()
    assert len(read_all(path)) == 7000


def test_quiet_source_is_flushed_on_wall_time(tmp_path: Path) -> None:
    path = tmp_path / "wall.mcap"
    started = time.monotonic()
    with LogWriter(path, metadata=META, flush_interval_s=0.3) as writer:
        writer.write(next(make_blocks(1, ticks=10)))
        if time.monotonic() - started < 0.3:  # (a stalled machine may already have flushed)
            assert _streamed_count(path.read_bytes()) == 0  # 10 ms of log time: chunk open
        time.sleep(0.35)
        writer.write(Block())  # an empty block is how a quiet source checks in
        assert _streamed_count(path.read_bytes()) == 20


def test_rig_log_without_plant_has_no_plant_channel(tmp_path: Path) -> None:
    path = tmp_path / "rig.mcap"
    # Epoch-based bus times: the stamp's sec must carry them.
    t0 = 1_765_000_000 * 10**9 + 123
    write_log(path, make_blocks(3, plant=False, t0_ns=t0), metadata=META)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    assert {c.topic for c in summary.channels.values()} == {TOPIC_STATE}
    first = read_all(path)[0]
    assert first[2].stamp.sec == 1_765_000_000 and first[2].stamp.nanosec == 123  # type: ignore[attr-defined]


def test_existing_output_is_never_overwritten_without_force(tmp_path: Path) -> None:
    path = tmp_path / "x.mcap"
    path.write_bytes(b"precious")
    with pytest.raises(OutputExistsError, match="--force"):
        LogWriter(path, metadata=META)
    assert path.read_bytes() == b"precious"
    write_log(path, make_blocks(1), metadata=META, force=True)
    assert len(read_all(path)) == 200
    with pytest.raises(TrialError, match="cannot create"):
        LogWriter(tmp_path / "no" / "such" / "dir.mcap", metadata=META)


def test_exception_inside_the_context_still_finishes_the_file(tmp_path: Path) -> None:
    path = tmp_path / "e.mcap"
    with pytest.raises(RuntimeError, match="source died"), LogWriter(path, metadata=META) as writer:
        writer.write(next(make_blocks(1)))
        raise RuntimeError("source died")
    assert writer.closed and writer.message_count == 200
    writer.close()  # idempotent
    assert len(read_all(path)) == 200
    with pytest.raises(ValueError, match="closed"):
        writer.write(next(make_blocks(1)))


@pytest.mark.parametrize(("shift_ns", "needle"), [(-5 * MS, "negative"), (2**31 * 10**9, "int32")])
def test_times_the_stamp_cannot_hold_are_refused(
    tmp_path: Path, shift_ns: int, needle: str
) -> None:
    block = next(make_blocks(1))
    block.plant["time_ns"] += shift_ns  # the state of the same block is fine
    with LogWriter(tmp_path / "n.mcap", metadata=META) as writer:
        with pytest.raises(ValueError, match=needle):
            writer.write(block)
        assert writer.message_count == 0  # nothing of the bad block went in
        writer.write(next(make_blocks(1)))  # the writer is still usable
    messages = read_all(tmp_path / "n.mcap")
    assert len(messages) == 200
    assert [m.sequence for t, m, _ in messages if t == TOPIC_STATE] == list(range(100))  # type: ignore[attr-defined]


def test_empty_log_is_a_valid_file(tmp_path: Path) -> None:
    path = write_log(tmp_path / "empty.mcap", [], metadata=META, plan_text="x = 1\n")
    with path.open("rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 0
        assert [a.name for a in reader.iter_attachments()] == ["plan.toml"]


@pytest.mark.parametrize("kind_len", [0, 1, 2, 3, 4, 5])
@pytest.mark.parametrize("detail_len", [0, 3, 4, 7])
def test_event_strings_of_every_alignment_decode(
    tmp_path: Path, kind_len: int, detail_len: int
) -> None:
    events = [TrialEvent(5, "k" * kind_len, "d" * detail_len), TrialEvent(6, "fault", "x")]
    path = write_log(tmp_path / "ev.mcap", [Block(events=events)], metadata=META)
    got = [(m.log_time, d.kind, d.detail) for _t, m, d in read_all(path)]  # type: ignore[attr-defined]
    assert got == [tuple(e) for e in events]


def test_rerun_decodes_the_state_topic(full_log: tuple[Path, list[Block]]) -> None:
    chunk = pytest.importorskip("rerun.chunk")
    path, _ = full_log
    rows = 0
    for c in chunk.McapReader(str(path), include_topic_regex=["^/sprayer/state$"]).stream():
        batch = c.to_record_batch()
        if any("ControllerState:message" in n for n in batch.schema.names):
            rows += batch.num_rows
    assert rows == 3000


@settings(max_examples=25, deadline=None)
@given(
    sizes=st.lists(st.integers(min_value=0, max_value=400), min_size=1, max_size=6),
    chunk_size_bytes=st.sampled_from([300, 2000, 50_000, 256 * 1024]),
    flush_interval_s=st.sampled_from([0.05, 0.3, 1.0]),
    n_events=st.lists(st.integers(min_value=0, max_value=4), min_size=6, max_size=6),
    plant=st.booleans(),
)
def test_any_blocks_and_limits_round_trip(
    sizes: list[int],
    chunk_size_bytes: int,
    flush_interval_s: float,
    n_events: list[int],
    plant: bool,
) -> None:
    """Blocks of any size, sparse messages anywhere, any chunk limits: every message comes
    back once, in time order, and no chunk breaks a limit (unless one message alone does)."""
    rng = np.random.default_rng(len(sizes) * 1000 + chunk_size_bytes)
    blocks, tick = [], 0
    for size, events in zip(sizes, n_events, strict=False):
        (block,) = make_blocks(1, ticks=size, plant=plant, t0_ns=tick * MS)
        block.state["tick"] += tick
        # Within the block's span (an empty block: at its start), so blocks stay in order.
        span = rng.integers(0, size * MS, size=events) if size else np.zeros(events, np.int64)
        times = sorted((tick * MS + span).tolist())
        block.events = [TrialEvent(t, "annotation", "x" * (t % 7)) for t in times]
        blocks.append(block)
        tick += size
    with tempfile.TemporaryDirectory() as tmp:
        _check_round_trip(Path(tmp) / "h.mcap", blocks, tick, chunk_size_bytes, flush_interval_s)


def _check_round_trip(
    path: Path, blocks: list[Block], ticks: int, chunk_size_bytes: int, flush_interval_s: float
) -> None:
    with LogWriter(
        path, metadata=META, chunk_size_bytes=chunk_size_bytes, flush_interval_s=flush_interval_s
    ) as writer:
        for block in blocks:
            writer.write(block)
    messages = read_all(path)
    expected = sum(len(b.state) + len(b.plant) + len(b.events) for b in blocks)
    assert len(messages) == expected == writer.message_count
    state_ticks = [d.tick for t, _m, d in messages if t == TOPIC_STATE]  # type: ignore[attr-defined]
    assert state_ticks == list(range(ticks))
    with path.open("rb") as f:
        streamed = [
            m.log_time for _s, _c, m in NonSeekingReader(f).iter_messages(log_time_order=False)
        ]
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert streamed == sorted(streamed)
    assert summary is not None
    interval_ns = round(flush_interval_s * 1e9)
    for chunk in summary.chunk_indexes:
        assert chunk.message_end_time - chunk.message_start_time < interval_ns
        single = chunk.uncompressed_size <= 200  # one record, larger than a tiny limit
        assert chunk.uncompressed_size <= chunk_size_bytes or single
