"""The loader: fast and general paths agree, other layouts load, bad input is one line."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.writer import CompressionType, IndexType

from pipeline.loader import load, load_topic
from pipeline.loginfo import inspect
from tests.support import written_logs as L
from trials.contract import PLANT_FIELDS, STATE_FIELDS, TOPIC_CAN_FRAMES
from trials.errors import LogFormatError

TRUTH = L.Truth(duration_s=6.0)


@pytest.fixture(scope="module")
def contract_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return L.write(tmp_path_factory.mktemp("logs") / "run.mcap", TRUTH, frames=True)


def test_fast_path_reads_the_contract_log_exactly(contract_log: Path) -> None:
    st, pl = L.arrays(TRUTH)
    log = load(contract_log)
    np.testing.assert_array_equal(log.state.time_ns, st["time_ns"])
    L.columns_equal(st, dict(log.state.columns), STATE_FIELDS)
    L.columns_equal(pl, dict(log.plant.columns), PLANT_FIELDS)
    assert log.state["tick"].dtype == np.int64
    assert log.state["pressure_bar"].dtype == np.float64
    assert log.quality.finished and log.quality.warnings == ()
    assert log.metadata["E"] == "7" and log.metadata["schema_version"] == "1"
    assert log.plan_text == f"duration_s = {TRUTH.duration_s}\n"
    assert [e.kind for e in log.events] == ["setpoint"]  # the 8 s step is past the end
    assert log.events[0].time_ns == L.T0_NS + 4 * 10**9 and log.events[0].detail == "3.0 bar"
    assert log.nozzles is not None and log.nozzles["open_mask"].tolist() == [0b101]


def test_general_path_gives_the_same_arrays(contract_log: Path) -> None:
    fast, general = load(contract_log), load(contract_log, fast=False)
    for a, b in ((fast.state, general.state), (fast.plant, general.plant)):
        assert a is not None and b is not None
        np.testing.assert_array_equal(a.time_ns, b.time_ns)
        assert list(a.columns) == list(b.columns)
        for name in a.columns:
            assert a[name].dtype == b[name].dtype, name
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)
    assert fast.events == general.events


def test_load_topic_decodes_can_frames_like_mcap_ros2(contract_log: Path) -> None:
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory

    frames = load_topic(contract_log, TOPIC_CAN_FRAMES)
    with contract_log.open("rb") as f:
        ref = [
            (m.log_time, d)
            for _s, _c, m, d in make_reader(
                f, decoder_factories=[DecoderFactory()]
            ).iter_decoded_messages(topics=[TOPIC_CAN_FRAMES])
        ]
    assert len(frames) == len(ref) == 600
    assert frames.time_ns.tolist() == [t for t, _ in ref]
    assert frames["arbitration_id"].tolist() == [d.arbitration_id for _, d in ref]
    assert list(frames["data"]) == [bytes(d.data) for _, d in ref]
    assert set(frames["channel"]) == {"vcan0"}
    with pytest.raises(LogFormatError, match="no topic /nope"):
        load_topic(contract_log, "/nope")


def test_other_field_order_extra_fields_and_topics_load(tmp_path: Path) -> None:
    path = tmp_path / "reordered.mcap"
    st = L.write_ros2(path, TRUTH)
    for fast in (True, False):
        log = load(path, fast=fast)
        L.columns_equal(st, dict(log.state.columns), STATE_FIELDS)
        assert log.plant is None  # a rig log: no plant truth, and that is fine
        assert set(log.state["operator"]) == {"an"}
        np.testing.assert_array_equal(log.state["temperature_c"], np.float32(21.5))
    info = inspect(path)
    assert {t.topic: t.message_count for t in info.topics} == {
        "/notes": 12,
        "/sprayer/state": 6000,
    }


@pytest.mark.parametrize(
    "options",
    [
        {},
        {"index_types": IndexType.NONE},
        {"use_chunking": False},
        {"compression": CompressionType.LZ4, "chunk_size": 8000},
        {"compression": CompressionType.NONE, "index_types": IndexType.CHUNK},
    ],
    ids=["default", "no-index", "no-chunks", "lz4", "uncompressed-no-message-index"],
)
def test_any_valid_mcap_layout_loads(tmp_path: Path, options: dict) -> None:
    path = tmp_path / "raw.mcap"
    st = L.write_raw(path, L.Truth(duration_s=3.0), **options)
    log = load(path)
    np.testing.assert_array_equal(log.state.time_ns, st["time_ns"])
    L.columns_equal(st, dict(log.state.columns), STATE_FIELDS)


def test_unfinished_file_loads_with_a_warning(tmp_path: Path) -> None:
    truth = L.Truth(duration_s=10.0)
    path = L.write_unfinished(tmp_path / "killed.mcap", truth, keep_blocks=35)
    log = load(path)
    assert not log.quality.finished
    assert len(log.state) == 3500  # everything flushed is there
    st, _ = L.arrays(truth)
    L.columns_equal(st[:3500], dict(log.state.columns), STATE_FIELDS)
    text = " ".join(log.quality.warnings)
    assert "unfinished file" in text and "3500 ticks" in text
    # 3500 ticks at 1 kHz hold 3.5 s of the plan's 10 s (a tick stands for its period)
    assert "3500 ticks, 3.500 s" in text
    assert "the plan runs 10 s" in text and "6.500 s (65.0 %) missing" in text


def test_file_cut_inside_a_chunk_loads_what_precedes(tmp_path: Path, contract_log: Path) -> None:
    data = contract_log.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) // 2])
    log = load(cut)
    assert not log.quality.finished
    assert 0 < len(log.state) < 6000
    assert np.all(np.diff(log.state["tick"]) == 1)  # a prefix, nothing garbled
    assert "bytes at the end could not be read" in " ".join(log.quality.warnings)


def test_data_quality_finds_gaps_duplicates_nans_and_rate(tmp_path: Path) -> None:
    truth = L.Truth(duration_s=4.0, drop=((1000, 1050), (2000, 2001)))
    st, _ = L.arrays(truth)
    st["pressure_bar"][10:13] = np.nan
    st["time_ns"][3000] = st["time_ns"][2999]  # a duplicate time
    from recorder.writer import write_log
    from trials.source import Block

    path = write_log(tmp_path / "q.mcap", [Block(state=st)], metadata=L.meta(sample_rate_hz="500"))
    q = load(path).quality
    assert [(g.missing_ticks, g.duration_ns) for g in q.gaps] == [(50, 51_000_000), (1, 2_000_000)]
    assert q.gaps[0].time_ns == L.T0_NS + 999_000_000
    assert q.duplicate_times == 1 and q.backward_times == 0
    assert q.nan_counts == {"pressure_bar": 3}
    assert q.declared_rate_hz == 500.0
    assert q.observed_rate_hz == pytest.approx(1000.0, rel=1e-3)
    text = " ".join(q.warnings)
    assert "2 gaps" in text and "51 ticks lost" in text and "declared 500 Hz" in text


def _bad(tmp_path: Path, name: str, data: bytes) -> Path:
    p = tmp_path / name
    p.write_bytes(data)
    return p


def test_bad_inputs_raise_one_clear_line(tmp_path: Path, contract_log: Path) -> None:
    good = contract_log.read_bytes()
    cases = {
        _bad(tmp_path, "empty.mcap", b""): "empty file",
        _bad(tmp_path, "text.mcap", b"hello, not a log\n" * 10): "not an MCAP file",
        _bad(tmp_path, "magic.mcap", good[:8]): "truncated header",
        _bad(tmp_path, "short.mcap", good[:5]): "truncated header",
        _bad(tmp_path, "head.mcap", good[:20]): "truncated header",
        tmp_path / "missing.mcap": "no such file",
        tmp_path: "is a folder",
    }
    for path, problem in cases.items():
        with pytest.raises(LogFormatError) as exc:
            load(path)
        message = str(exc.value)
        assert str(path) in message and problem in message and "\n" not in message


def test_log_without_state_or_contract_fields_or_newer_schema(tmp_path: Path) -> None:
    from recorder.writer import write_log
    from trials.source import Block

    _, pl = L.arrays(L.Truth(duration_s=1.0))
    no_state = write_log(tmp_path / "plant-only.mcap", [Block(plant=pl)], metadata=L.meta())
    with pytest.raises(LogFormatError, match=r"no /sprayer/state topic; it has /sprayer/plant"):
        load(no_state)

    lacking = L.REORDERED_STATE.replace("float64 pressure_bar\n", "").replace(
        "float64 voltage_v\n", ""
    )
    path = tmp_path / "lacking.mcap"
    L.write_ros2(path, L.Truth(duration_s=1.0), schema_text=lacking)
    with pytest.raises(LogFormatError, match="lacks the contract fields pressure_bar, voltage_v"):
        load(path)

    newer = L.write(
        tmp_path / "v2.mcap", L.Truth(duration_s=1.0), metadata=L.meta(schema_version="2")
    )
    with pytest.raises(LogFormatError, match=r"log schema 2 is newer than this reader \(1\)"):
        load(newer)


def test_prefaulted_column_arena_holds_the_same_data(
    contract_log: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    import mmap

    import pipeline._columns as columns

    plain = load(contract_log)
    monkeypatch.setattr(columns, "_ARENA_MIN_BYTES", 0)
    arena = load(contract_log)
    base = arena.state["pressure_bar"].base
    while base is not None and not isinstance(base, mmap.mmap):
        base = getattr(base, "base", getattr(base, "obj", None))
    assert isinstance(base, mmap.mmap)  # really the mapped path
    for name in plain.state.columns:
        np.testing.assert_array_equal(arena.state[name], plain.state[name], err_msg=name)
    for name in PLANT_FIELDS:
        np.testing.assert_array_equal(arena.plant[name], plain.plant[name], err_msg=name)


_EXTRA_TYPES = {
    "float64": np.float64,
    "float32": np.float32,
    "int8": np.int8,
    "uint16": np.uint16,
    "int32": np.int32,
    "uint64": np.uint64,
    "bool": np.bool_,
}


@settings(max_examples=12, deadline=None)
@given(
    order=st.permutations(list(STATE_FIELDS)),
    extras=st.lists(st.sampled_from(sorted(_EXTRA_TYPES)), max_size=4),
    seed=st.integers(0, 2**16),
)
def test_any_field_order_and_extra_fixed_fields_decode_by_name(
    order: list[str], extras: list[str], seed: int
) -> None:
    """Schemas the contract never wrote, encoded by mcap-ros2-support, read back exactly
    by both decoders: fields found by name, CDR alignment right for any layout."""
    import tempfile

    types = {f: "float64" for f in STATE_FIELDS} | {"tick": "uint64"}
    lines = [f"{types[f]} {f}" for f in order]
    rng = np.random.default_rng(seed)
    for i, t in enumerate(extras):  # extras interleaved to shift the alignment around
        lines.insert(int(rng.integers(0, len(lines) + 1)), f"{t} extra_{i}")
    schema = (
        "builtin_interfaces/Time stamp\n"
        + "\n".join(lines)
        + (
            "\n================================================================================\n"
            "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
        )
    )
    truth = L.Truth(duration_s=0.3, seed=seed)
    with tempfile.TemporaryDirectory() as d:
        path = Path(d) / "h.mcap"
        rows = L.write_ros2(path, truth, schema_text=schema, extra_topic=False)
        fast, general = load(path), load(path, fast=False)
    for log in (fast, general):
        L.columns_equal(rows, dict(log.state.columns), STATE_FIELDS)
        np.testing.assert_array_equal(log.state.time_ns, rows["time_ns"])
    for i, t in enumerate(extras):
        name = f"extra_{i}"
        assert fast.state[name].dtype == general.state[name].dtype == _EXTRA_TYPES[t]
        np.testing.assert_array_equal(fast.state[name], general.state[name])
        expected = (np.arange(len(rows)) + i) % 2  # what write_ros2 put there
        np.testing.assert_array_equal(fast.state[name], expected.astype(_EXTRA_TYPES[t]))


def test_a_damaged_chunk_is_skipped_with_a_warning(tmp_path: Path, contract_log: Path) -> None:
    from pipeline._mcapscan import scan

    s = scan(contract_log)
    victim = s.chunks[len(s.chunks) // 2]
    s.close()
    data = bytearray(contract_log.read_bytes())
    mid = victim.data_offset + victim.compressed_size // 2
    data[mid : mid + 64] = b"\xff" * 64
    damaged = tmp_path / "damaged.mcap"
    damaged.write_bytes(bytes(data))
    log = load(damaged)
    text = " ".join(log.quality.warnings)
    assert f"damaged chunk at byte {victim.file_offset}" in text and "skipped" in text
    assert 0 < len(log.state) < 6000
    lost = sum(g.missing_ticks for g in log.quality.gaps)
    assert len(log.state) + lost == 6000  # what is missing shows as a gap, nothing else
    st, _ = L.arrays(TRUTH)
    kept = np.isin(st["tick"], log.state["tick"])
    L.columns_equal(st[kept], dict(log.state.columns), STATE_FIELDS)
