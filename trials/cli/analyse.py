"""``trial analyse``, ``trial compare`` and ``trial info``: the analysis side of the CLI.

The pipeline is imported only when a command runs, so ``trial --help`` stays quick.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console

from trials.cli._common import (
    EXIT_CHECKS_FAILED,
    STDOUT,
    VIEWER_PORT,
    AnalysisSetOption,
    ForceOption,
    ParamsFileOption,
    ViewerPortOption,
    analysis_params,
    check_outputs,
    require_logs,
)
from trials.cli._feedback import interruptible, sent_to_viewers, status, wrote
from trials.cli.report import HtmlOption, write_compare_html, write_trial_html
from trials.errors import TrialError
from trials.output import replacing, write_bytes

__all__ = ["analyse", "compare", "info"]

_JSON_HELP = "Write the JSON report to PATH ('-': stdout, and the table goes to stderr)."


def _write_json(doc: Any, target: str, *, force: bool) -> None:
    text = json.dumps(doc, indent=2, allow_nan=False) + "\n"
    if target == STDOUT:
        sys.stdout.write(text)
        return
    write_bytes(target, text.encode("utf-8"), force=force)
    wrote(target)


def _console(json_target: str | None) -> Console:
    # With the JSON on stdout, the human-readable part must not corrupt it.
    return Console(stderr=json_target == "-", soft_wrap=False, width=120)


@interruptible
def analyse(
    log: Annotated[Path, typer.Argument(help="The trial log (.mcap).")],
    json_out: Annotated[str | None, typer.Option("--json", metavar="PATH", help=_JSON_HELP)] = None,
    strict: Annotated[bool, typer.Option("--strict", help="Exit 1 when any check fails.")] = False,
    rrd: Annotated[
        Path | None, typer.Option("--rrd", help="Also save the log and analysis as .rrd.")
    ] = None,
    view: Annotated[bool, typer.Option("--view", help="Also open the Rerun viewer.")] = False,
    connect: Annotated[
        str | None, typer.Option("--connect", metavar="URL", help="Send to a running viewer.")
    ] = None,
    html: HtmlOption = None,
    force: ForceOption = False,
    viewer_port: ViewerPortOption = VIEWER_PORT,
    plant: Annotated[
        Path | None,
        typer.Option(
            "--plant",
            metavar="FILE",
            help="An identified plant (trial identify) for the design check.",
        ),
    ] = None,
    set_: AnalysisSetOption = None,
    params_file: ParamsFileOption = None,
) -> None:
    """Analyse a trial log: its metrics and checks, optionally as JSON, HTML and in Rerun.

    Steps and settling, closed-loop lag, pump ripple, chattering, limit cycle and the design
    bounds, in a table with pass/warn/fail marks. Exit 0 analysed, 1 a check failed with
    --strict, 2 bad input.

    Every stage's parameters can be set (--set STAGE.KEY=VALUE, --params FILE.toml); the
    report records them (docs/analysis.md, "Analysis parameters").
    """
    require_logs([log])
    from pipeline.analyse import analyse_file
    from pipeline.report_table import render_report

    params = analysis_params(set_, params_file)
    check_outputs([json_out, rrd, html], inputs=[log], force=force)
    if rrd is not None or view or connect is not None:
        _check_viewer(rrd=rrd, spawn=view, connect=connect, viewer_port=viewer_port)
    plant_delay = None
    if plant is not None:
        from pipeline.plant_file import read_plant_delay

        plant_delay = read_plant_delay(plant)
    with status(f"analysing {log}"):
        loaded, report = analyse_file(log, params=params, plant=plant_delay)
    doc = report.to_dict()  # the edge: --json and the viewer take the JSON
    _console(json_out).print(render_report(report))
    if json_out is not None:
        _write_json(doc, json_out, force=force)
    if html is not None:
        with status(f"writing {html}"):
            write_trial_html(loaded, report, html, force=force)
        wrote(html, err=json_out == "-")
    if rrd is not None or view or connect is not None:
        with status("sending to Rerun"):
            _show(
                loaded,
                report,
                rrd=rrd,
                spawn=view,
                connect=connect,
                viewer_port=viewer_port,
                force=force,
            )
        if rrd is not None:
            wrote(rrd, err=json_out == "-")
        sent_to_viewers(spawn=view, connect=connect, err=json_out == "-")
    if strict and report.failed:
        raise typer.Exit(EXIT_CHECKS_FAILED)


def _check_viewer(*, rrd: Path | None, spawn: bool, connect: str | None, viewer_port: int) -> None:
    """The viewer's outputs, checked before the analysis runs (a bad URL, an unreachable
    viewer, no viewer that can start)."""
    try:
        from pipeline.viewer import check_outputs as check_viewer_outputs
    except ImportError as exc:
        raise TrialError(f"the Rerun viewer is not available in this build ({exc})") from None
    check_viewer_outputs(rrd=rrd, spawn=spawn, connect=connect, viewer_port=viewer_port)


def _show(
    log: Any,
    report: Any,
    *,
    rrd: Path | None,
    spawn: bool,
    connect: str | None,
    viewer_port: int,
    force: bool,
) -> None:
    try:
        from pipeline.viewer import show_analysis
    except ImportError as exc:
        raise TrialError(f"the Rerun viewer is not available in this build ({exc})") from None
    if rrd is None:
        show_analysis(log, report, spawn=spawn, connect=connect, viewer_port=viewer_port)
        return
    with replacing(rrd, force=force) as tmp:
        show_analysis(log, report, rrd=tmp, spawn=spawn, connect=connect, viewer_port=viewer_port)


@interruptible
def compare(
    logs: Annotated[list[Path], typer.Argument(help="Two or more trial logs (.mcap).")],
    json_out: Annotated[str | None, typer.Option("--json", metavar="PATH", help=_JSON_HELP)] = None,
    html: HtmlOption = None,
    force: ForceOption = False,
    set_: AnalysisSetOption = None,
    params_file: ParamsFileOption = None,
) -> None:
    """Put the metrics of several logs side by side (e.g. SMC against PID, Fig. 4).

    Every log is analysed with the same parameters (--set, --params). With --html, also
    a self-contained page: each step of every log overlaid from its onset, and the
    metrics in a table.
    """
    require_logs(logs)
    from pipeline.analyse import analyse_file
    from pipeline.report_table import compare_rows, render_compare

    params = analysis_params(set_, params_file)
    if len(logs) < 2:
        raise TrialError("compare needs at least two logs")
    check_outputs([json_out, html], inputs=logs, force=force)
    with status("analysing") as say:
        runs = []
        for n, path in enumerate(logs, 1):
            say(f"analysing {path} ({n}/{len(logs)})")
            runs.append(analyse_file(path, params=params))
    reports = [r for _log, r in runs]
    names = _labels(logs)
    _console(json_out).print(render_compare(reports, names))
    for name, report in zip(names, reports, strict=True):  # what the table cannot show
        for warning in report.log.warnings:
            print(f"warning: {name}: {warning}", file=sys.stderr)
    if json_out is not None:
        rows = [{"metric": label, "values": values} for label, values in compare_rows(reports)]
        docs = [r.to_dict() for r in reports]
        doc = {"logs": [str(p) for p in logs], "table": rows, "reports": docs}
        _write_json(doc, json_out, force=force)
    if html is not None:
        with status(f"writing {html}"):
            write_compare_html(runs, names, html, force=force)
        wrote(html, err=json_out == "-")


def _labels(logs: list[Path]) -> list[str]:
    """Column titles: the file names, or the paths where two names are the same."""
    names = [p.name for p in logs]
    if len(set(names)) == len(names):
        return names
    return [str(p) for p in logs]


@interruptible
def info(
    log: Annotated[Path, typer.Argument(help="The trial log (.mcap); may be unfinished.")],
    json_out: Annotated[str | None, typer.Option("--json", metavar="PATH", help=_JSON_HELP)] = None,
    force: ForceOption = False,
) -> None:
    """Topics, message counts, duration, gaps, data quality and metadata of a log."""
    require_logs([log])
    from pipeline.loginfo import inspect
    from pipeline.report import jsonable
    from pipeline.report_table import render_info

    check_outputs([json_out], inputs=[log], force=force)
    doc = jsonable(inspect(log).to_dict())
    _console(json_out).print(render_info(doc))
    if json_out is not None:
        _write_json(doc, json_out, force=force)
