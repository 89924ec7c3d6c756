"""Across processes on a bus that stamps frames in the kernel: python-can's
``udp_multicast`` interface (UDP multicast on this host, ``SO_TIMESTAMPNS`` receive
stamps, as SocketCAN stamps CAN frames). The emulator and the recorder, then the replayer
and the recorder, are separate ``trial`` processes. The tests assert what arrives (every
tick, the same frames in the same order); how close to its recorded time each frame
arrives is measured by ``bench/bench_can.py`` on this bus (``bench/README.md``)."""

from __future__ import annotations

import json
import os
import random
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest

from pipeline.loader import load, load_topic
from pipeline.log import frames_from_series
from tests.support.processes import finish

pytestmark = pytest.mark.slow

_LISTENING = "listening on "


def _bus_env() -> dict[str, str]:
    """A port of this test's own: a socket bound to a port gets every group's datagrams
    to it, so two runs on one machine must not share one."""
    config = {"port": random.randrange(20000, 60000)}
    return dict(os.environ, CAN_CONFIG=json.dumps(config))


def _group() -> str:
    return f"239.255.{random.randrange(1, 255)}.{random.randrange(1, 255)}"


def _trial(*args: str, env: dict[str, str]) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "trials", *args],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=env,
    )


def _listening_recorder(out: Path, group: str, env: dict[str, str]) -> subprocess.Popen[str]:
    """``trial record --source can`` on the group, once it says it is reading the bus."""
    rec = _trial(
        "record", "--source", "can", "--interface", "udp_multicast", "--channel", group,
        "-o", str(out), env=env,
    )  # fmt: skip
    assert rec.stderr is not None
    first = rec.stderr.readline()  # the recorder prints nothing to stderr before this line
    if not first.startswith(_LISTENING):
        rec.kill()
        _, rest = rec.communicate()
        pytest.fail(f"the recorder did not start listening: {first}{rest}")
    return rec


def _record_while(
    out: Path, group: str, env: dict[str, str], *sender: str
) -> tuple[tuple[str, str], tuple[str, str]]:
    """Record ``out`` while ``trial *sender`` sends on the group; (stdout, stderr) of each."""
    with _listening_recorder(out, group, env) as rec:
        assert rec.stdout is not None and rec.stderr is not None
        # The rest of the recorder's output is read meanwhile, so it never blocks on it.
        held: dict[str, str] = {}
        drains = [
            threading.Thread(target=lambda k=k, f=f: held.update({k: f.read()}))
            for k, f in (("out", rec.stdout), ("err", rec.stderr))
        ]
        for d in drains:
            d.start()
        try:
            send = _trial(*sender, "--interface", "udp_multicast", "--channel", group, env=env)
            sent = finish(send, 60)
            assert send.returncode == 0, sent
            rec.wait(30)
        finally:
            if rec.poll() is None:
                rec.kill()
            for d in drains:
                d.join(10)
        assert rec.returncode == 0, held.get("err")
    return sent, (held.get("out", ""), held.get("err", ""))


def test_emulate_record_replay_record_across_processes_keeps_every_frame_in_order(
    tmp_path: Path,
) -> None:
    env, group = _bus_env(), _group()
    first, again = tmp_path / "first.mcap", tmp_path / "again.mcap"
    # 1 s of rig (1000 ticks, 2000-odd frames): every tick and frame is checked, and each
    # of the two runs is paced in real time
    _record_while(first, group, env, "emulate", "--plan", "paper-fig2", "--duration", "1")
    log = load(first)
    assert log.state["tick"].tolist() == list(range(1000))  # nothing lost, in order
    assert log.metadata.get("controller") not in (None, "", "unknown")  # the announcement came
    summary = next(e.detail for e in log.events if e.detail.startswith("summary:"))
    assert "lost_ticks=0" in summary and "malformed_frames=0" in summary

    (replay_out, _), _ = _record_while(again, group, env, "replay", str(first), "--to", "can")
    original = list(frames_from_series(load_topic(first, "/can/frames")))
    played = list(frames_from_series(load_topic(again, "/can/frames")))

    def key(f: Any) -> tuple[Any, ...]:
        return (f.arbitration_id, f.is_extended_id, f.is_remote_frame, f.dlc, f.data)

    assert [key(f) for f in played] == [key(f) for f in original]  # same frames, same order
    assert f"replayed {len(original)} frames" in replay_out, replay_out
    assert load(again).state["tick"].tolist() == list(range(1000))


def test_a_bad_multicast_group_is_one_line_and_exit_2(tmp_path: Path) -> None:
    out = tmp_path / "never.mcap"
    rec = _trial(
        "record", "--source", "can", "--interface", "udp_multicast", "--channel", "can0",
        "-o", str(out), env=_bus_env(),
    )  # fmt: skip
    _, stderr = finish(rec, 60)
    assert rec.returncode == 2
    lines = stderr.strip().splitlines()
    assert len(lines) == 1, stderr  # nothing from python-can about the half-built bus
    assert lines[0].startswith("error: cannot open CAN udp_multicast channel can0: "), stderr
    assert not out.exists()
