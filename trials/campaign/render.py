"""Terminal tables (rich) for ``trial query`` and ``trial campaign``: they lay out what
they are given and compute nothing."""

from __future__ import annotations

from typing import Any

from rich.table import Table
from rich.text import Text

from trials.campaign.query import QueryResult
from trials.campaign.stability import StabilityMap
from trials.campaign.summary import CampaignSummary
from trials.wording import count

__all__ = ["boundary_table", "campaign_table", "outlier_table", "query_table"]


def _cell(value: Any) -> str:
    if value is None:
        return "–"
    if isinstance(value, float):
        return f"{value:.6g}"
    return str(value)


def query_table(result: QueryResult) -> Table:
    table = Table(show_edge=False, header_style="bold")
    for name in result.columns:
        # folded, not cut: a path cut to "/tmp/cam…" in every row tells no run from another
        table.add_column(name, overflow="fold")
    for row in result.rows:
        table.add_row(*(_cell(v) for v in row))
    # on one line below a narrow table too ("1 rows" broke into "1" and "rows")
    table.caption = Text(count(len(result.rows), "row"), no_wrap=True, overflow="ignore")
    return table


def _pair(median: float | None, p90: float | None) -> str:
    return f"{_cell(median)} / {_cell(p90)}"


def campaign_table(summary: CampaignSummary) -> Table:
    table = Table(
        title=f"{summary.runs} runs, {summary.errors} errors (metric: median / p90)",
        show_edge=False,
        header_style="bold",
    )
    for name in ("plan", "controller", "pump rpm", "sections", "runs", "errors"):
        table.add_column(name)
    metric_names = [m.metric for m in summary.groups[0].metrics] if summary.groups else []
    for name in metric_names:
        table.add_column(name, justify="right")
    table.add_column("checks ✔/!/✘", justify="right")
    for g in summary.groups:
        key = g.key
        table.add_row(
            _cell(key.get("plan")),
            _cell(key.get("controller")),
            _cell(key.get("pump_rpm")),
            _cell(key.get("nozzle_sections")),
            str(g.runs),
            str(g.errors),
            *(_pair(m.median, m.p90) for m in g.metrics),
            f"{g.checks_passed}/{g.checks_warned}/{g.checks_failed}",
        )
    return table


def outlier_table(summary: CampaignSummary) -> Table | None:
    rows = [(g, o) for g in summary.groups for o in g.outliers]
    if not rows:
        return None
    table = Table(
        title="Outliers (|robust z| > 3.5 in their group)", show_edge=False, header_style="bold"
    )
    for name in ("plan", "controller", "metric", "value", "group median", "z", "path"):
        table.add_column(name)
    for g, o in rows:
        table.add_row(
            _cell(g.key.get("plan")),
            _cell(g.key.get("controller")),
            o.metric,
            _cell(o.value),
            _cell(o.group_median),
            f"{o.robust_z:+.1f}",
            o.path,
        )
    return table


def boundary_table(result: StabilityMap) -> Table:
    """The empirical boundary per x: largest stable y, smallest unstable y, and π/(2x)
    where the paper's bound applies (x a delay, y the gain E)."""
    table = Table(show_edge=False, header_style="bold")
    names = [result.x, f"{result.y} max stable", f"{result.y} min unstable"]
    for name in [*names, "π/(2x)"] if result.bounds else names:
        table.add_column(name, justify="right")
    for row in result.boundary:
        cells = [row.x, row.y_max_stable, row.y_min_unstable]
        if result.bounds:
            cells.append(row.theorem2_y)
        table.add_row(*(_cell(v) for v in cells))
    return table
