"""The ``trial`` CLI in-process, through typer's ``CliRunner``."""

from __future__ import annotations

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
