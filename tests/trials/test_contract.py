"""The contract's ending record and topic table, and the data quality read from them."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from pipeline.loader import load
from pipeline.report import _quality_checks, log_summary
from pipeline.stages._check import Status
from recorder.writer import LogWriter
from tests.support import written_logs as L
from trials.contract import (
    END_METADATA_NAME,
    FIXED_DTYPES,
    TOPIC_SPECS,
    TOPICS,
    EndedBy,
    TrialEnd,
)
from trials.source import Block


@pytest.mark.parametrize("ended_by", list(EndedBy))
def test_trial_end_round_trips_through_its_metadata(ended_by: EndedBy) -> None:
    end = TrialEnd(
        ended_by,
        ticks=12,
        lost_ticks=1,
        messages=40,
        finished_at="2026-12-16T23:00:00.000+00:00",
        error="BusFault: silent" if ended_by is EndedBy.ERROR else None,
        repaired_from="/tmp/a.mcap" if ended_by is EndedBy.REPAIRED else None,
        source_finished=False if ended_by is EndedBy.REPAIRED else None,
        extra={"can_frames": "7"},
    )
    meta = end.to_metadata()
    assert all(isinstance(v, str) for v in meta.values())
    assert meta["ended_by"] == ended_by.value  # the values old logs hold
    assert TrialEnd.from_metadata(meta) == end
    assert TrialEnd.from_metadata(meta).to_metadata() == meta


def test_an_ending_this_version_does_not_know_is_kept_as_written() -> None:
    meta = {"ended_by": "power cut", "ticks": "many", "source_finished": "maybe"}
    end = TrialEnd.from_metadata(meta)
    assert end.ended_by is None and end.ticks is None and end.source_finished is None
    assert end.to_metadata() == meta


def test_the_topic_table_holds_every_topic_once_with_its_block_field() -> None:
    assert len(TOPIC_SPECS) == len(TOPICS)
    fields = {f.name for f in dataclasses.fields(Block)}
    assert {t.block_field for t in TOPICS} <= fields
    assert list(FIXED_DTYPES) == ["state", "plant", "nozzles"]


def _log_with_ending(path: Path, end: TrialEnd, *, plan_s: float) -> Path:
    """A real log of 12 s whose plan says ``plan_s`` and whose trial_end is ``end``."""
    truth = L.Truth()
    with LogWriter(path, metadata=L.meta(), plan_text=f"duration_s = {plan_s}\n") as writer:
        for block in L.blocks(truth):
            writer.write(block)
        writer.add_metadata(END_METADATA_NAME, end.to_metadata())
    return path


ENDINGS = [
    (TrialEnd(EndedBy.ERROR, error="BusFault: no traffic"), "the recording ended on an error"),
    (TrialEnd(EndedBy.SIGTERM), "the recording was stopped by SIGTERM at 12.000 s"),
    (
        TrialEnd(EndedBy.REPAIRED, repaired_from="x.mcap", source_finished=False),
        "repaired from an unfinished file (x.mcap",
    ),
]
#: The campaign store's ``ended`` column for each of ENDINGS.
STORE_ENDED = {EndedBy.ERROR: "error", EndedBy.SIGTERM: "stopped", EndedBy.REPAIRED: "repaired"}


@pytest.mark.parametrize(("end", "words"), ENDINGS, ids=lambda v: getattr(v, "ended_by", ""))
def test_the_log_complete_check_reads_the_ending_fields_not_the_words(
    tmp_path: Path, end: TrialEnd, words: str
) -> None:
    log = load(_log_with_ending(tmp_path / "a.mcap", end, plan_s=20.0))
    q = log.quality
    assert q.ended_by is end.ended_by
    assert q.missing_plan_s == pytest.approx(8.0)
    assert q.end_error == end.error
    assert q.repaired_from == end.repaired_from
    assert any(w.startswith(words) for w in q.warnings)  # the user still reads it
    section = dataclasses.replace(log_summary(log), warnings=())  # the check must not need them
    (check,) = [c for c in _quality_checks(section) if c.name == "Log complete"]
    assert check.status is Status.WARN and check.detail.startswith(words)
    assert section.ended == STORE_ENDED[end.ended_by]  # type: ignore[index]


def test_a_complete_or_barely_short_log_is_not_flagged(tmp_path: Path) -> None:
    # stopped by a signal within 1 % of the plan: the last flush's worth, not short
    log = load(_log_with_ending(tmp_path / "a.mcap", TrialEnd(EndedBy.SIGINT), plan_s=12.05))
    assert log.quality.ended_by is EndedBy.SIGINT
    (check,) = [c for c in _quality_checks(log_summary(log)) if c.name == "Log complete"]
    assert check.status is Status.PASS
    assert log_summary(log).ended == "complete"
