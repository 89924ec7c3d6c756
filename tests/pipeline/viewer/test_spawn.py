"""The commands that show a recording open a real Rerun viewer.

A viewer runs here under Xvfb on Mesa's software Vulkan driver (Debian's ``xvfb`` and
``mesa-vulkan-drivers``; ``.ci/run`` installs them). Xvfb runs without its Composite
extension: with it, the server redirects the viewer's 32-bit window off screen and,
with no compositor, a screenshot of the display is black. Each test that meets a viewer
runs ``trial`` as a real process (the refusals before any viewer starts run in-process)
on a port of its own (never Rerun's 9876, which another viewer on the machine may
hold), waits for it to exit (its pipes closing proves the viewer left them
alone), then asks the viewer itself, through Rerun's viewer-control service
(``rerun.experimental.ViewerClient``), what recordings it holds: their timelines reach
the log's last sample, their entities and views are the project's. Every viewer the
tests start is killed by its process group.
"""

from __future__ import annotations

import contextlib
import os
import select
import shutil
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
from rerun.experimental import Recording, ViewerClient, ViewerState

from pipeline.loader import load
from pipeline.viewer import TIME_VIEWS
from pipeline.viewer._spawn import viewer_executable, viewer_url
from tests.support.cli import invoke
from tests.support.paths import ROOT
from tests.support.processes import finish, free_port
from trials.errors import TrialError

SAMPLE = ROOT / "sample_logs" / "paper-fig2.mcap"
#: Generous: two cores shared with other work, a software renderer, an analysis.
COMMAND_TIMEOUT_S = 600.0
VIEWER_TIMEOUT_S = 180.0


def _viewer_groups(port: int) -> set[int]:
    """Process groups of the live ``rerun`` processes serving ``port`` (the shim and the
    binary share one)."""
    groups: set[int] = set()
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            args = (entry / "cmdline").read_bytes().split(b"\0")
            state = (entry / "stat").read_text().rsplit(")", 1)[1].split()[0]
            if state != "Z" and f"--port={port}".encode() in args and b"rerun" in args[0]:
                groups.add(os.getpgid(int(entry.name)))
        except (OSError, IndexError):
            continue  # gone meanwhile
    return groups


def _kill_viewers(port: int) -> None:
    for group in _viewer_groups(port):
        if group != os.getpgid(0):  # never our own
            with contextlib.suppress(ProcessLookupError):  # gone meanwhile
                os.killpg(group, signal.SIGKILL)
    _wait_for(lambda: not _viewer_groups(port), "the viewers to exit", timeout_s=60.0)


def _wait_for(condition: Callable[[], object], what: str, *, timeout_s: float) -> None:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            pytest.fail(f"timed out waiting for {what}")
        time.sleep(0.1)


@pytest.fixture(scope="module")
def display() -> Iterator[str]:
    """A private X display (Xvfb picks a free number and tells it on a pipe)."""
    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        pytest.skip("Xvfb is not installed (apt-get install xvfb mesa-vulkan-drivers)")
    read_fd, write_fd = os.pipe()
    proc = subprocess.Popen(
        [xvfb, "-displayfd", str(write_fd), "-screen", "0", "1600x1000x24",
         "-nolisten", "tcp", "-extension", "Composite"],
        pass_fds=(write_fd,), stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL, start_new_session=True,
    )  # fmt: skip
    os.close(write_fd)
    try:
        number = b""
        while not number.endswith(b"\n"):
            ready, _, _ = select.select([read_fd], [], [], VIEWER_TIMEOUT_S)
            if not ready or not (chunk := os.read(read_fd, 16)):
                pytest.fail(f"Xvfb did not start (exit code {proc.poll()})")
            number += chunk
        yield f":{number.decode().strip()}"
    finally:
        os.close(read_fd)
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


@pytest.fixture
def port() -> Iterator[int]:
    """A port for this test's viewer; every viewer on it is killed afterwards."""
    chosen = free_port()
    try:
        yield chosen
    finally:
        _kill_viewers(chosen)


def _env(display: str | None) -> dict[str, str]:
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    env["PYTHONPATH"] = str(ROOT)
    if display is not None:
        env["DISPLAY"] = display
    return env


def _trial(*args: str, display: str | None) -> tuple[int, str, str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "trials", *args],
        cwd=ROOT, env=_env(display), text=True,
        stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
    )  # fmt: skip
    out, err = finish(proc, COMMAND_TIMEOUT_S)
    return proc.returncode, out, err


@pytest.fixture
def own_viewer(display: str, port: int) -> Iterator[subprocess.Popen[bytes]]:
    """``rerun --port N`` of our own, once its viewer-control service answers."""
    proc = subprocess.Popen(
        # RERUN_APP_ONLY: no analytics greeting (as rr.spawn; it breaks `import rerun`).
        [viewer_executable(), f"--port={port}"], env=_env(display) | {"RERUN_APP_ONLY": "true"},
        stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
        start_new_session=True,
    )  # fmt: skip
    _wait_for(lambda: proc.poll() is not None or _state(port) is not None,
              "our viewer to answer", timeout_s=VIEWER_TIMEOUT_S)  # fmt: skip
    try:
        assert proc.poll() is None, "the viewer exited at start"
        yield proc
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()


def _state(port: int) -> ViewerState | None:
    try:
        return ViewerClient(viewer_url(port)).get_state()
    except (OSError, RuntimeError):
        return None


def _ends_ns(recording: Recording) -> dict[str, int | None]:
    return {t.name: t.end for t in recording.timelines}


def _holding(port: int, *, trial_end_ns: int, count: int = 1) -> list[Recording]:
    """The viewer's recordings once ``count`` of them reach ``trial_end_ns`` on trial_time
    (the log's last sample)."""
    found: list[Recording] = []

    def arrived() -> bool:
        nonlocal found
        state = _state(port)
        recs = [] if state is None else state.recordings
        # the log's last sample, or past it: a marker may sit at the log's end, one period on
        found = [r for r in recs if (_ends_ns(r).get("trial_time") or -1) >= trial_end_ns]
        return len(found) >= count

    _wait_for(arrived, f"{count} recording(s) in the viewer", timeout_s=VIEWER_TIMEOUT_S)
    return found


def _entities(port: int, recording: Recording) -> set[str]:
    schema = ViewerClient(viewer_url(port)).get_recording_schema(
        recording.store_id, paths_only=True
    )
    return {e.entity_path for e in schema.entities}


def _last_ns(path: Path) -> int:
    log = load(path)
    return int(log.state.time_ns[-1]) - log.start_ns


def test_view_starts_a_viewer_that_holds_the_recording(display: str, port: int) -> None:
    code, _, err = _trial("view", str(SAMPLE), "--viewer-port", str(port), display=display)
    assert code == 0, err
    assert len(_viewer_groups(port)) == 1  # one viewer, left running for the user
    (rec,) = _holding(port, trial_end_ns=_last_ns(SAMPLE))
    assert rec.store_id.startswith("Recording:trial:")
    assert {"/sprayer/state", "/sprayer/plant", "/report", "/findings/steps"} <= _entities(
        port, rec
    )
    views = {v.name for v in ViewerClient(viewer_url(port)).get_state().views}
    assert {v.name for v in TIME_VIEWS} | {"Findings", "Report"} <= views  # our blueprint


def test_a_viewer_already_on_the_port_is_used(
    display: str, port: int, own_viewer: subprocess.Popen[bytes]
) -> None:
    code, _, err = _trial(
        "analyse", str(SAMPLE), "--view", "--viewer-port", str(port), display=display
    )
    assert code == 0, err
    assert _viewer_groups(port) == {own_viewer.pid}  # no second viewer was started
    (rec,) = _holding(port, trial_end_ns=_last_ns(SAMPLE))
    assert "/pump/spectrogram_db" in _entities(port, rec)


def test_replay_plays_into_a_viewer_it_starts(display: str, port: int) -> None:
    code, out, err = _trial(
        "replay", str(SAMPLE), "--speed", "200", "--viewer-port", str(port), display=display
    )
    assert code == 0, err
    assert out.startswith("replayed 29.999 s of log")
    (rec,) = _holding(port, trial_end_ns=_last_ns(SAMPLE))
    assert {"/sprayer/state", "/sprayer/plant", "/events"} <= _entities(port, rec)


def test_record_view_streams_the_whole_recording_live(
    display: str, port: int, tmp_path: Path
) -> None:
    out = tmp_path / "live.mcap"
    args = ("record", "--plan", "paper-fig2", "--duration", "1", "-o", str(out), "--view")
    code, _, err = _trial(*args, "--viewer-port", str(port), display=display)
    assert code == 0, err
    assert "live view" not in err  # not dropped: every block reached the viewer
    (rec,) = _holding(port, trial_end_ns=_last_ns(out))
    assert "/sprayer/state" in _entities(port, rec)


COMMANDS = {
    "view": ("view", str(SAMPLE)),
    "analyse --view": ("analyse", str(SAMPLE), "--view"),
    "replay": ("replay", str(SAMPLE), "--speed", "1000"),
    "record --view": ("record", "--plan", "paper-fig2", "--duration", "1", "--view"),
}


def _in_process(
    *args: str, display: str | None, monkeypatch: pytest.MonkeyPatch
) -> tuple[int, str, str]:
    """``trial ARGS`` in-process, for the refusals that come before any viewer starts
    (what the command checks is the subject; a process would only add its imports)."""
    for name in ("DISPLAY", "WAYLAND_DISPLAY"):
        monkeypatch.delenv(name, raising=False)
    if display is not None:
        monkeypatch.setenv("DISPLAY", display)
    return invoke(*args)


@pytest.mark.parametrize("name", COMMANDS)
def test_no_display_is_one_line_and_exit_2(
    name: str, port: int, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out = tmp_path / "never.mcap"
    extra = ("-o", str(out)) if name.startswith("record") else ()
    args = (*COMMANDS[name], *extra, "--viewer-port", str(port))
    code, stdout, err = _in_process(*args, display=None, monkeypatch=monkeypatch)
    assert code == 2
    assert err.count("\n") == 1 and "no display to open the Rerun viewer on" in err, err
    assert stdout == ""  # refused before the log was analysed or recorded
    assert not out.exists()
    assert not _viewer_groups(port)


def test_a_viewer_that_dies_at_start_is_its_own_error_line(port: int, tmp_path: Path) -> None:
    dead = f":{free_port()}"  # a display number no X server has
    code, _, err = _trial("replay", str(SAMPLE), "--viewer-port", str(port), display=dead)
    assert code == 2
    assert err.startswith("error: the Rerun viewer did not start: ") and err.count("\n") == 1
    assert "X server" in err, err  # the viewer's own reason, not a gRPC timeout


def test_a_port_held_by_another_program_is_refused(
    port: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    args = ("view", str(SAMPLE), "--viewer-port", str(port))
    with socket.create_server(("127.0.0.1", port)):  # listens, never answers
        code, _, err = _in_process(*args, display=":0", monkeypatch=monkeypatch)
    assert code == 2
    assert "is taken by something that is not a Rerun viewer" in err and err.count("\n") == 1


def test_no_rerun_binary_is_one_clear_error(tmp_path: Path) -> None:
    with pytest.raises(TrialError, match="no `rerun` binary") as caught:
        viewer_executable(python=str(tmp_path / "python"), search_path=str(tmp_path))
    assert "\n" not in str(caught.value)
