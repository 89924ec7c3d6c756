"""CAN path benchmark: the 1 kHz rig stream plus background traffic for 60 s across two
processes, over an slcan adapter emulated on a pseudo-terminal; frames lost and the
recorder's CPU; python-can's stock slcan reader for comparison; replay timing.

    python bench/bench_can.py [--seconds 60] [--background-fps 8000]
        [--stock-seconds 10] [--replay-seconds 10] [--only PART ...]

PART: record_over_slcan, stock_python_can_slcan_reader, emulate_in_one_process,
replay_timing_across_processes, replay_timing_udp_multicast (default: all).

Prints its figures (they go into bench/README.md, section "CAN"). Not a timed test.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the checkout: tests.support
from tests.support.processes import emulated_can_recording

PY = sys.executable


def _device(*args: str, lines: int = 1) -> tuple[subprocess.Popen[str], list[str]]:
    proc = subprocess.Popen(
        [PY, "-m", "recorder.can.slcan_device", *args], stdout=subprocess.PIPE, text=True
    )
    assert proc.stdout is not None
    return proc, [proc.stdout.readline().strip() for _ in range(lines)]


def _wait_rusage(proc: subprocess.Popen[Any]) -> tuple[int, float]:
    """Wait for ``proc``; its exit status and CPU seconds (user + system)."""
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return proc.returncode, usage.ru_utime + usage.ru_stime


def _slcan_record_command(channel: str, out: Path) -> list[str]:
    """``trial record`` from an slcan adapter at ``channel`` into ``out``."""
    return [PY, "-m", "trials", "record", "--source", "can", "--interface", "slcan",
            "--channel", channel, "-o", str(out), "--force"]  # fmt: skip


def bench_record(seconds: float, background_fps: float, out: Path) -> dict[str, Any]:
    device, (tty,) = _device(
        "--plan", "paper-fig2", "--duration", str(seconds), "--background-fps", str(background_fps)
    )
    started = time.monotonic()
    rec = subprocess.Popen(
        _slcan_record_command(tty, out),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    rc, cpu_s = _wait_rusage(rec)
    wall_s = time.monotonic() - started
    rec_out = rec.stdout.read() if rec.stdout else ""
    rec_err = rec.stderr.read() if rec.stderr else ""
    if rec.stdout:
        rec.stdout.close()
    if rec.stderr:
        rec.stderr.close()
    dev_rc, dev_cpu_s = _wait_rusage(device)
    counts = json.loads(device.stdout.read().strip().splitlines()[-1]) if device.stdout else {}
    if device.stdout:
        device.stdout.close()
    from pipeline.loader import load, load_topic

    log = load(out)
    frames = len(load_topic(out, "/can/frames"))
    return {
        "recorder_exit": rc,
        "recorder_stderr": rec_err.strip()[-300:],
        "recorder_summary": rec_out.strip(),
        "device_exit": dev_rc,
        "seconds": seconds,
        "background_fps_asked": background_fps,
        "rig_frames_sent": counts.get("rig_frames_sent"),
        "background_sent": counts.get("background_sent", 0),
        "adapter_to_host": counts.get("to_host"),
        "adapter_dropped": counts.get("dropped"),
        "frames_recorded": frames,
        "frames_lost": (counts.get("to_host", 0) + counts.get("dropped", 0)) - frames,
        "ticks": len(log.state),
        "gaps": len(log.quality.gaps),
        "recorder_cpu_s": cpu_s,
        "recorder_wall_s": wall_s,
        "recorder_cpu_pct_of_core": 100.0 * cpu_s / wall_s,
        "device_cpu_s": dev_cpu_s,
        "total_fps": (counts.get("to_host", 0)) / seconds,
    }


def bench_stock_slcan(seconds: float, background_fps: float) -> dict[str, Any]:
    """python-can's own slcanBus (byte-at-a-time reader) against the same stream."""
    import can

    device, (tty,) = _device(
        "--plan", "paper-fig2", "--duration", str(seconds), "--background-fps", str(background_fps)
    )
    bus = can.Bus(interface="slcan", channel=tty, sleep_after_open=0)
    got = 0
    cpu0 = resource.getrusage(resource.RUSAGE_SELF)
    t0 = time.monotonic()
    idle_since = time.monotonic()
    while time.monotonic() - idle_since < 3.0:
        if bus.recv(0.1) is not None:
            got += 1
            idle_since = time.monotonic()
    wall = time.monotonic() - t0 - 3.0
    cpu1 = resource.getrusage(resource.RUSAGE_SELF)
    bus.shutdown()
    device.wait(timeout=30)
    counts = json.loads(device.stdout.read().strip().splitlines()[-1]) if device.stdout else {}
    if device.stdout:
        device.stdout.close()
    sent = counts.get("rig_frames_sent", 0) + counts.get("background_sent", 0)
    cpu = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
    return {
        "sent": sent,
        "received": got,
        "adapter_dropped": counts.get("dropped"),
        "read_wall_s": wall,
        "cpu_s": cpu,
        "rx_fps": got / wall if wall > 0 else 0.0,
    }


def bench_replay(seconds: float, tmp: Path) -> dict[str, Any]:
    """Record an emulation (virtual bus), replay it from its own process through one
    emulated adapter onto a second (``--ports 2``), recorded again by ``trial record``."""
    first = tmp / "first.mcap"
    _emulated_recording(seconds, first)
    device, (port0, port1) = _device(
        "--plan", "none", "--ports", "2", "--run-timeout", str(seconds + 60), lines=2
    )
    again = tmp / "again.mcap"
    rec = subprocess.Popen(
        _slcan_record_command(port1, again),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert rec.stderr is not None
    line = rec.stderr.readline()  # the recorder waits for the first frame: no file before
    if not line.startswith("listening on"):
        rec.kill()
        raise SystemExit(f"recorder failed: {line}{rec.stderr.read()[-3000:]}")
    code = (
        "import sys, recorder.can as r; from pipeline.loader import load_topic; "
        "from pipeline.log import frames_from_series as f; "
        f"s = r.replay_frames(f(load_topic({str(first)!r}, '/can/frames')), "
        f"interface='slcan', channel={port0!r}, "
        "bus_options={'sleep_after_open': 0}); print(s.max_late_s)"
    )
    player = subprocess.run([PY, "-c", code], capture_output=True, text=True)
    if player.returncode != 0:
        raise SystemExit(f"replayer failed: {player.stderr.strip()[-3000:]}")
    rec.wait(timeout=60)
    if rec.stderr:
        rec.stderr.close()
    device.wait(timeout=30)
    if device.stdout:
        device.stdout.close()
    return {
        **_timing(first, again),
        "replayer_max_late_ms": float(player.stdout.strip()) * 1e3,
    }


def _emulated_recording(seconds: float, path: Path) -> None:
    """An emulation of paper-fig2 recorded on python-can's virtual bus, in this process."""
    import recorder.can as rcan
    from recorder.record import record
    from trials.plans import load_plan

    plan = load_plan("paper-fig2", [f"duration_s={seconds}"])
    record(rcan.open_source(interface="virtual", channel="", emulate_plan=plan), path, force=True)


def _timing(first: Path, again: Path) -> dict[str, Any]:
    """The frames of ``again`` against ``first``'s: same frames, and the timing errors
    against the median latency (``err_ms_*``) and against the least-late frame."""
    from pipeline.loader import load_topic
    from pipeline.log import frames_from_series

    a = list(frames_from_series(load_topic(first, "/can/frames")))
    b = list(frames_from_series(load_topic(again, "/can/frames")))
    same = [(f.arbitration_id, f.data) for f in a] == [(f.arbitration_id, f.data) for f in b]
    if len(a) != len(b):
        return {"frames": len(a), "frames_again": len(b), "same_frames_in_order": False}
    raw = (np.array([f.time_ns for f in b]) - np.array([f.time_ns for f in a])) / 1e6
    err = np.abs(raw - np.median(raw))
    late = raw - raw.min()
    p50, p95, p99 = np.percentile(err, [50, 95, 99])
    return {
        "frames": len(a),
        "frames_again": len(b),
        "same_frames_in_order": same,
        "err_ms_p50": p50,
        "err_ms_p95": p95,
        "err_ms_p99": p99,
        "err_ms_max": err.max(),
        "frames_over_1ms": int((err > 1.0).sum()),
        "frac_over_1ms": float((err > 1.0).mean()),
        "frames_over_1ms_after_least_late": int((late > 1.0).sum()),
    }


def bench_replay_udp(seconds: float, tmp: Path) -> dict[str, Any]:
    """The same replay between two ``trial`` processes on python-can's ``udp_multicast``
    bus, whose frames the kernel stamps on arrival (as SocketCAN does): the errors left
    are the replayer's own."""
    import random

    first, again = tmp / "udp-first.mcap", tmp / "udp-again.mcap"
    _emulated_recording(seconds, first)
    group = f"239.255.{random.randrange(1, 255)}.{random.randrange(1, 255)}"
    env = dict(os.environ, CAN_CONFIG=json.dumps({"port": random.randrange(20000, 60000)}))
    bus = ["--interface", "udp_multicast", "--channel", group]
    rec = subprocess.Popen(
        [PY, "-m", "trials", "record", "--source", "can", *bus, "-o", str(again)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=env,
    )  # fmt: skip
    assert rec.stderr is not None
    line = rec.stderr.readline()
    if not line.startswith("listening on"):
        rec.kill()
        raise SystemExit(f"recorder failed: {line}{rec.stderr.read()[-3000:]}")
    player = subprocess.run(
        [PY, "-m", "trials", "replay", str(first), "--to", "can", *bus],
        capture_output=True, text=True, env=env,
    )  # fmt: skip
    if player.returncode != 0:
        rec.kill()
        raise SystemExit(f"replayer failed: {player.stderr.strip()[-3000:]}")
    rec.stderr.read()
    rec.stderr.close()
    rec.wait(timeout=60)
    return {**_timing(first, again), "replayer": player.stdout.strip()}


def bench_inprocess(seconds: float, tmp: Path) -> dict[str, Any]:
    """``trial record --source can --emulate``: both ends in one process (virtual bus)."""
    started = time.monotonic()
    proc = subprocess.Popen(
        [PY, "-m", "trials", *emulated_can_recording(str(seconds), tmp / "inproc.mcap"), "--force"],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
    )
    rc, cpu_s = _wait_rusage(proc)
    wall = time.monotonic() - started
    for stream in (proc.stdout, proc.stderr):
        if stream:
            stream.close()
    return {"exit": rc, "cpu_s": cpu_s, "wall_s": wall, "cpu_pct_of_core": 100 * cpu_s / wall}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seconds", type=float, default=60.0)
    ap.add_argument("--background-fps", type=float, default=8000.0)
    ap.add_argument("--stock-seconds", type=float, default=10.0)
    ap.add_argument("--replay-seconds", type=float, default=10.0)
    ap.add_argument("--only", nargs="*", default=None, help="run only these parts")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as d:
        tmp = Path(d)
        print(f"load average before: {os.getloadavg()}")
        parts: dict[str, Callable[[], dict[str, Any]]] = {
            "record_over_slcan": lambda: bench_record(
                args.seconds, args.background_fps, tmp / "bench.mcap"
            ),
            "stock_python_can_slcan_reader": lambda: bench_stock_slcan(
                args.stock_seconds, args.background_fps
            ),
            "emulate_in_one_process": lambda: bench_inprocess(args.replay_seconds, tmp),
            "replay_timing_across_processes": lambda: bench_replay(args.replay_seconds, tmp),
            "replay_timing_udp_multicast": lambda: bench_replay_udp(args.replay_seconds, tmp),
        }
        unknown = sorted(set(args.only or ()) - set(parts))
        if unknown:
            raise SystemExit(f"--only: no part {unknown[0]!r}; parts: {', '.join(parts)}")
        results = {k: run() for k, run in parts.items() if args.only is None or k in args.only}
        print(f"load average after: {os.getloadavg()}")
    for name, figures in results.items():
        print(f"## {name}")
        for key, value in figures.items():
            shown = f"{value:.3f}" if isinstance(value, float) else value
            print(f"  {key}: {shown}")


if __name__ == "__main__":
    main()
