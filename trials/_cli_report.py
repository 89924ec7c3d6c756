"""``trial report``, and the HTML that ``trial analyse --html`` and ``trial compare --html``
write: one self-contained file (scripts, styles and data inside; see docs/report.md).

The campaign report (``trial report STORE``, issue 16 item 2) is not here yet: ``report``
is to tell a store from a log by what it is given, read the store with
``trials.campaign`` and hand its plain summary to a renderer in ``pipeline/html`` (which
may not import ``trials.campaign``: tests/trials/campaign/test_layers.py).
"""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Any

import typer

from trials._cli_common import ForceOption, check_outputs, handles_errors
from trials._cli_feedback import interruptible, status, wrote
from trials.output import write_bytes

__all__ = ["HtmlOption", "register", "write_compare_html", "write_trial_html"]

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


@handles_errors
@interruptible
def report(
    log: Annotated[Path, typer.Argument(help="The trial log (.mcap).")],
    output: Annotated[
        Path, typer.Option("-o", "--output", metavar="PATH", help="The HTML file to write.")
    ],
    force: ForceOption = False,
) -> None:
    """Write one self-contained HTML report of a log, for any browser, offline.

    The trial's identity, the verdicts and every check on top, then a section
    per stage with its numbers and plots (pan, zoom, hover; full resolution
    when zoomed in). Exit 0 written, 2 bad input or an existing output
    without --force.
    """
    from pipeline.analyse import analyse_file

    check_outputs([output], inputs=[log], force=force)
    with status(f"analysing {log}"):
        loaded, analysed = analyse_file(log)
    with status(f"writing {output}"):
        write_trial_html(loaded, analysed, output, force=force)
    wrote(output)


def register(app: typer.Typer) -> None:
    """Add ``report`` to ``app``."""
    app.command("report")(report)
