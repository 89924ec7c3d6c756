"""What every ``trial`` command says while and after it runs: one convention for all.

- Progress goes to stderr, and only when stderr is a terminal (a rich bar for work of a
  known size, a status line for the rest), and it clears itself: logs, pipes and tests
  see none of it. A command ends with one summary line either way.
- Every file a command writes gets a ``wrote PATH`` line and every viewer it streams to a
  ``sent to ADDRESS`` line, on stdout, or on stderr when stdout is the product itself
  (``--json -``).
- Ctrl-C: the commands that play a trial in time (``record``, ``emulate``, ``replay``)
  stop as the trial's end would — what was recorded or sent is kept, the summary says
  ``stopped by SIGINT``, exit 0. Every other command (and those before their run starts)
  says ``interrupted:`` and what it had written already, and exits 130 (128 + SIGINT).
"""

from __future__ import annotations

import contextlib
import functools
import sys
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import ParamSpec, TypeVar

import typer

__all__ = [
    "EXIT_INTERRUPTED",
    "ProgressBar",
    "interrupted_line",
    "interruptible",
    "note_written",
    "sent",
    "sent_to_viewers",
    "status",
    "wrote",
]

#: Exit code of a command stopped by Ctrl-C (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130

#: What the running command has written so far, for the ``interrupted:`` line.
_written: list[str] = []

P = ParamSpec("P")
R = TypeVar("R")


def _say(line: str, *, err: bool) -> None:
    print(line, file=sys.stderr if err else sys.stdout, flush=True)


def note_written(path: Path | str) -> None:
    """Remember a finished output whose own summary line already names it."""
    _written.append(str(path))


def wrote(path: Path | str, *, err: bool = False) -> None:
    """``wrote PATH``: a file is complete (``err``: stdout is taken by the product)."""
    note_written(path)
    _say(f"wrote {path}", err=err)


def sent(address: str, *, err: bool = False) -> None:
    """``sent to ADDRESS``: a viewer has everything the command streamed to it."""
    _say(f"sent to {address}", err=err)


def sent_to_viewers(*, spawn: bool, connect: str | None, err: bool = False) -> None:
    """The ``sent to`` lines of a command that spawned and/or connected to viewers."""
    if connect is not None:
        sent(connect, err=err)
    if spawn:
        sent("a new Rerun viewer", err=err)


def interrupted_line() -> str:
    """The line Ctrl-C ends a command with: what it had finished writing, if anything."""
    if not _written:
        return "interrupted: nothing written"
    return f"interrupted: kept {', '.join(_written)} (written before)"


def interruptible(func: Callable[P, R]) -> Callable[P, R]:
    """Ctrl-C in ``func`` (outside a recording, which ends itself): the line, exit 130."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        _written.clear()  # one command a process, but CliRunner runs many
        try:
            return func(*args, **kwargs)
        except KeyboardInterrupt:
            forget_unhandled_interrupt()
            print(interrupted_line(), file=sys.stderr, flush=True)
            raise typer.Exit(EXIT_INTERRUPTED) from None

    return wrapper


def forget_unhandled_interrupt() -> None:
    """Call where a Ctrl-C has been handled, so that the process exits with its own code.

    CPython (3.11) marks a KeyboardInterrupt that leaves any ``exec`` of a string as
    unhandled, and a ``python -m`` process then kills itself with SIGINT at exit, however
    the exception was handled afterwards; a Ctrl-C during an import lands there often
    (``dataclasses`` builds every ``__init__`` with ``exec``), so ``python -m trials
    regress`` died by the signal instead of exiting 130. The next ``exec`` of a string
    resets that mark.
    """
    exec("")


def _on_terminal() -> bool:
    return sys.stderr.isatty()


@contextlib.contextmanager
def status(text: str) -> Iterator[Callable[[str], None]]:
    """A spinner with ``text`` on a terminal's stderr; yields a function that changes
    the text. Elsewhere nothing is shown."""
    if not _on_terminal():
        yield lambda _text: None
        return
    from rich.console import Console

    with Console(stderr=True).status(text) as live:
        yield lambda new: live.update(new)


class ProgressBar:
    """A rich progress bar on a terminal's stderr, redrawn at most 10 times a second;
    elsewhere a no-op. Used as ``with ProgressBar(label) as update: update(done, total)``.
    """

    def __init__(self, label: str, *, unit: str = "ticks") -> None:
        self._progress = None
        self._last = 0.0
        if not _on_terminal():
            return
        from rich.console import Console
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeElapsedColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn("[bold]{task.description}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn(unit),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
            console=Console(stderr=True),
            transient=True,
        )
        self._task = self._progress.add_task(label, total=None)

    def __enter__(self) -> Callable[[int, int | None], None]:
        if self._progress is not None:
            self._progress.start()
        return self.update

    def __exit__(self, *_exc: object) -> None:
        if self._progress is not None:
            self._progress.stop()

    def update(self, done: int, total: int | None) -> None:
        if self._progress is None:
            return
        now = time.monotonic()
        if now - self._last >= 0.1 or (total is not None and done >= total):
            self._last = now
            self._progress.update(self._task, completed=done, total=total)
