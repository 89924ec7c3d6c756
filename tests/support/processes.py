"""Helpers for tests that run ``trial`` and the emulated adapters as real processes."""

from __future__ import annotations

import shutil
import socket
import subprocess
import sys
from pathlib import Path


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listened on a moment ago."""
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return int(sock.getsockname()[1])


def finish(proc: subprocess.Popen[str], timeout: float) -> tuple[str, str]:
    """Its (stdout, stderr) once it exits; killed if it has not within ``timeout`` s."""
    try:
        return proc.communicate(timeout=timeout)
    finally:
        if proc.poll() is None:
            proc.kill()
            # communicate, not wait: it closes the pipes too, whose file objects a timed-out
            # test left open; their ResourceWarning, raised where the garbage collector
            # ran, failed an unrelated later test
            proc.communicate()


def trial_argv(*args: str) -> list[str]:
    """``python -m trials ARGS`` as a process's command line (this interpreter)."""
    return [sys.executable, "-m", "trials", *args]


def batch_of_copies(
    log: Path, tmp_path: Path, copies: int, *engine: str
) -> tuple[Path, Path, list[str]]:
    """``copies`` copies of ``log`` in ``tmp_path/logs`` (distinct logs to a store: their
    path is the key) and the command line of a ``trial batch`` over them into
    ``tmp_path/store`` with ``engine`` (``--workers N`` or ``--dask ADDRESS``), one
    fragment a log: (the logs' folder, the store, the command)."""
    logs = tmp_path / "logs"
    logs.mkdir()
    for i in range(copies):
        shutil.copy(log, logs / f"run{i:02d}.mcap")
    store = tmp_path / "store"
    cmd = trial_argv("batch", str(logs), "--store", str(store), *engine, "--flush-every", "1")
    return logs, store, cmd


def emulated_can_recording(duration_s: str, out: Path) -> list[str]:
    """The words of ``trial record --source can --emulate`` of paper-fig2 for
    ``duration_s`` on python-can's virtual bus (channel "": one of its own) into ``out``."""
    return [
        "record", "--source", "can", "--emulate", "--plan", "paper-fig2",
        "--duration", duration_s, "--interface", "virtual", "--channel", "", "-o", str(out),
    ]  # fmt: skip


def run_trial(*args: str, cwd: Path, timeout_s: float = 300.0) -> subprocess.CompletedProcess[str]:
    """``python -m trials ARGS`` in ``cwd``, run to its end; its output captured."""
    return subprocess.run(
        trial_argv(*args),
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=timeout_s,
    )


def one_error_line(res: subprocess.CompletedProcess[str], code: int, *parts: str) -> str:
    """The one ``error:`` line of a command that failed with ``code``, holding ``parts``."""
    lines = res.stderr.strip().splitlines()
    assert res.returncode == code, res.stderr
    assert len(lines) == 1 and lines[0].startswith("error: "), res.stderr
    for part in parts:
        assert part in lines[0], lines[0]
    return lines[0]
