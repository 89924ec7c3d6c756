"""``trial regress``: re-analyse the sample logs and compare with their golden reports."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from trials.cli._common import (
    EXIT_BAD_INPUT,
    EXIT_CHECKS_FAILED,
    AnalysisSetOption,
    ParamsFileOption,
    analysis_params,
)
from trials.cli._feedback import interruptible, status
from trials.errors import TrialError
from trials.wording import count

if TYPE_CHECKING:
    from pipeline.analyse import AnalysisParams
    from pipeline.report import Report

__all__ = ["regress"]

#: How many differing parameters the one line about a golden names before "and N more".
_SHOWN_PARAMS = 3


def _analyse(path: Path, params: AnalysisParams) -> Report:
    from pipeline.analyse import analyse
    from pipeline.loader import load

    return analyse(load(path), params=params)


def _other_params_line(name: str, differing: list[str]) -> str:
    shown = "; ".join(differing[:_SHOWN_PARAMS])
    more = len(differing) - _SHOWN_PARAMS
    if more > 0:
        shown += f"; and {more} more"
    return (
        f"error: {name}: its golden was made under other analysis parameters ({shown}): "
        "not compared (--update rewrites it)"
    )


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def _sample_logs() -> Path:
    """The ``sample_logs/`` of the clone this package runs from. They are not package
    data: 28 MB of MCAP that check the analysis against its goldens, which is a
    developer's and CI's job, not something an installation needs."""
    import trials  # the clone's root is the folder that holds the package trials/

    folder = Path(trials.__file__).resolve().parent.parent / "sample_logs"
    if not folder.is_dir():
        raise TrialError(
            "no sample logs in this installation (they ship with the source repository, not "
            "the package): give their folder, e.g. trial regress path/to/trial/sample_logs"
        )
    return folder


@interruptible
def regress(
    folder: Annotated[
        Path | None,
        typer.Argument(
            help="Folder of NAME.mcap + NAME.golden.json "
            "(default: the sample_logs/ of the clone this runs from).",
            show_default=False,
        ),
    ] = None,
    update: Annotated[
        bool, typer.Option("--update", help="Rewrite the goldens on purpose; show the diff.")
    ] = False,
    set_: AnalysisSetOption = None,
    params_file: ParamsFileOption = None,
) -> None:
    """Re-analyse every log of FOLDER and compare each metric with its golden value.

    Metrics are compared only under the analysis parameters the golden was made with
    (--set and --params choose them; the defaults without). Exits 1 when a metric moved
    beyond its tolerance, 2 on a log without a golden (or a golden without a log), a
    golden made under other parameters, or unreadable input.
    """
    from pipeline.regress import run_regression

    params = analysis_params(set_, params_file)
    console = Console()
    folder = folder if folder is not None else _sample_logs()
    with status(f"analysing {folder}") as say:

        def analyse_one(path: Path) -> Report:
            say(f"analysing {path.name}")
            return _analyse(path, params)

        result = run_regression(folder, analyse_one, update=update)
    table = Table(title=f"{'updated' if update else 'regression'}: {folder}")
    for col in ("log", "metric", "golden", "now", "tolerance"):
        table.add_column(col)
    for log_name, diffs in result.differences.items():
        for d in diffs:
            tol = "exact" if d.tolerance is None else f"±{d.tolerance.abs:g}+{d.tolerance.rel:.0%}"
            table.add_row(log_name, d.path, _short(d.golden), _short(d.new), tol)
    if table.row_count:
        console.print(table)
    n_logs = len(result.differences) + len(result.missing_goldens) + len(result.other_params)
    moved = sum(len(d) for d in result.differences.values())
    if update:
        for name in result.created:
            console.print(f"new golden report {name}")
        kept = len(result.differences) - len(result.updated)
        console.print(
            f"rewrote {count(len(result.updated), 'golden report')} "
            f"({count(moved, 'value')} changed), {kept} unchanged"
        )
        return
    missing = f", {len(result.missing_goldens)} without a golden" if result.missing_goldens else ""
    if result.other_params:
        missing += f", {len(result.other_params)} not compared (other analysis parameters)"
    console.print(  # one line, however long the path: scripts read it
        f"{folder}: {count(n_logs, 'log')}, "
        f"{count(moved, 'metric')} moved beyond tolerance{missing}",
        soft_wrap=True,
    )
    for name, differing in result.other_params.items():
        print(_other_params_line(name, differing), file=sys.stderr)
    for name in result.missing_goldens:
        print(f"error: {name} has no golden report (run with --update)", file=sys.stderr)
    if result.missing_goldens or result.other_params:
        raise typer.Exit(EXIT_BAD_INPUT)
    if moved:
        raise typer.Exit(EXIT_CHECKS_FAILED)
