"""The feedback convention of trials/cli/_feedback.py: progress only on a terminal, a
``wrote PATH`` / ``sent to ADDRESS`` line for every output, and one way Ctrl-C ends a
command. Progress and Ctrl-C are tested on real processes whose stderr is a real
pseudo-terminal; every wait is for a line to appear, within a generous timeout."""

from __future__ import annotations

import fcntl
import os
import pty
import signal
import struct
import subprocess
import sys
import termios
import threading
import time
from pathlib import Path

import pytest
from typer.testing import CliRunner

from tests.support import written_logs as L
from tests.support.paths import ROOT, SAMPLES
from tests.support.processes import free_port
from trials.cli import app

runner = CliRunner()


class OnTerminal:
    """``python -m trials ARGS`` with stdout piped and stderr on a pseudo-terminal.

    A thread reads the terminal all the time, as a terminal emulator does: a terminal
    nobody reads fills up, and the command then blocks in its next progress redraw (a
    replay stopped by Ctrl-C hung so, in its last redraws)."""

    def __init__(self, *args: str, cwd: Path) -> None:
        self.master, slave = pty.openpty()
        fcntl.ioctl(slave, termios.TIOCSWINSZ, struct.pack("HHHH", 40, 160, 0, 0))
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "trials", *args],
            cwd=cwd, stdout=subprocess.PIPE, stderr=slave, stdin=subprocess.DEVNULL,
            env={**os.environ, "PYTHONPATH": str(ROOT), "TERM": "xterm"},
        )  # fmt: skip
        os.close(slave)
        self.seen = b""
        self._arrived = threading.Condition()
        self._reader = threading.Thread(target=self._read_all, daemon=True)
        self._reader.start()

    def _read_all(self) -> None:
        while True:
            try:
                chunk = os.read(self.master, 65536)
            except OSError:  # EIO: the child closed the terminal
                chunk = b""
            with self._arrived:
                self.seen += chunk
                self._arrived.notify_all()
            if not chunk:
                return

    def wait_for(self, text: str, timeout_s: float = 120.0) -> None:
        deadline = time.monotonic() + timeout_s
        with self._arrived:
            while text.encode() not in self.seen:
                left = deadline - time.monotonic()
                if left <= 0 or not self._reader.is_alive():
                    break
                self._arrived.wait(min(left, 0.2))
            found = text.encode() in self.seen
        if not found:
            self.proc.kill()
            self.finish()
            raise AssertionError(f"{text!r} never appeared on the terminal: {self.seen!r}")

    def finish(self, timeout_s: float = 120.0) -> tuple[int, str, str]:
        stdout, _ = self.proc.communicate(timeout=timeout_s)
        self._reader.join(timeout_s)  # the terminal's last output, up to its close
        os.close(self.master)
        return self.proc.returncode, stdout.decode(), self.seen.decode(errors="replace")


def _plain(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [sys.executable, "-m", "trials", *args], cwd=cwd, capture_output=True, text=True,
        timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)},
    )  # fmt: skip


@pytest.fixture(scope="module")
def log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    d = tmp_path_factory.mktemp("feedback")
    return L.write(d / "good.mcap", L.Truth(duration_s=4.0), metadata=L.meta(E="1"))


def test_analyse_says_what_it_wrote(log: Path, tmp_path: Path) -> None:
    report, rrd = tmp_path / "r.json", tmp_path / "r.rrd"
    result = runner.invoke(app, ["analyse", str(log), "--json", str(report), "--rrd", str(rrd)])
    assert result.exit_code == 0, result.stderr
    lines = result.stdout.splitlines()
    assert lines[-2:] == [f"wrote {report}", f"wrote {rrd}"]
    assert report.stat().st_size > 0 and rrd.stat().st_size > 0


def test_with_json_on_stdout_the_wrote_lines_go_to_stderr(log: Path, tmp_path: Path) -> None:
    import json

    rrd = tmp_path / "r.rrd"
    result = runner.invoke(app, ["analyse", str(log), "--json", "-", "--rrd", str(rrd)])
    assert result.exit_code == 0, result.stderr
    json.loads(result.stdout)  # nothing but the JSON
    assert result.stderr.splitlines()[-1] == f"wrote {rrd}"


def test_info_and_compare_say_what_they_wrote(log: Path, tmp_path: Path) -> None:
    info, table = tmp_path / "info.json", tmp_path / "compare.json"
    result = runner.invoke(app, ["info", str(log), "--json", str(info)])
    assert result.exit_code == 0 and result.stdout.splitlines()[-1] == f"wrote {info}"
    result = runner.invoke(app, ["compare", str(log), str(log), "--json", str(table)])
    assert result.exit_code == 0 and result.stdout.splitlines()[-1] == f"wrote {table}"


def test_connect_says_where_it_sent(log: Path) -> None:
    rr = pytest.importorskip("rerun")
    server = rr.RecordingStream("test-viewer-server")
    url = server.serve_grpc(grpc_port=free_port())
    try:
        for command in (["analyse", str(log)], ["view", str(log)]):
            result = runner.invoke(app, [*command, "--connect", url])
            assert result.exit_code == 0, result.stderr
            assert result.stdout.splitlines()[-1] == f"sent to {url}", command
    finally:
        server.disconnect()


def test_no_progress_when_stderr_is_not_a_terminal(tmp_path: Path) -> None:
    res = _plain(
        "record", "--plan", "paper-fig2", "--duration", "0.3", "-o", "a.mcap", cwd=tmp_path
    )
    assert res.returncode == 0 and res.stderr == ""
    assert res.stdout.startswith("recorded 300 ticks")
    res = _plain("emulate", "--interface", "virtual", "--channel", "q", "--duration", "0.3",
                 cwd=tmp_path)  # fmt: skip
    assert res.returncode == 0, res.stderr
    assert res.stderr.splitlines() == ["emulating paper-fig2 (0.3 s) on virtual q"]


def test_emulate_shows_progress_on_a_terminal(tmp_path: Path) -> None:
    term = OnTerminal("emulate", "--interface", "virtual", "--channel", "p", "--duration", "1.5",
                      cwd=tmp_path)  # fmt: skip
    term.wait_for("/1500")  # the bar: ticks sent of the plan's 1500
    code, stdout, shown = term.finish()
    assert code == 0, shown
    assert "emulating paper-fig2" in shown and "ticks" in shown
    assert stdout.startswith("sent ") and ", 1500 ticks in " in stdout  # the summary either way


def test_replay_stopped_by_ctrl_c_keeps_what_it_sent(tmp_path: Path) -> None:
    rrd = tmp_path / "replay.rrd"
    term = OnTerminal("replay", str(SAMPLES / "paper-fig2.mcap"), "--rrd", str(rrd),
                      "--speed", "0.2", cwd=tmp_path)  # fmt: skip
    term.wait_for("replaying paper-fig2.mcap")  # its progress bar: it is playing
    term.wait_for("/30000")
    term.proc.send_signal(signal.SIGINT)
    code, stdout, shown = term.finish()
    assert code == 0, shown
    summary, wrote = stdout.splitlines()[-2:]
    assert summary.startswith("replayed ") and summary.endswith(", stopped by SIGINT)")
    assert wrote == f"wrote {rrd}" and rrd.stat().st_size > 0
    assert "Traceback" not in shown


def test_other_commands_stopped_by_ctrl_c_say_interrupted_and_exit_130(tmp_path: Path) -> None:
    term = OnTerminal("regress", str(SAMPLES), cwd=tmp_path)
    term.wait_for("analysing ")  # its status line: the first of the sample logs
    term.proc.send_signal(signal.SIGINT)
    code, stdout, shown = term.finish()
    assert code == 130
    assert stdout == ""
    assert "interrupted: nothing written" in shown and "Traceback" not in shown


def test_ctrl_c_inside_an_exec_still_exits_130_not_by_the_signal(tmp_path: Path) -> None:
    """A real SIGINT that lands inside an ``exec`` of a string (as one during an import
    does: ``dataclasses`` builds methods with ``exec``) made CPython kill a ``python -m``
    process with SIGINT at exit, after the command had said "interrupted" and chosen 130
    (``python -m trials regress`` stopped by Ctrl-C exited -2 in about a third of tries on
    a busy machine). Here the signal is sent inside the exec every time, in a module run
    with ``-m`` as ``python -m trials`` is."""
    (tmp_path / "probe.py").write_text(
        "import sys, typer\n"
        "from trials.cli._feedback import interruptible\n"
        "@interruptible\n"
        "def command():\n"
        "    exec('import os, signal, time; os.kill(os.getpid(), signal.SIGINT); "
        "time.sleep(60)')\n"
        "try:\n"
        "    command()\n"
        "except typer.Exit as stop:\n"
        "    sys.exit(stop.exit_code)\n"
    )
    done = subprocess.run(
        [sys.executable, "-m", "probe"], capture_output=True, text=True, timeout=120,
        cwd=tmp_path, env={**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{ROOT}"},
    )  # fmt: skip
    assert done.returncode == 130, done.stderr
    assert done.stderr.strip() == "interrupted: nothing written"
