"""What every ``trial`` subcommand shares: the error boundary and exit codes."""

from __future__ import annotations

import functools
import sys
from collections.abc import Callable
from typing import Annotated, ParamSpec, TypeVar

import typer

from trials.errors import TrialError

__all__ = [
    "EXIT_BAD_INPUT",
    "EXIT_CHECKS_FAILED",
    "EXIT_FAULT",
    "EXIT_OK",
    "BitrateOption",
    "DurationOption",
    "SetOption",
    "handles_errors",
]

EXIT_OK = 0
#: Analysed, but a check failed and ``--strict`` was given (or a regression was found).
EXIT_CHECKS_FAILED = 1
#: Bad input: an unknown plan, a malformed file, an existing output without --force.
EXIT_BAD_INPUT = 2
#: The recording ended on a fault (bus off, adapter gone, silence); the log is finished.
EXIT_FAULT = 3

#: Options that several commands share, declared once.
SetOption = Annotated[
    list[str] | None,
    typer.Option("--set", help="Override a plan key, e.g. --set controller.E=30 (repeat)."),
]
DurationOption = Annotated[
    float | None, typer.Option("--duration", help="Trial length in s (overrides the plan).")
]
BitrateOption = Annotated[int, typer.Option("--bitrate", help="CAN bit rate in bit/s.")]

P = ParamSpec("P")
R = TypeVar("R")


def handles_errors(func: Callable[P, R]) -> Callable[P, R]:
    """Turn a :class:`TrialError` into one line on stderr and exit code 2."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        try:
            return func(*args, **kwargs)
        except TrialError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_BAD_INPUT) from None

    return wrapper
