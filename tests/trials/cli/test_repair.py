"""``trial repair``: a log whose recorder was killed, rewritten finished, opens in the
public readers with every message the project's loader read from it."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory

from pipeline.loader import attachments, load, load_topic
from tests.support.cli import run_in_process
from tests.support.paths import SAMPLES


def _repair(src: Path, out: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """``trial repair`` in-process: what it writes and refuses is the subject."""
    return run_in_process("repair", str(src), "-o", str(out), *extra, cwd=out.parent)


def _same_series(a: object, b: object) -> None:
    assert np.array_equal(a.time_ns, b.time_ns)  # type: ignore[attr-defined]
    for name, column in a.columns.items():  # type: ignore[attr-defined]
        other = b.columns[name]  # type: ignore[attr-defined]
        if column.dtype == object:
            assert list(column) == list(other), name
        else:
            assert np.array_equal(column, other, equal_nan=True), name


def test_a_killed_recording_repaired_holds_all_it_had_and_opens_in_public_readers(
    tmp_path: Path,
) -> None:
    killed = SAMPLES / "killed-paper-fig2.mcap"
    out = tmp_path / "repaired.mcap"
    res = _repair(killed, out)
    assert res.returncode == 0, res.stderr
    before, after = load(killed), load(out)
    assert not before.quality.finished and after.quality.finished
    _same_series(before.state, after.state)
    _same_series(before.plant, after.plant)
    _same_series(before.nozzles, after.nozzles)
    assert before.events == after.events and before.metadata == after.metadata
    assert before.plan_text == after.plan_text
    assert any(w.startswith("repaired from an unfinished file") for w in after.quality.warnings)
    with out.open("rb") as f:  # mcap-ros2-support, as other tools read it
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        counts: dict[str, int] = {}
        for _schema, channel, _message, _decoded in reader.iter_decoded_messages():
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
    assert counts["/sprayer/state"] == len(before.state)
    assert counts["/sprayer/plant"] == len(before.plant)  # type: ignore[arg-type]
    from rerun.chunk import McapReader

    rows = sum(
        ch.to_record_batch().num_rows
        for ch in McapReader(str(out), include_topic_regex=["^/sprayer/state$"]).stream()
    )
    assert rows >= len(before.state)


def test_a_cut_bus_recording_keeps_its_frames_and_its_dbc(tmp_path: Path) -> None:
    whole = SAMPLES / "can-paper-fig2.mcap"
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(whole.read_bytes()[: whole.stat().st_size * 2 // 3])
    out = tmp_path / "repaired.mcap"
    res = _repair(cut, out)
    assert res.returncode == 0, res.stderr
    _same_series(load_topic(cut, "/can/frames"), load_topic(out, "/can/frames"))
    _same_series(load(cut).state, load(out).state)
    assert [a[:2] for a in attachments(out)] == [a[:2] for a in attachments(whole)]


def test_repair_never_writes_over_its_input_or_an_existing_file(tmp_path: Path) -> None:
    killed = tmp_path / "killed.mcap"
    killed.write_bytes((SAMPLES / "killed-paper-fig2.mcap").read_bytes())
    before = killed.read_bytes()
    res = _repair(killed, killed, "--force")
    assert res.returncode == 2 and "is the log being read" in res.stderr
    other = tmp_path / "other.mcap"
    other.write_bytes(b"keep")
    res = _repair(killed, other)
    assert res.returncode == 2 and "exists" in res.stderr
    assert killed.read_bytes() == before and other.read_bytes() == b"keep"


@pytest.mark.parametrize("content", [b"", b"not an mcap file"])
def test_repair_of_what_is_not_a_log_is_one_line(tmp_path: Path, content: bytes) -> None:
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(content)
    res = _repair(bad, tmp_path / "out.mcap")
    assert res.returncode == 2 and len(res.stderr.strip().splitlines()) == 1, res.stderr
    assert not (tmp_path / "out.mcap").exists()


def test_repairing_a_finished_or_repaired_log_keeps_how_it_ended(tmp_path: Path) -> None:
    from pipeline.loader import metadata_records

    once, twice = tmp_path / "once.mcap", tmp_path / "twice.mcap"
    assert _repair(SAMPLES / "killed-paper-fig2.mcap", once).returncode == 0
    assert _repair(once, twice).returncode == 0
    assert load(twice).quality.warnings == load(once).quality.warnings != ()
    whole = SAMPLES / "can-paper-fig2.mcap"
    again = tmp_path / "can.mcap"
    assert _repair(whole, again).returncode == 0
    before, after = metadata_records(whole)["trial_end"], metadata_records(again)["trial_end"]
    assert after["ended_by"] == before["ended_by"] and after["source_finished"] == "true"
    counters = {k: v for k, v in before.items() if k.startswith("can_")}
    assert counters and all(after[k] == v for k, v in counters.items())
