"""``trial batch``, ``trial query`` and ``trial campaign``: many logs, one store
(``trials.campaign``; ``docs/campaigns.md``)."""

from __future__ import annotations

import functools
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, ParamSpec, TypeVar

import typer

from trials._cli_common import EXIT_BAD_INPUT, EXIT_CHECKS_FAILED, EXIT_FAULT
from trials.errors import TrialError

__all__ = ["register"]

P = ParamSpec("P")
R = TypeVar("R")

StoreArgument = Annotated[Path, typer.Argument(metavar="STORE", help="The campaign store.")]


def _store_errors(func: Callable[P, R]) -> Callable[P, R]:
    """One line on stderr: exit 3 when the store could not be written or the engine
    failed mid-batch (what was done is kept), 2 for any other bad input."""

    @functools.wraps(func)
    def wrapper(*args: P.args, **kwargs: P.kwargs) -> R:
        from trials.campaign import EngineFault, StoreWriteError

        try:
            return func(*args, **kwargs)
        except (EngineFault, StoreWriteError) as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_FAULT) from None
        except TrialError as exc:
            print(f"error: {exc}", file=sys.stderr)
            raise typer.Exit(EXIT_BAD_INPUT) from None

    return wrapper


class _Bar:
    """Logs done, logs/s and time left on stderr (a terminal only), at most 10 Hz."""

    def __init__(self, label: str) -> None:
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        self._progress = Progress(
            TextColumn(f"[bold]{label}"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("logs  {task.fields[rate]} logs/s"),
            TimeRemainingColumn(),
            transient=True,
        )
        self._task = self._progress.add_task(label, total=None, rate="–")
        self._t0 = time.monotonic()
        self._last = 0.0

    def __enter__(self) -> Callable[[int, int], None]:
        self._progress.start()
        return self.update

    def __exit__(self, *_exc: object) -> None:
        self._progress.stop()

    def update(self, done: int, total: int) -> None:
        now = time.monotonic()
        if now - self._last >= 0.1 or done >= total:
            self._last = now
            rate = f"{done / (now - self._t0):.1f}" if done else "–"
            self._progress.update(self._task, completed=done, total=total, rate=rate)


@_store_errors
def batch(
    paths: Annotated[list[Path], typer.Argument(help="Logs (.mcap) and folders of logs.")],
    store_dir: Annotated[Path, typer.Option("--store", metavar="DIR", help="The store.")],
    workers: Annotated[
        int | None, typer.Option("--workers", help="Local worker processes (default: cores).")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Re-analyse every log.")] = False,
    strict: Annotated[
        bool, typer.Option("--strict", help="Exit 1 when a log failed or a check failed.")
    ] = False,
    flush_every: Annotated[int, typer.Option("--flush-every", hidden=True)] = 32,
) -> None:
    """Analyse every .mcap under PATHS into a campaign store of Parquet tables, once.

    A log already in the store with the same content and analysis parameters is not
    analysed again. A log that cannot be analysed is a row with status 'error'. Exit 0
    when the batch ran, 1 with --strict when a log or a check failed, 2 bad input, 3 the
    store could not be written or a worker died (what was done is kept).
    """
    from trials.campaign import LocalEngine, Store, run_batch

    engine = LocalEngine(workers if workers is not None else (os.cpu_count() or 1))
    store = Store.open(store_dir, create=True)
    if sys.stderr.isatty():
        with _Bar(f"batch ({engine.describe()})") as bar:
            summary = run_batch(
                paths, store, engine, force=force, progress=bar, flush_every=flush_every
            )
    else:
        summary = run_batch(paths, store, engine, force=force, flush_every=flush_every)
    print(summary.line(store_dir), file=sys.stderr)
    if summary.interrupted:
        raise typer.Exit(130)
    if strict and (summary.errors or summary.logs_with_failed_checks):
        raise typer.Exit(EXIT_CHECKS_FAILED)


def register(app: typer.Typer) -> None:
    """Add ``batch``, ``query`` and ``campaign`` to ``app``."""
    app.command("batch")(batch)
