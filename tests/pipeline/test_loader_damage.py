"""Damaged files: whatever the corruption, the loader and the analysis either work (with
warnings) or raise one clear :class:`TrialError`; never another exception, never file
bytes echoed in a message. A finished file is read through its summary's chunk index
where its records are damaged: the damage costs the damaged chunk, no more (mcap's own
reader, which seeks through that index, is the reference)."""

from __future__ import annotations

import random
import subprocess
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.records import ChunkIndex

from pipeline.analyse import analyse
from pipeline.loader import load
from recorder.sim import SimSource
from recorder.writer import write_log
from tests.support.cli import run_in_process
from trials.errors import TrialError
from trials.plans import load_plan


@pytest.fixture(scope="module")
def good_log(tmp_path_factory: pytest.TempPathFactory) -> bytes:
    plan = load_plan("paper-fig2", ["duration_s=6"])
    src = SimSource(plan)
    path = tmp_path_factory.mktemp("damage") / "good.mcap"
    write_log(path, src.blocks(), metadata=dict(src.metadata), plan_text=plan.to_toml())
    return path.read_bytes()


def _damage(data: bytes, seed: int) -> bytes:
    r = random.Random(seed)
    d = bytearray(data)
    kind = seed % 5
    if kind == 0:  # bit flips anywhere
        for _ in range(r.randint(1, 20)):
            d[r.randrange(len(d))] ^= 1 << r.randrange(8)
    elif kind == 1:  # cut short
        d = d[: r.randrange(len(d))]
    elif kind == 2:  # a zeroed range
        a = r.randrange(len(d))
        n = min(len(d) - a, r.randint(1, 5000))
        d[a : a + n] = bytes(n)
    elif kind == 3:  # a range written twice
        a = r.randrange(len(d))
        d[a:a] = d[a : min(len(d), a + r.randint(1, 3000))]
    else:  # the summary, message indexes and footer at the end
        for _ in range(r.randint(1, 10)):
            d[len(d) - 1 - r.randrange(min(len(d), 30000))] ^= 0xFF
    return bytes(d)


@pytest.mark.parametrize("first_seed", range(0, 200, 40))
def test_damage_gives_a_log_or_one_clear_error(
    good_log: bytes, tmp_path: Path, first_seed: int
) -> None:
    outcomes = {"loaded": 0, "refused": 0}
    for seed in range(first_seed, first_seed + 40):
        path = tmp_path / f"damaged-{seed}.mcap"
        path.write_bytes(_damage(good_log, seed))
        try:
            log = load(path)
            analyse(log).to_dict()
            outcomes["loaded"] += 1
            for warning in log.quality.warnings:
                _assert_shows_no_binary(warning)
        except TrialError as exc:
            assert str(path) in str(exc) or path.name in str(exc), str(exc)
            _assert_shows_no_binary(str(exc))
            outcomes["refused"] += 1
    assert sum(outcomes.values()) == 40


def test_a_corrupt_message_index_falls_back_to_the_chunk(good_log: bytes, tmp_path: Path) -> None:
    # message indexes carry no CRC: point one at garbage, the chunk itself is intact
    data = bytearray(good_log)
    path = tmp_path / "good.mcap"
    path.write_bytes(bytes(data))
    ticks = len(load(path).state)
    pos, marker = 8, -1  # walk the records (opcode u8, length u64) to the first index
    while pos + 9 <= len(data):
        op, length = data[pos], int.from_bytes(data[pos + 1 : pos + 9], "little")
        if op == 0x07:  # Message Index: channel u16, pairs byte count u32, (time, offset)…
            marker = pos
            break
        pos += 9 + length
    assert marker > 0
    # overwrite the first (log_time, offset) pair's offset with a wild value
    data[marker + 9 + 6 + 8 : marker + 9 + 6 + 16] = (2**40).to_bytes(8, "little")
    path.write_bytes(bytes(data))
    log = load(path)
    assert len(log.state) == ticks


def _assert_shows_no_binary(text: str) -> None:
    """File bytes appear as printable ASCII or hex, never raw (U+FFFD marks bytes that
    were not even UTF-8)."""
    assert text.isprintable() and "\ufffd" not in text, repr(text)


def _chunk_indexes(data: bytes, tmp_path: Path) -> list[ChunkIndex]:
    """The chunk index of a good file, as mcap's own reader gives it."""
    path = tmp_path / "indexed.mcap"
    path.write_bytes(data)
    with path.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None
    return sorted(summary.chunk_indexes, key=lambda c: c.chunk_start_offset)


def _mcap_state_count(path: Path) -> int:
    with path.open("rb") as f:
        return sum(1 for _ in make_reader(f).iter_messages(topics=["/sprayer/state"]))


def _trial(*args: str) -> subprocess.CompletedProcess[str]:
    """In-process: the commands' one line is the subject, not the process."""
    return run_in_process(*args, cwd=Path.cwd())


def test_a_zeroed_first_chunk_header_loses_nothing(good_log: bytes, tmp_path: Path) -> None:
    first = _chunk_indexes(good_log, tmp_path)[0].chunk_start_offset
    data = bytearray(good_log)
    data[first : first + 16] = bytes(16)  # opcode, length and part of the start time
    path = tmp_path / "zeroed.mcap"
    path.write_bytes(bytes(data))
    assert _mcap_state_count(path) == 6000  # what mcap's seeking reader gets
    log = load(path)
    assert len(log.state) == 6000 and log.quality.finished
    text = " ".join(log.quality.warnings)
    assert f"chunk at byte {first} has a damaged record header" in text
    assert "unfinished" not in text and "first flush" not in text


def test_garbage_before_the_first_chunk_loses_nothing(good_log: bytes, tmp_path: Path) -> None:
    first = _chunk_indexes(good_log, tmp_path)[0].chunk_start_offset
    data = bytearray(good_log)
    data[first - 50 : first] = b"\xff" * 50  # the end of the last schema and channel
    path = tmp_path / "ff.mcap"
    path.write_bytes(bytes(data))
    log = load(path)
    assert len(log.state) == 6000 and len(log.events) > 0
    text = " ".join(log.quality.warnings)
    assert "the summary's is used" in text and f"-{first} hold no readable record" in text
    for warning in log.quality.warnings:
        _assert_shows_no_binary(warning)


def test_garbage_inserted_is_one_line_without_the_garbage(good_log: bytes, tmp_path: Path) -> None:
    # 50 bytes inserted shift every offset the summary holds: nothing can be read, and
    # every command says why in one printable line
    first = _chunk_indexes(good_log, tmp_path)[0].chunk_start_offset
    path = tmp_path / "inserted.mcap"
    path.write_bytes(good_log[:first] + b"\xff" * 50 + good_log[first:])
    with pytest.raises(TrialError) as exc:
        load(path)
    message = str(exc.value)
    assert "first flush" not in message
    assert f"a damaged record (opcode 0xff, length {2**64 - 1}) at byte {first}" in message
    assert "CRC does not match" in message
    for command in (["info"], ["analyse"], ["repair", "-o", str(tmp_path / "r.mcap")]):
        res = _trial(command[0], str(path), *command[1:])
        assert res.returncode == 2, res.stderr
        assert res.stderr == f"error: {message}\n" and res.stdout == ""
    assert not (tmp_path / "r.mcap").exists()


@pytest.mark.parametrize("part", ["data", "header"])
def test_a_damaged_middle_chunk_costs_that_chunk_only(
    good_log: bytes, tmp_path: Path, part: str
) -> None:
    chunks = _chunk_indexes(good_log, tmp_path)
    victim = chunks[len(chunks) // 2]
    data = bytearray(good_log)
    at = victim.chunk_start_offset
    if part == "data":  # inside the compressed records: the CRC finds it
        mid = at + victim.chunk_length // 2
        data[mid : mid + 64] = bytes(64)
    else:  # the record header: opcode, length, times; the data is whole
        data[at : at + 16] = b"\xff" * 16
    path = tmp_path / f"middle-{part}.mcap"
    path.write_bytes(bytes(data))
    log = load(path)
    assert log.quality.finished
    text = " | ".join(log.quality.warnings)
    if part == "header":
        assert len(log.state) == 6000 and "read through the summary's chunk index" in text
        return
    in_victim = (log.state.time_ns >= victim.message_start_time) & (
        log.state.time_ns <= victim.message_end_time
    )
    whole = load(tmp_path / "indexed.mcap").state.time_ns  # the good file
    t0, t1 = victim.message_start_time, victim.message_end_time
    n_victim = int(((whole >= t0) & (whole <= t1)).sum())
    assert not in_victim.any() and n_victim > 0 and len(log.state) == 6000 - n_victim
    start = chunks[0].message_start_time
    lost_s = (
        f"{(victim.message_start_time - start) * 1e-9:.3f}–"
        f"{(victim.message_end_time - start) * 1e-9:.3f} s"
    )
    assert f"damaged chunk at byte {at} (log time {lost_s}) skipped" in text
    assert f"/sprayer/state {6000 - len(log.state)} of 6000" in text
    assert int(log.state.time_ns[-1]) == chunks[-1].message_end_time  # the rest is all there


def test_a_damaged_summary_is_read_front_to_back(good_log: bytes, tmp_path: Path) -> None:
    footer = len(good_log) - 8 - 20  # summary_start u64, summary_offset_start u64, crc u32
    summary_start = int.from_bytes(good_log[footer : footer + 8], "little")
    data = bytearray(good_log)
    for i in range(summary_start + 40, summary_start + 200, 7):
        data[i] ^= 0xFF  # the summary's schemas, as damage would leave them
    path = tmp_path / "summary.mcap"
    path.write_bytes(bytes(data))
    log = load(path)
    assert len(log.state) == 6000 and log.quality.finished
    assert any(
        w.startswith("summary not used: the summary's CRC does not match")
        for w in log.quality.warnings
    )


def test_repair_of_a_damaged_finished_log(good_log: bytes, tmp_path: Path) -> None:
    chunks = _chunk_indexes(good_log, tmp_path)
    data = bytearray(good_log)
    first = chunks[0].chunk_start_offset
    data[first : first + 50] = b"\xff" * 50  # header and CRC of the first chunk: lost
    path = tmp_path / "damaged.mcap"
    path.write_bytes(bytes(data))
    out = tmp_path / "repaired.mcap"
    res = _trial("repair", str(path), "-o", str(out))
    assert res.returncode == 0, res.stderr
    before, after = load(path), load(out)
    assert len(after.state) == len(before.state) < 6000
    assert _mcap_state_count(out) == len(after.state)
    from pipeline.loader import metadata_records

    end = metadata_records(out)["trial_end"]
    assert (
        end["source_finished"] == "true"
        and f"damaged chunk at byte {first}" in end["source_damage"]
    )
    assert any(w.startswith("repaired from a damaged file") for w in after.quality.warnings)
    assert not any("unfinished" in w for w in after.quality.warnings)


@pytest.mark.parametrize(
    ("content", "problem"),
    [
        (b"hello\n", "not an MCAP file (no MCAP magic at the start)"),
        (b"", "empty file, not an MCAP log"),
        (b"\x89MCAP", "truncated header (5 bytes)"),
    ],
    ids=["6-byte-text", "empty", "5-bytes-of-magic"],
)
def test_small_inputs(tmp_path: Path, content: bytes, problem: str) -> None:
    path = tmp_path / "small.mcap"
    path.write_bytes(content)
    with pytest.raises(TrialError) as exc:
        load(path)
    assert str(exc.value).startswith(f"{path}: {problem}")


def test_an_unfinished_file_that_stops_on_damage_says_so(good_log: bytes, tmp_path: Path) -> None:
    chunks = _chunk_indexes(good_log, tmp_path)
    third = chunks[2].chunk_start_offset
    cut = bytearray(good_log[: chunks[4].chunk_start_offset + 100])  # killed: no summary
    path = tmp_path / "killed.mcap"
    path.write_bytes(bytes(cut))
    killed = load(path).quality.warnings
    assert not any("stops being readable" in w for w in killed)  # a cut is no damage
    cut[third : third + 16] = bytes(16)
    path.write_bytes(bytes(cut))
    log = load(path)
    assert not log.quality.finished
    assert any(
        w.startswith(
            f"the file stops being readable at a damaged record (opcode 0x00) at byte {third}"
        )
        for w in log.quality.warnings
    )
    cut[chunks[0].chunk_start_offset : chunks[0].chunk_start_offset + 16] = bytes(16)
    path.write_bytes(bytes(cut))
    with pytest.raises(TrialError, match="no data can be read: a damaged record"):
        load(path)


def test_info_and_analyse_read_a_log_whose_first_chunk_header_is_zeroed(
    good_log: bytes, tmp_path: Path
) -> None:
    from typer.testing import CliRunner

    from trials.cli import app

    first = _chunk_indexes(good_log, tmp_path)[0].chunk_start_offset
    data = bytearray(good_log)
    data[first : first + 16] = bytes(16)
    path = tmp_path / "zeroed.mcap"
    path.write_bytes(bytes(data))
    for command in ("info", "analyse"):
        result = CliRunner().invoke(app, [command, str(path)])
        assert result.exit_code == 0, result.stderr
        assert command == "analyse" or "6000 ticks" in result.stdout
        assert "read through the summary's chunk index" in " ".join(result.stdout.split())


def test_a_damaged_schema_shows_hex_not_its_bytes(good_log: bytes, tmp_path: Path) -> None:
    chunks = _chunk_indexes(good_log, tmp_path)
    data = bytearray(good_log[: chunks[3].chunk_start_offset])  # no summary to fall back on
    at = data.index(b"float64 pressure_bar")
    data[at + 2 : at + 12] = b"\xff\x1b[2J\xff\xff\xff\xff\xff"  # with a terminal escape
    path = tmp_path / "schema.mcap"
    path.write_bytes(bytes(data))
    with pytest.raises(TrialError) as exc:
        load(path)
    message = str(exc.value)
    _assert_shows_no_binary(message)
    # the schema text was decoded as UTF-8: a byte that is not UTF-8 is U+FFFD (ef bf bd)
    assert "cannot read schema line bytes 66 6c ef bf bd 1b 5b 32 ... (32 bytes)" in message
