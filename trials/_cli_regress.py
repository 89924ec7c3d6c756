"""``trial regress``: re-analyse the sample logs and compare with their golden reports."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from trials._cli_common import EXIT_BAD_INPUT, EXIT_CHECKS_FAILED, handles_errors
from trials.wording import count

__all__ = ["register"]


def _analyse_to_dict(path: Path) -> dict[str, Any]:
    from pipeline.analyse import analyse
    from pipeline.loader import load

    report: dict[str, Any] = analyse(load(path)).to_dict()
    return report


def _short(value: Any) -> str:
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


@handles_errors
def regress(
    folder: Annotated[Path, typer.Argument(help="Folder of NAME.mcap + NAME.golden.json.")] = Path(
        "sample_logs"
    ),
    update: Annotated[
        bool, typer.Option("--update", help="Rewrite the goldens on purpose; show the diff.")
    ] = False,
) -> None:
    """Re-analyse every log of FOLDER and compare each metric with its golden value.

    Exits 1 when a metric moved beyond its tolerance, 2 on a log without a golden (or a
    golden without a log) or unreadable input.
    """
    from pipeline.regress import run_regression

    console = Console()
    result = run_regression(folder, _analyse_to_dict, update=update)
    table = Table(title=f"{'updated' if update else 'regression'}: {folder}")
    for col in ("log", "metric", "golden", "now", "tolerance"):
        table.add_column(col)
    for log_name, diffs in result.differences.items():
        for d in diffs:
            tol = "exact" if d.tolerance is None else f"±{d.tolerance.abs:g}+{d.tolerance.rel:.0%}"
            table.add_row(log_name, d.path, _short(d.golden), _short(d.new), tol)
    if table.row_count:
        console.print(table)
    n_logs = len(result.differences) + len(result.missing_goldens)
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
    moved_text = f"{count(moved, 'metric')} moved beyond tolerance"
    console.print(f"{count(n_logs, 'log')}, {moved_text}{missing}")
    if result.missing_goldens:
        for name in result.missing_goldens:
            print(f"error: {name} has no golden report (run with --update)", file=sys.stderr)
        raise typer.Exit(EXIT_BAD_INPUT)
    if moved:
        raise typer.Exit(EXIT_CHECKS_FAILED)


def register(app: typer.Typer) -> None:
    """Add ``regress`` to ``app``."""
    app.command()(regress)
