"""One log, one scan: a command reads the file it is given once."""

from __future__ import annotations

from pathlib import Path

import pytest
from typer.testing import CliRunner

from pipeline.loader import counting_scans, open_log
from tests.support import written_logs as L
from trials.cli import app
from trials.contract import PLAN_ATTACHMENT_MEDIA_TYPE, TOPIC_CAN_FRAMES, TOPIC_STATE

runner = CliRunner()


@pytest.mark.parametrize(
    "args",
    [["repair", "{log}", "-o", "{out}"], ["info", "{log}"], ["analyse", "{log}"]],
    ids=lambda a: a[0],
)
def test_a_command_scans_its_log_once(tmp_path: Path, args: list[str]) -> None:
    log = L.write(tmp_path / "a.mcap", L.Truth(duration_s=6.0), frames=True)
    out = tmp_path / "b.mcap"
    argv = [a.format(log=log, out=out) for a in args]
    with counting_scans() as scanned:
        result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    assert scanned == [log]


def test_open_log_gives_everything_from_one_scan(tmp_path: Path) -> None:
    path = L.write(tmp_path / "a.mcap", L.Truth(duration_s=3.0), frames=True)
    with counting_scans() as scanned, open_log(path, also=[TOPIC_CAN_FRAMES]) as log:
        assert TOPIC_STATE in log.topics and TOPIC_CAN_FRAMES in log.topics
        assert [m for _n, m, _d in log.attachments] == [PLAN_ATTACHMENT_MEDIA_TYPE]
        assert log.metadata["sample_rate_hz"] == "1000"
        assert log.ending is None  # the writer alone records no ending
        assert len(log.log.state) == 3000
        assert len(log.topic(TOPIC_CAN_FRAMES)) == 300
    assert scanned == [path]
