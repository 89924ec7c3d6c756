"""``trial batch``, ``trial query`` and ``trial campaign``: many logs, one store
(``trials.campaign``; ``docs/campaigns.md``)."""

from __future__ import annotations

import contextlib
import csv
import json
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer

from trials.cli._common import EXIT_CHECKS_FAILED
from trials.cli._feedback import interruptible
from trials.errors import TrialError

if TYPE_CHECKING:
    from trials.campaign.batch import Engine

__all__ = ["batch", "campaign", "query"]

StoreArgument = Annotated[Path, typer.Argument(metavar="STORE", help="The campaign store.")]


class _Bar:
    """Logs (points) done, logs/s and time left on stderr (a terminal only), at most 10 Hz.

    The label (with a dask address, long) is cut to leave the figures their room on the
    line: rich shrinks every column of a line too long alike, the counts and the time
    left too ("12… logs  9.9 logs/s -:…" on 80 columns)."""

    #: The cells the figures need besides the unit's name twice: "9999/9999", " ",
    #: "  12345.6 ", "/s", " ", "0:00:00", the spaces between the columns, an 8-cell bar.
    _FIGURES_WIDTH = 9 + 1 + 10 + 2 + 1 + 7 + 4 + 8

    def __init__(self, label: str, *, unit: str = "logs", console: Any = None) -> None:
        from rich.console import Console
        from rich.markup import escape
        from rich.progress import (
            BarColumn,
            MofNCompleteColumn,
            Progress,
            TextColumn,
            TimeRemainingColumn,
        )

        console = console if console is not None else Console(stderr=True)
        room = max(10, console.width - self._FIGURES_WIDTH - 2 * len(unit))
        if len(label) > room:
            label = label[: room - 1] + "…"
        bar_width = max(8, min(40, room - len(label) + 8))
        self._progress = Progress(
            TextColumn(f"[bold]{escape(label)}"),
            BarColumn(bar_width=bar_width),
            MofNCompleteColumn(),
            TextColumn(f"{unit}  {{task.fields[rate]}} {unit}/s"),
            TimeRemainingColumn(),
            console=console,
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


def _run(paths: list[Path], store: Any, engine: Any, *, force: bool, flush_every: int) -> Any:
    from trials.campaign import run_batch

    if not sys.stderr.isatty():
        return run_batch(paths, store, engine, force=force, flush_every=flush_every)
    with _Bar(f"batch ({engine.describe()})") as bar:
        return run_batch(paths, store, engine, force=force, progress=bar, flush_every=flush_every)


@interruptible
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
    dask: Annotated[
        str | None,
        typer.Option("--dask", metavar="ADDRESS", help="A dask scheduler (tcp://host:8786)."),
    ] = None,
    flush_every: Annotated[int, typer.Option("--flush-every", hidden=True)] = 32,
) -> None:
    """Analyse every .mcap under PATHS into a campaign store of Parquet tables, once.

    A log already in the store with the same content, analysis parameters and analysis
    code is not analysed again. A log that cannot be analysed is a row with status
    'error'. Exit 0 when the batch ran, 1 with --strict when a log or a check failed, 2
    bad input, 3 the store could not be written or a worker died, 130 Ctrl-C, 143
    SIGTERM (what was done is kept: run it again to resume).
    """
    # Only the engines and the paths first (no pyarrow: 0.25 s): a batch that
    # surely has work starts its workers before it imports the store.
    from trials.campaign._dask import DaskEngine
    from trials.campaign._find import find_logs
    from trials.campaign._local import LocalEngine
    from trials.campaign._schema import MANIFEST

    if dask is not None and workers is not None:
        raise TrialError("give --workers or --dask, not both (dask workers are the cluster's)")
    engine: Engine
    if dask is not None:
        engine = DaskEngine(dask)
    else:
        engine = LocalEngine(workers if workers is not None else (os.cpu_count() or 1))
    found = find_logs(paths, skip=store_dir)  # a bad path is found before a store is made
    new_folder, new_store = not store_dir.exists(), not (store_dir / MANIFEST).exists()
    try:
        if new_store or force:  # every log is to analyse: the workers import meanwhile
            engine.start(len(found))
        summary = _batch_into(
            store_dir,
            engine,
            paths,
            new=(new_store, new_folder),
            force=force,
            flush_every=flush_every,
        )
    finally:
        engine.close()
    print(summary.line(store_dir), file=sys.stderr)
    if summary.interrupted:
        raise typer.Exit(128 + summary.stopped_by)  # 130 Ctrl-C, 143 SIGTERM
    if strict and (summary.errors or summary.logs_with_failed_checks):
        raise typer.Exit(EXIT_CHECKS_FAILED)


def _batch_into(
    store_dir: Path,
    engine: Any,
    paths: list[Path],
    *,
    new: tuple[bool, bool],
    force: bool,
    flush_every: int,
) -> Any:
    """Open (or make) the store, connect a dask engine, run the batch. ``new``: whether
    the store, and its folder, did not exist before this batch."""
    from trials.campaign import DaskEngine, Store

    new_store, new_folder = new
    store = Store.open(store_dir, create=True)
    with store.writing():
        if isinstance(engine, DaskEngine):
            connected = False
            try:
                engine.connect()  # before any work: a scheduler that does not answer
                connected = True
            finally:
                if not connected and new_store:  # bad input leaves no empty store
                    _unmake(store_dir, folder=new_folder)
        return _run(paths, store, engine, force=force, flush_every=flush_every)


def _unmake(store_dir: Path, *, folder: bool) -> None:
    """Remove the store this batch has just made (and its folder, if it made that)."""
    from trials.campaign.store import LOCK, MANIFEST

    for name in (MANIFEST, LOCK):
        (store_dir / name).unlink(missing_ok=True)
    if folder:
        with contextlib.suppress(OSError):  # not empty after all: leave it
            store_dir.rmdir()


def _console() -> Any:
    from rich.console import Console

    return Console(soft_wrap=False, width=160)


@interruptible
def query(
    store_dir: StoreArgument,
    sql: Annotated[
        str, typer.Argument(metavar="SQL", help="DuckDB SQL on runs, steps, checks (or points).")
    ],
    csv_out: Annotated[bool, typer.Option("--csv", help="Print CSV instead of a table.")] = False,
    json_out: Annotated[bool, typer.Option("--json", help="Print JSON records.")] = False,
) -> None:
    """Run SQL (DuckDB) on a store: a campaign's views runs, steps, checks; a sweep's points.

    Example: trial query STORE "SELECT plan, median(settling_time_s) FROM runs GROUP BY
    plan". A bad query is one line and exit 2.
    """
    from trials.campaign import Store
    from trials.campaign._schema import SWEEP_FORMAT
    from trials.campaign.query import run_query
    from trials.campaign.render import query_table
    from trials.campaign.store import MANIFEST
    from trials.campaign.sweep import open_sweep_store

    if csv_out and json_out:
        raise TrialError("give --csv or --json, not both")
    manifest = store_dir / MANIFEST
    swept = manifest.is_file() and Store.read_manifest(store_dir).get("format") == SWEEP_FORMAT
    result = run_query(open_sweep_store(store_dir) if swept else Store.open(store_dir), sql)
    if json_out:
        sys.stdout.write(json.dumps(result.records(), indent=2, allow_nan=False) + "\n")
    elif csv_out:
        writer = csv.writer(sys.stdout, lineterminator="\n")
        writer.writerow(result.columns)
        for record in result.records():
            writer.writerow(["" if v is None else v for v in record.values()])
    else:
        _console().print(query_table(result))


@interruptible
def campaign(
    store_dir: StoreArgument,
    json_out: Annotated[bool, typer.Option("--json", help="Print the summary as JSON.")] = False,
) -> None:
    """Summarise a campaign store: runs by plan, controller, pump speed and sections.

    For each group: the median and 90th percentile of settling time, overshoot, loop
    delay and pump ripple, the checks passed/warned/failed, and the outliers (robust
    z-score over 3.5 on median/MAD) with their log and metric.
    """
    from trials.campaign import Store
    from trials.campaign.render import campaign_table, outlier_table
    from trials.campaign.summary import summarise

    summary = summarise(Store.open(store_dir))
    if json_out:
        sys.stdout.write(json.dumps(summary.to_dict(), indent=2, allow_nan=False) + "\n")
        return
    console = _console()
    console.print(campaign_table(summary))
    outliers = outlier_table(summary)
    console.print(outliers if outliers is not None else "no outliers")
