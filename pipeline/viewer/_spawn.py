"""Starting the Rerun viewer that ``--view``, ``trial view`` and ``trial replay`` show in.

Not ``rr.spawn``, for three reasons. Called without a global recording
(this project has none: it logs through an explicit ``rr.RecordingStream``) it does
nothing but warn ``Rerun is disabled - spawn() call ignored``, which left every command
streaming to a viewer that never started. With a recording it would start the viewer,
but hand it our stdout and stderr: a detached viewer then holds a caller's pipe open
(``out=$(trial view run.mcap)`` and ``subprocess.run`` wait until the window is closed)
and writes its log lines into the terminal after the command has returned. And it
returns once the process is started, not once the viewer runs, so a viewer that dies at
start (no X server, no Vulkan adapter) showed only as a gRPC flush timing out.

So here: a viewer that already answers on the port is used (as ``rr.spawn`` would);
otherwise the ``rerun`` binary is started with Rerun's own spawn flags, in its own
session (a Ctrl-C that stops ``trial record --view`` leaves the window open), stdin and
stdout on ``/dev/null``, stderr into an unlinked temporary file, and we wait until its
viewer-control service answers (``rerun.experimental.ViewerClient.get_state``, answered
by the running UI, so the window exists), or it exits (its last line is the error), or
:data:`_START_TIMEOUT_S` passes. Where no viewer can start (no display, no binary) that
is one :class:`TrialError` before anything is done.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import IO, Final

from trials.errors import TrialError

__all__ = ["DEFAULT_VIEWER_PORT", "check_startable", "start_viewer", "viewer_url"]

#: Rerun's own default: a viewer the user started with plain ``rerun`` is found there.
DEFAULT_VIEWER_PORT: Final = 9876
#: How long a starting viewer may take to answer (software Vulkan on a busy machine).
_START_TIMEOUT_S: Final = 60.0
_POLL_S: Final = 0.05
#: An HTTP/2 client preface and an empty SETTINGS frame: any gRPC server answers with
#: its SETTINGS at once. Checked before asking as a viewer client, which waits without
#: a timeout on a listener that does not speak HTTP/2.
_H2_PREFACE: Final = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + bytes([0, 0, 0, 4, 0, 0, 0, 0, 0])
_H2_SETTINGS: Final = 4
#: Viewers we started and leave running (kept referenced: a collected ``Popen`` of a
#: running process warns).
_STARTED: list[subprocess.Popen[bytes]] = []
#: Ports where a viewer answered in this process: asking again costs up to 1.5 s when
#: its UI shares two busy cores with us, and a command asks before and after loading.
_ANSWERED: set[int] = set()


def viewer_url(port: int) -> str:
    """The gRPC URL a viewer listening on ``port`` of this machine is reached at."""
    return f"rerun+http://127.0.0.1:{port}/proxy"


def _port_answers(port: int) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=2.0):
            return True
    except OSError:
        return False


def _speaks_grpc(port: int, *, timeout_s: float = 3.0) -> bool:
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
            sock.sendall(_H2_PREFACE)
            head = b""
            while len(head) < 9:  # a frame header: length (3), type (1), flags, stream id
                if not (chunk := sock.recv(9 - len(head))):
                    return False
                head += chunk
            return head[3] == _H2_SETTINGS
    except OSError:
        return False


def _viewer_answers(port: int) -> bool:
    """Whether a Rerun viewer (not just any server) answers on ``port``."""
    from rerun.experimental import ViewerClient

    try:
        ViewerClient(viewer_url(port)).get_state()
    except (OSError, RuntimeError):  # ConnectionError: no viewer-control service there
        return False
    return True


def _existing(port: int) -> bool:
    """True when a viewer already answers on ``port``; raises when something else holds it."""
    if port in _ANSWERED:
        return True
    if not _port_answers(port):
        return False
    if _speaks_grpc(port) and _viewer_answers(port):
        _ANSWERED.add(port)
        return True
    msg = (
        f"port {port} is taken by something that is not a Rerun viewer; "
        "--viewer-port picks another, --connect URL streams to a Rerun server."
    )
    raise TrialError(msg)


def viewer_executable(*, python: str | None = None, search_path: str | None = None) -> str:
    """The ``rerun`` binary: the one beside this interpreter (a venv's, also when PATH
    lacks the venv), else the first on ``PATH``. Raises :class:`TrialError` when none."""
    beside = Path(python or sys.executable).with_name("rerun")
    if beside.is_file() and os.access(beside, os.X_OK):
        return str(beside)
    found = shutil.which("rerun", path=search_path)
    if found is None:
        msg = (
            "no Rerun viewer to start: no `rerun` binary beside "
            f"{python or sys.executable} or on PATH (pip install rerun-sdk)."
        )
        raise TrialError(msg)
    return found


def _check_display(env: dict[str, str] | os._Environ[str]) -> None:
    """On X11/Wayland systems a window needs a display; macOS and Windows always have one."""
    if sys.platform in ("darwin", "win32", "cygwin"):
        return
    if not (env.get("DISPLAY") or env.get("WAYLAND_DISPLAY")):
        msg = (
            "no display to open the Rerun viewer on (DISPLAY and WAYLAND_DISPLAY are unset); "
            "--connect URL streams to a viewer elsewhere."
        )
        raise TrialError(msg)


def check_startable(port: int = DEFAULT_VIEWER_PORT) -> None:
    """Raise :class:`TrialError` at once when :func:`start_viewer` could not succeed."""
    if _existing(port):
        return
    viewer_executable()
    _check_display(os.environ)


_ANSI: Final = re.compile(r"\x1b\[[0-9;]*m")
_SOURCE_AT: Final = re.compile(r" at \S+\.rs:\d+")  # where in Rerun's source, not why


def _last_line(log: IO[bytes]) -> str:
    """The viewer's last error line (its log is coloured even into a file)."""
    log.seek(0)
    text = _SOURCE_AT.sub("", _ANSI.sub("", log.read().decode(errors="replace")))
    lines = [ln.strip() for ln in text.splitlines() if ln.strip()]
    errors = [ln for ln in lines if ln.startswith(("Error", "error")) or " ERROR " in ln]
    return (errors or lines or [""])[-1][:300]


def start_viewer(port: int = DEFAULT_VIEWER_PORT, *, timeout_s: float = _START_TIMEOUT_S) -> str:
    """Make sure a Rerun viewer runs and answers on ``port``; return its gRPC URL.

    A viewer already there is used. Raises :class:`TrialError` when none can start (no
    display, no binary, the port held by something else), when the viewer exits before
    it answers (with its last error line) or does not answer within ``timeout_s``.
    """
    if _existing(port):
        return viewer_url(port)
    exe = viewer_executable()
    _check_display(os.environ)
    log = tempfile.TemporaryFile()  # noqa: SIM115 (the viewer keeps writing to it)
    try:
        proc = subprocess.Popen(
            # The flags rr.spawn passes; RERUN_APP_ONLY skips the analytics greeting.
            [exe, f"--port={port}", "--memory-limit=75%", "--expect-data-soon"],
            stdin=subprocess.DEVNULL,
            stdout=subprocess.DEVNULL,
            stderr=log,
            start_new_session=True,
            env={**os.environ, "RERUN_APP_ONLY": "true"},
        )
    except OSError as exc:
        log.close()
        raise TrialError(f"could not start the Rerun viewer {exe}: {exc.strerror or exc}") from None
    try:
        deadline = time.monotonic() + timeout_s
        while proc.poll() is None:
            if _port_answers(port) and _speaks_grpc(port) and _viewer_answers(port):
                _STARTED.append(proc)
                _ANSWERED.add(port)
                return viewer_url(port)
            if time.monotonic() > deadline:
                if hasattr(os, "killpg"):  # its own session: the `rerun` shim and the viewer
                    os.killpg(proc.pid, signal.SIGKILL)
                else:
                    proc.kill()
                proc.wait()
                why = f"it did not answer within {timeout_s:g} s"
                raise TrialError(f"the Rerun viewer did not start: {why}.")
            time.sleep(_POLL_S)
        if _existing(port):  # another command started one on this port at the same time
            return viewer_url(port)
        why = _last_line(log) or f"exit code {proc.returncode}"
        raise TrialError(f"the Rerun viewer did not start: {why}")
    finally:
        log.close()  # the viewer holds its own descriptor
