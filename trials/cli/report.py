"""``trial report``, and the HTML that ``trial analyse --html`` and ``trial compare --html``
write: one self-contained file (scripts, styles and data inside; see docs/report.md).

``trial report`` tells a store from a log by what it is given: a folder is a campaign or
sweep store (``trials.campaign.report_page`` reads it and hands plain records to
``pipeline.html``), a file is a log.
"""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer

from trials.cli._common import ForceOption, check_outputs
from trials.cli._feedback import interruptible, status, wrote
from trials.errors import TrialError
from trials.output import write_bytes

__all__ = ["HtmlOption", "write_compare_html", "write_trial_html"]

HtmlOption = Annotated[
    Path | None,
    typer.Option("--html", metavar="PATH", help="Also write a self-contained HTML report."),
]


def write_trial_html(log: Any, report: Any, target: Path, *, force: bool) -> None:
    """Render ``log`` and its ``report`` to ``target`` (whole or not at all, as every
    output: trials.output)."""
    from pipeline.html import render_trial

    write_bytes(target, render_trial(log, report).encode("utf-8"), force=force)


def write_compare_html(
    runs: list[tuple[Any, Any]], names: list[str], target: Path, *, force: bool
) -> None:
    """Render the comparison of ``runs`` (log, report) to ``target``."""
    from pipeline.html import render_compare

    write_bytes(target, render_compare(runs, names).encode("utf-8"), force=force)


@interruptible
def report(
    log: Annotated[
        Path,
        typer.Argument(
            metavar="PATH", help="A trial log (.mcap), or a campaign or sweep store (folder)."
        ),
    ],
    output: Annotated[
        Path, typer.Option("-o", "--output", metavar="PATH", help="The HTML file to write.")
    ],
    force: ForceOption = False,
    run_reports: Annotated[
        bool,
        typer.Option(
            "--run-reports", help="A store: also write the outliers' reports to STORE/reports/."
        ),
    ] = False,
) -> None:
    """Write one self-contained HTML report of a log or a store, for any browser, offline.

    A log: the trial's identity, the verdicts and every check on top, then a
    section per stage with its numbers and plots (pan, zoom, hover; full
    resolution when zoomed in). A campaign store (trial batch): the summary by
    group, the outliers (linked to their own reports), the error runs and trend
    plots; a sweep store (trial sweep): the stability map and the points. Exit 0
    written, 2 bad input or an existing output without --force.
    """
    from pipeline.analyse import analyse_file

    check_outputs([output], inputs=[log], force=force)
    if log.is_dir():
        _report_store(log, output, force=force, run_reports=run_reports)
        return
    if run_reports:
        raise TrialError(f"{log}: --run-reports is for a store (a folder), not a log")
    with status(f"analysing {log}"):
        loaded, analysed = analyse_file(log)
    with status(f"writing {output}"):
        write_trial_html(loaded, analysed, output, force=force)
    wrote(output)


def _report_store(root: Path, output: Path, *, force: bool, run_reports: bool) -> None:
    from trials.campaign.report_page import write_store_report

    with status(f"writing {output}"):
        warnings = write_store_report(root, output, force=force, run_reports=run_reports)
    for line in warnings:
        print(f"warning: {line}", file=sys.stderr)
    wrote(output)
