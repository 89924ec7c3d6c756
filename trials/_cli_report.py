"""``trial report``, and the HTML that ``trial analyse --html`` and ``trial compare --html``
write: one self-contained file (scripts, styles and data inside; see docs/report.md).

The campaign report (``trial report STORE``) is to come here too, once the campaign store
exists: ``report`` then tells a store from a log by what it is given.
"""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Annotated, Any

import typer

from trials._cli_common import ForceOption, check_outputs, handles_errors
from trials.errors import TrialError

__all__ = ["HtmlOption", "register", "write_compare_html", "write_trial_html"]

HtmlOption = Annotated[
    Path | None,
    typer.Option("--html", metavar="PATH", help="Also write a self-contained HTML report."),
]


def _write(text: str, target: Path) -> None:
    """Write ``text`` to ``target`` through a temporary file beside it, so an interrupted
    write never leaves half a report where a whole one (or nothing) was."""
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", dir=target.parent or Path("."))
        with os.fdopen(fd, "w", encoding="utf-8") as f:
            f.write(text)
        os.replace(tmp, target)
    except OSError as exc:
        raise TrialError(f"{target}: cannot write the HTML report ({exc.strerror})") from None


def write_trial_html(log: Any, report: Any, target: Path) -> None:
    """Render ``log`` and its ``report`` to ``target`` (checked by the caller)."""
    from pipeline.html import render_trial

    _write(render_trial(log, report), target)


def write_compare_html(runs: list[tuple[Any, Any]], names: list[str], target: Path) -> None:
    """Render the comparison of ``runs`` (log, report) to ``target``."""
    from pipeline.html import render_compare

    _write(render_compare(runs, names), target)


@handles_errors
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
    loaded, analysed = analyse_file(log)
    write_trial_html(loaded, analysed, output)
    print(f"wrote {output}")


def register(app: typer.Typer) -> None:
    """Add ``report`` to ``app``."""
    app.command("report")(report)
