"""The ``trial`` CLI in-process, through typer's ``CliRunner``."""

from __future__ import annotations

import contextlib
import subprocess
from pathlib import Path

from typer.testing import CliRunner

from trials.cli import app

runner = CliRunner()


def invoke(*args: str) -> tuple[int, str, str]:
    """Run ``trial ARGS``; return the exit code, stdout and stderr.

    Fails the test when an exception other than ``SystemExit`` reached the runner: the CLI
    turns every ``TrialError`` into one line, so any other traceback is a bug."""
    result = runner.invoke(app, list(args))
    assert result.exception is None or isinstance(result.exception, SystemExit), result.exc_info
    return result.exit_code, result.stdout, result.stderr


def run_in_process(*args: str, cwd: Path) -> subprocess.CompletedProcess[str]:
    """``trial ARGS`` in-process with ``cwd`` as the working directory, as the
    ``CompletedProcess`` that ``tests.support.processes.run_trial`` gives for a real one:
    for a command whose subject is what it checks and refuses (the ``handles_errors``
    boundary), not the process (its signals, its usage errors through ``main``, its
    streams). It spares the ~2 s of imports a ``trial`` process costs."""
    with contextlib.chdir(cwd):
        code, out, err = invoke(*args)
    return subprocess.CompletedProcess(["trial", *args], code, out, err)
