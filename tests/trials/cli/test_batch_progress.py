"""``trial batch``'s progress bar: on stderr when stderr is a terminal (a real pty), and
its figures whole on an 80-column line whatever the engine's label."""

from __future__ import annotations

import fcntl
import io
import os
import pty
import struct
import subprocess
import sys
import termios
import time
from pathlib import Path

from rich.console import Console

from tests.support import simulated as C
from trials.cli.campaign import _Bar


def _read_all(fd: int, proc: subprocess.Popen[bytes], timeout_s: float = 300) -> bytes:
    """Everything written to the pty's master until the process exits and the pty is
    drained (EIO once the child's side is closed)."""
    out = b""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            chunk = os.read(fd, 65536)
        except OSError:  # the slave side is closed: the process is gone
            break
        if not chunk:
            break
        out += chunk
    proc.wait(timeout=60)
    return out


def test_the_bar_is_on_stderr_when_stdout_is_not_a_terminal(tmp_path: Path) -> None:
    """It was drawn on stdout (rich's default console): with stdout redirected to a file
    the bar did not show on the terminal at all, and the file got a stray newline."""
    logs = tmp_path / "logs"
    C.record_short(logs / "a.mcap")
    C.record_short(logs / "b.mcap", controller__E=5)
    master, slave = pty.openpty()
    fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 24, 80, 0, 0))
    cmd = [sys.executable, "-m", "trials", "batch", str(logs), "--store", str(tmp_path / "s")]
    proc = subprocess.Popen(
        [*cmd, "--workers", "1"],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=slave,
        env=os.environ.copy(),
    )
    os.close(slave)
    try:
        seen = _read_all(master, proc).decode("utf-8", "replace")
    finally:
        os.close(master)
    assert proc.stdout is not None
    with proc.stdout:
        assert proc.stdout.read() == b""
    assert proc.returncode == 0, seen
    assert "2/2" in seen and "logs/s" in seen, seen
    assert "batch: 2 logs, 2 analysed" in seen


def test_a_long_label_leaves_the_figures_whole_on_80_columns() -> None:
    buf = io.StringIO()
    console = Console(file=buf, width=80, force_terminal=True, color_system=None)
    label = "batch (dask tcp://scheduler.farm.example.org:8786, 64 worker threads)"
    bar = _Bar(label, console=console)
    with bar as update:
        update(120, 650)
        bar._progress.refresh()
    frames = [f for f in buf.getvalue().replace("\r", "\n").split("\n") if "logs/s" in f]
    assert frames, buf.getvalue()
    last = frames[-1]
    assert "120/650 logs" in last and "logs/s" in last and "…" in last, last
    assert "-:--:--" in last or "0:" in last, last  # the time left, whole
    assert console.measure(last).maximum <= 80
