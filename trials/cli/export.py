"""``trial export``: a log's time series as a CSV or Parquet table (``pipeline.export``)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from trials.cli._common import ForceOption, check_outputs
from trials.cli._feedback import interruptible

__all__ = ["export"]


@interruptible
def export(
    log: Annotated[Path, typer.Argument(help="The trial log (.mcap); may be unfinished.")],
    fmt: Annotated[
        str | None,
        typer.Option(
            "--format",
            metavar="csv|parquet",
            help="The table format (default: the output's suffix, .csv or '-' CSV; else parquet).",
        ),
    ] = None,
    output: Annotated[
        str | None,
        typer.Option("-o", "--output", help="The table to write (default: LOG.csv or .parquet)."),
    ] = None,
    topics: Annotated[
        list[str] | None,
        typer.Option("--topics", help="A topic to export (repeat; default: the contract's)."),
    ] = None,
    force: ForceOption = False,
) -> None:
    """Write a log's time series as one table: time_s, time_ns and a column per field.

    Topics are joined on time; the fields of /sprayer/state keep their names, the others
    are TOPIC.FIELD (plant.delay_s). A Parquet table keeps the log's metadata. '-o -'
    writes CSV to stdout.
    """
    from pipeline.export import ExportFormat, export_log
    from trials.errors import TrialError

    if fmt is None:  # the name says it: "-o run.csv" was Parquet under a .csv name
        csv_named = output == "-" or (output is not None and output.lower().endswith(".csv"))
        fmt = "csv" if csv_named else "parquet"
    try:
        kind = ExportFormat(fmt.lower())
    except ValueError:
        raise TrialError(f"--format {fmt}: must be csv or parquet") from None
    target = output if output is not None else str(log.with_suffix(f".{kind.value}"))
    check_outputs([target], inputs=[log], force=force)
    result = export_log(log, target, fmt=kind, topics=topics)
    if target != "-":
        table = result.table
        typer.echo(
            f"wrote {target}: {table.num_rows} rows, {table.num_columns} columns "
            f"({', '.join(result.topics)})",
            err=True,
        )
