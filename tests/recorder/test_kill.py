"""A real `python -m trials record` subprocess, killed mid-recording.

SIGKILL leaves an unfinished file whose data up to the last flush the project's loader
recovers, and which matches what the simulator produced; SIGINT and SIGTERM leave a
finished file.
"""

from __future__ import annotations

import contextlib
import importlib.util
import io
import signal
import struct
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import zstandard
from mcap.exceptions import EndOfFile, McapError
from mcap.reader import make_reader
from mcap.records import Chunk, Message
from mcap.stream_reader import StreamReader

from pipeline.loader import load
from recorder.record import END_METADATA_NAME
from recorder.sim import SimSource
from trials.contract import STATE_FIELDS
from trials.plans import load_plan

PLAN_ARGS = ("--plan", "paper-fig2", "--duration", "600")
#: Wait for this much on disk before the signal: several closed chunks (~2 s of log).
MIN_BYTES = 600_000


def start_recording(
    tmp_path: Path, args: tuple[str, ...] = PLAN_ARGS, min_bytes: int = MIN_BYTES
) -> tuple[subprocess.Popen[bytes], Path]:
    out = tmp_path / "run.mcap"
    proc = subprocess.Popen(
        [sys.executable, "-m", "trials", "record", *args, "-o", str(out)],
        cwd=tmp_path,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    deadline = time.monotonic() + 60
    while not (out.exists() and out.stat().st_size >= min_bytes):
        if proc.poll() is not None:
            raise AssertionError(f"recorder ended early: {proc.communicate()}")
        if time.monotonic() > deadline:
            proc.kill()
            raise AssertionError("recorder wrote too little within 60 s")
        time.sleep(0.005)
    return proc, out


def complete_chunk_messages(data: bytes) -> int:
    """Messages in the chunks wholly on disk, counted with mcap's streaming reader."""
    messages = 0
    try:
        for record in StreamReader(io.BytesIO(data), emit_chunks=True).records:
            if isinstance(record, Chunk):
                messages += _messages_in(record)
    except (McapError, struct.error):  # the torn record at the end
        pass
    return messages


def _messages_in(chunk: Chunk) -> int:
    raw = io.BytesIO(zstandard.decompress(chunk.data, chunk.uncompressed_size))
    count = 0
    with contextlib.suppress(EndOfFile):  # a chunk's records end without a footer
        for record in StreamReader(raw, skip_magic=True).records:
            count += isinstance(record, Message)
    return count


def simulated_prefix(ticks: int) -> np.ndarray:
    plan = load_plan("paper-fig2", ["duration_s=600"])
    parts, have = [], 0
    for block in SimSource(plan).blocks():
        parts.append(block.state)
        have += len(block.state)
        if have >= ticks:
            break
    return np.concatenate(parts)[:ticks]


def test_sigkill_leaves_a_file_the_loader_recovers_up_to_the_last_flush(tmp_path: Path) -> None:
    proc, out = start_recording(tmp_path)
    proc.send_signal(signal.SIGKILL)
    proc.communicate(timeout=30)
    assert proc.returncode == -signal.SIGKILL
    data = out.read_bytes()
    with out.open("rb") as f, pytest.raises(McapError):  # no footer, no summary
        make_reader(f).get_summary()
    on_disk = complete_chunk_messages(data)
    log = load(out)
    assert not log.quality.finished and log.quality.warnings
    n = len(log.state)
    # Every message of every closed chunk comes back: state and plant in equal numbers
    # (interleaved in time order; a chunk closed on size may part one tick's pair).
    assert log.plant is not None and abs(len(log.plant) - n) <= 1
    assert n + len(log.plant) + len(log.nozzles or ()) + len(log.events) == on_disk
    assert n >= 2000
    np.testing.assert_array_equal(log.state["tick"], np.arange(n))
    expected = simulated_prefix(n)
    np.testing.assert_array_equal(log.state.time_ns, expected["time_ns"])
    for name in STATE_FIELDS:
        np.testing.assert_array_equal(log.state[name], expected[name])


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_sigint_and_sigterm_leave_a_finished_file(tmp_path: Path, signum: int) -> None:
    proc, out = start_recording(tmp_path)
    proc.send_signal(signum)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    name = signal.Signals(signum).name
    assert f"stopped by {name}" in stdout.decode()
    assert b"Traceback" not in stderr
    with out.open("rb") as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics is not None
    log = load(out)
    assert log.quality.finished
    n = len(log.state)
    assert 2000 <= n < 600_000
    np.testing.assert_array_equal(log.state["tick"], np.arange(n))
    assert summary.statistics.message_count == n + len(log.plant or ()) + len(
        log.nozzles or ()
    ) + len(log.events)


@pytest.mark.skipif(importlib.util.find_spec("recorder.can") is None, reason="no CAN part")
def test_sigint_stops_a_bus_recording_with_the_bus_s_last_words(tmp_path: Path) -> None:
    args = ("--source", "can", "--interface", "virtual", "--emulate", *PLAN_ARGS)
    proc, out = start_recording(tmp_path, args, min_bytes=20_000)  # real time: ~0.2 s in
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=30)
    assert proc.returncode == 0, stderr
    assert "stopped by SIGINT" in stdout.decode()
    with out.open("rb") as f:
        reader = make_reader(f)
        assert reader.get_summary() is not None
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["trial"]["source"] == "can"
    assert meta[END_METADATA_NAME]["ended_by"] == "SIGINT"
    log = load(out)
    assert log.quality.finished and len(log.state) > 0
    assert any(e.kind == "bus" for e in log.events)  # the bus summary, written at the stop
