"""An slcan (LAWICEL) CAN adapter emulated on a pseudo-terminal, with the rig behind it.

``python -m recorder.can.slcan_device --plan paper-fig2`` opens a pty, prints the slave
path (``/dev/pts/N``) on the first line of stdout, and behaves as a USB-serial slcan
adapter there: any slcan host (python-can's ``slcan`` interface, ``slcand``) opens that
path as a serial port. Once the host sends ``O`` (open), the emulated rig plays the plan
onto the adapter's CAN side in real time, optionally with background traffic at
``--background-fps`` frames/s on ids the rig does not use. Frames the host transmits are
counted (and logged with ``--echo``).

The adapter buffers at most ``--queue-frames`` frames towards the host, as a real one
does; what overflows is dropped and counted. On exit it prints one JSON line of counters.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import random
import re
import select
import sys
import threading
import time
import tty
from collections.abc import Callable
from typing import Any, Final

import can

__all__ = ["SlcanDevice", "format_frame", "main"]

_FRAME_CMD: Final = re.compile(r"^([tTrR])([0-9A-Fa-f]+)$")


def format_frame(msg: can.Message) -> bytes:
    """One frame as an slcan line (``t``/``T``/``r``/``R``), terminated by CR."""
    if msg.is_remote_frame:
        head = f"R{msg.arbitration_id:08X}" if msg.is_extended_id else f"r{msg.arbitration_id:03X}"
        return f"{head}{msg.dlc:d}\r".encode()
    head = f"T{msg.arbitration_id:08X}" if msg.is_extended_id else f"t{msg.arbitration_id:03X}"
    return f"{head}{msg.dlc:d}{bytes(msg.data).hex().upper()}\r".encode()


def _parse_frame(line: str) -> can.Message | None:
    m = _FRAME_CMD.match(line)
    if m is None:
        return None
    kind, rest = m.groups()
    ext = kind in "TR"
    id_len = 8 if ext else 3
    if len(rest) < id_len + 1:
        return None
    arb, dlc = int(rest[:id_len], 16), int(rest[id_len], 16)
    if dlc > 8:
        return None
    data = b"" if kind in "rR" else bytes.fromhex(rest[id_len + 1 : id_len + 1 + 2 * dlc])
    if kind in "tT" and len(data) != dlc:
        return None
    return can.Message(
        arbitration_id=arb,
        is_extended_id=ext,
        is_remote_frame=kind in "rR",
        dlc=dlc,
        data=data,
    )


class SlcanDevice:
    """The adapter: host side on a pty master fd, CAN side as a python-can bus object."""

    def __init__(
        self,
        master_fd: int,
        *,
        queue_frames: int = 4096,
        on_host_frame: Callable[[can.Message], None] | None = None,
    ) -> None:
        self.fd = master_fd
        self.on_host_frame = on_host_frame
        self.was_opened = threading.Event()
        self.queue_frames = queue_frames
        self.to_host: collections.deque[bytes] = collections.deque()
        self.replies: collections.deque[bytes] = collections.deque()
        self.from_host: list[can.Message] = []
        self.is_open = threading.Event()
        self.closed_by_host = threading.Event()
        self.stop = threading.Event()
        self.counters = {
            "to_host": 0,
            "dropped": 0,
            "from_host": 0,
            "bad_commands": 0,
            "replies_dropped": 0,
        }
        self._wake = threading.Event()
        self._lock = threading.Lock()
        self.bus = _CanSide([self])

    # CAN side → host ------------------------------------------------------------------
    def enqueue(self, msg: can.Message) -> None:
        if not self.is_open.is_set():
            return  # a closed adapter is off the bus
        with self._lock:
            if len(self.to_host) >= self.queue_frames:
                self.counters["dropped"] += 1
                return
            self.to_host.append(format_frame(msg))
        self._wake.set()

    def _writer(self) -> None:
        # The only thread writing the master fd: a host that does not read blocks this
        # thread alone, never the command reader (the frames then pile up and overflow).
        while not self.stop.is_set():
            self._wake.wait(0.05)
            self._wake.clear()
            with self._lock:
                replies, lines = list(self.replies), list(self.to_host)
                self.replies.clear()
                self.to_host.clear()
            if not lines and not replies:
                continue
            data = b"".join(replies) + b"".join(lines)
            try:
                while data:
                    n = os.write(self.fd, data)
                    data = data[n:]
            except OSError:
                return  # host side gone
            self.counters["to_host"] += len(lines)

    # host → adapter -------------------------------------------------------------------
    def _reply(self, data: bytes) -> None:
        with self._lock:
            if len(self.replies) >= self.queue_frames:
                self.counters["replies_dropped"] += 1
                return
            self.replies.append(data)
        self._wake.set()

    def _command(self, line: str) -> None:
        if not line:
            return
        c = line[0]
        if c in "OL":
            self.is_open.set()
            self.was_opened.set()
            self._reply(b"\r")
        elif c == "C":
            if self.is_open.is_set():
                self.closed_by_host.set()
            self.is_open.clear()
            self._reply(b"\r")
        elif c in "SsZMmXWQ" or c == "Y":
            self._reply(b"\r")
        elif c == "V":
            self._reply(b"V1013\r")
        elif c == "N":
            self._reply(b"NTRL1\r")
        elif c == "F":
            self._reply(b"F00\r")
        elif c in "tTrR":
            msg = _parse_frame(line)
            if msg is None or not self.is_open.is_set():
                self.counters["bad_commands"] += 1
                self._reply(b"\a")
                return
            self.counters["from_host"] += 1
            msg.timestamp = time.time()
            if self.on_host_frame is not None:
                self.on_host_frame(msg)
            else:
                self.from_host.append(msg)
            self._reply(b"z\r" if c in "tr" else b"Z\r")
        else:
            self.counters["bad_commands"] += 1
            self._reply(b"\a")

    def _reader(self) -> None:
        buf = b""
        while not self.stop.is_set():
            ready, _, _ = select.select([self.fd], [], [], 0.05)
            if not ready:
                continue
            try:
                chunk = os.read(self.fd, 65536)
            except OSError:
                return
            if not chunk:
                return
            buf += chunk
            *lines, buf = buf.split(b"\r")
            for raw in lines:
                self._command(raw.decode("ascii", errors="replace").strip())

    def start(self) -> list[threading.Thread]:
        threads = [
            threading.Thread(target=self._reader, name="slcan-rx", daemon=True),
            threading.Thread(target=self._writer, name="slcan-tx", daemon=True),
        ]
        for th in threads:
            th.start()
        return threads


class _CanSide(can.BusABC):
    """The adapters' CAN side as a bus: what is sent here goes to every host."""

    def __init__(self, devices: list[SlcanDevice]) -> None:
        self._devices = devices
        super().__init__(channel="slcan-device")

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        for device in self._devices:
            device.enqueue(msg)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        time.sleep(timeout or 0)
        return None, False


def _background(
    bus: _CanSide, fps: float, stop: threading.Event, counters: dict[str, int], rig_ids: set[int]
) -> None:
    """Frames on ids the rig does not use, ``fps`` a second, sent in 1 ms batches."""
    rng = random.Random(7)
    ids = [i for i in range(0x300, 0x7FF) if i not in rig_ids][:64]
    t0 = time.monotonic()
    sent = 0
    while not stop.is_set():
        due = int((time.monotonic() - t0) * fps)
        while sent < due:
            dlc = rng.randint(0, 8)
            bus.send(
                can.Message(
                    arbitration_id=rng.choice(ids),
                    is_extended_id=False,
                    dlc=dlc,
                    data=rng.randbytes(dlc),
                )
            )
            sent += 1
        time.sleep(0.001)
    counters["background_sent"] = sent


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m recorder.can.slcan_device", description=__doc__)
    ap.add_argument("--plan", default="paper-fig2", help="'none': no rig, only the adapters")
    ap.add_argument(
        "--ports",
        type=int,
        default=1,
        help="adapters on one emulated bus, one pty each (paths one a line)",
    )
    ap.add_argument(
        "--run-timeout",
        type=float,
        default=600.0,
        help="without a rig: s to wait for every host to open and close",
    )
    ap.add_argument("--set", action="append", default=[], dest="overrides")
    ap.add_argument("--duration", type=float, default=None)
    ap.add_argument("--speed", type=float, default=1.0)
    ap.add_argument("--background-fps", type=float, default=0.0)
    ap.add_argument("--queue-frames", type=int, default=4096)
    ap.add_argument("--open-timeout", type=float, default=30.0)
    ap.add_argument(
        "--linger",
        type=float,
        default=5.0,
        help="s to wait after the trial for the host to close the adapter",
    )
    args = ap.parse_args(argv)

    from recorder.can.codec import RigCodec
    from recorder.can.emulator import run_emulation
    from recorder.sim import SimSource
    from trials.errors import TrialError
    from trials.plans import load_plan

    try:
        plan = None
        if args.plan != "none":
            overrides = list(args.overrides)
            if args.duration is not None:
                overrides.append(f"duration_s={args.duration}")
            plan = load_plan(args.plan, overrides)
        codec = RigCodec()
    except TrialError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.ports < 1:
        print("error: --ports must be >= 1", file=sys.stderr)
        return 2
    devices: list[SlcanDevice] = []
    fds: list[int] = []

    def bridge(sender: int) -> Callable[[can.Message], None]:
        def forward(msg: can.Message) -> None:
            for k, other in enumerate(devices):
                if k != sender:
                    other.enqueue(msg)

        return forward

    for k in range(args.ports):
        master, slave = os.openpty()
        tty.setraw(slave)  # no echo, no CR→LF mapping before the host configures the port
        fds += [master, slave]
        devices.append(SlcanDevice(master, queue_frames=args.queue_frames, on_host_frame=bridge(k)))
        print(os.ttyname(slave), flush=True)
    bus = _CanSide(devices)
    threads = [th for d in devices for th in d.start()]
    result: dict[str, Any] = {}
    stop_bg = threading.Event()
    try:
        if plan is None:
            end = time.monotonic() + args.run_timeout
            while time.monotonic() < end and not all(
                d.was_opened.is_set() and not d.is_open.is_set() for d in devices
            ):
                time.sleep(0.05)
        else:
            if not devices[0].is_open.wait(args.open_timeout):
                print("error: no slcan host opened the adapter", file=sys.stderr)
                return 3
            bg = None
            if args.background_fps > 0:
                bg = threading.Thread(
                    target=_background,
                    args=(bus, args.background_fps, stop_bg, result, set(codec.by_id)),
                    daemon=True,
                )
                bg.start()
            summary = run_emulation(SimSource(plan), bus, codec=codec, speed=args.speed)
            stop_bg.set()
            if bg is not None:
                bg.join()
            result.update(
                rig_frames_sent=summary.frames_sent,
                ticks=summary.ticks,
                max_late_s=summary.max_late_s,
            )
            devices[0].closed_by_host.wait(args.linger)
            time.sleep(0.2)
    except KeyboardInterrupt:
        result["interrupted"] = True
    finally:
        stop_bg.set()
        for d in devices:
            d.stop.set()
        for th in threads:
            th.join(timeout=1.0)
        bus.shutdown()
        for d in devices:
            d.bus.shutdown()
        for key in ("to_host", "dropped", "from_host", "bad_commands"):
            result[key] = sum(d.counters[key] for d in devices)
        result["ports"] = [d.counters for d in devices]
        print(json.dumps(result), flush=True)
        for fd in fds:
            os.close(fd)
    return 0


if __name__ == "__main__":
    sys.exit(main())
