"""Two processes over a real transport: an slcan adapter emulated on a pseudo-terminal
(``recorder.can.slcan_device``) and ``trial record --source can --interface slcan`` reading
its slave tty with python-can's slcan interface. The 60 s version is bench/bench_can.py."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from pipeline.loader import load, load_topic
from tests.support.processes import finish, trial_argv
from tests.support.waits import wait_for_ticks

pytestmark = pytest.mark.slow


def _device(*args: str) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "recorder.can.slcan_device", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert proc.stdout is not None
    path = proc.stdout.readline().strip()
    assert path.startswith("/dev/"), proc.stderr.read() if proc.stderr else path
    return proc, path


def _recorder(tty: str, out: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        trial_argv(
            "record", "--source", "can", "--interface", "slcan", "--channel", tty, "-o", str(out)
        ),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def test_nothing_is_lost_between_two_processes_over_an_slcan_pty(tmp_path: Path) -> None:
    out = tmp_path / "slcan.mcap"
    device, tty = _device("--plan", "paper-fig2", "--duration", "4", "--background-fps", "2000")
    rec = _recorder(tty, out)
    rec_out, rec_err = finish(rec, 60)
    dev_out, _ = finish(device, 30)
    assert rec.returncode == 0, rec_err
    counts: dict[str, Any] = json.loads(dev_out.strip().splitlines()[-1])
    assert counts["dropped"] == 0
    log = load(out)
    assert log.state["tick"].tolist() == list(range(4000))  # every tick, in order
    assert log.quality.gaps == ()
    frames = load_topic(out, "/can/frames")
    assert len(frames) == counts["to_host"] == counts["rig_frames_sent"] + counts["background_sent"]
    assert counts["background_sent"] > 6000
    summary = next(e.detail for e in log.events if e.detail.startswith("summary:"))
    assert f"unknown_frames={counts['background_sent']}" in summary
    assert "lost_ticks=0" in summary and "malformed_frames=0" in summary
    assert np.all(np.isfinite(log.state["pressure_bar"]))
    assert "recorded 4000 ticks" in rec_out


def test_an_unplugged_adapter_ends_the_recording_with_a_finished_log(tmp_path: Path) -> None:
    out = tmp_path / "unplugged.mcap"
    device, tty = _device("--plan", "paper-fig2", "--duration", "30")
    rec = _recorder(tty, out)
    try:
        wait_for_ticks(out, 600)  # a chunk of the recording is on disk
    finally:
        device.send_signal(signal.SIGKILL)  # the adapter vanishes: its pty closes
        device.communicate()
    _, rec_err = finish(rec, 30)
    assert rec.returncode == 3, rec_err  # EXIT_FAULT
    assert "CAN adapter failed" in rec_err
    log = load(out)
    assert log.quality.finished
    assert len(log.state) > 500
    faults = [e.detail for e in log.events if e.kind == "fault"]
    assert len(faults) == 1 and "CAN adapter failed" in faults[0]
