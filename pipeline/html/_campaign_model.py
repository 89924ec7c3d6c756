"""The plain records a campaign or sweep page is drawn from.

``trials.campaign`` reads the store and fills these (``pipeline`` never imports it:
tests/trials/campaign/test_layers.py); the renderer (:mod:`pipeline.html._campaign_page`) lays
them out and computes nothing but the three bound curves of a stability map. Values are
already what is shown: text for table cells, float arrays (``nan`` for a missing value)
for plots.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "Axis",
    "CampaignPage",
    "ErrorRow",
    "GroupRow",
    "OutlierRow",
    "Scatter",
    "SweepMap",
    "SweepPage",
]


@dataclass(frozen=True)
class Axis:
    """One column of a :class:`Scatter` to plot: its key in ``columns``, its label (with
    the unit), and whether it holds dates (ms since the epoch)."""

    key: str
    label: str
    is_date: bool = False


@dataclass(frozen=True)
class Scatter:
    """Points drawn as trends: each metric against each x, coloured by ``colour_by``.

    ``columns`` holds one float array per key of ``xs`` and ``metrics``, all of one
    length; ``text`` holds the per-point strings shown on hover (``path`` always, and the
    ``colour_by`` column)."""

    title: str
    columns: dict[str, np.ndarray]
    text: dict[str, list[str]]
    xs: tuple[Axis, ...]
    metrics: tuple[Axis, ...]
    colour_by: str
    note: str = ""

    def __len__(self) -> int:
        return len(self.text["path"])


@dataclass(frozen=True)
class GroupRow:
    """One group of the summary: its key cells, then counts and (median, p90) cells."""

    key: tuple[str, ...]
    runs: int
    errors: int
    metrics: tuple[tuple[str, str], ...]
    checks: tuple[int, int, int]


@dataclass(frozen=True)
class OutlierRow:
    group: str
    metric: str
    value: str
    group_median: str
    robust_z: float
    path: str
    #: A link to the run's own report, relative to the page; ``None`` when none exists.
    href: str | None


@dataclass(frozen=True)
class ErrorRow:
    path: str
    message: str


@dataclass(frozen=True)
class CampaignPage:
    """The campaign report of a ``trial batch`` store."""

    title: str
    store: str
    runs: int
    errors: int
    group_by: tuple[str, ...]
    metric_names: tuple[str, ...]
    groups: tuple[GroupRow, ...]
    outliers: tuple[OutlierRow, ...]
    outlier_rule: str
    report_rule: str
    error_rows: tuple[ErrorRow, ...]
    trends: tuple[Scatter, ...]


@dataclass(frozen=True)
class SweepMap:
    """A stability map: every point at (x, y) with its verdict (``stable``,
    ``off_setpoint``, ``limit_cycle``, ``not_settled``, ``error``). With ``bounds`` (x is a
    delay h in s, y the gain E in 1/s) the renderer draws E = π/(2h), 1/h and 3/(2h). A sweep of one
    numeric key has ``y_key`` ``settling_time_s`` (a plot, not a map) and no boundary."""

    x_key: str
    y_key: str
    x: np.ndarray
    y: np.ndarray
    verdict: list[str]
    settling_time_s: np.ndarray
    limit_cycle_pp_bar: np.ndarray
    label: list[str]
    bounds: bool
    #: (x, largest stable y, smallest unstable y, π/(2x)) as table cells.
    boundary: tuple[tuple[str, str, str, str], ...] = ()


@dataclass(frozen=True)
class SweepPage:
    """The report of a ``trial sweep`` store."""

    title: str
    store: str
    plan: str
    points: int
    axes: tuple[tuple[str, str, str], ...]
    counts: tuple[tuple[str, int], ...]
    error_rows: tuple[ErrorRow, ...]
    maps: tuple[SweepMap, ...]
    #: (metric, points that have it, median, p90) over the points that ran.
    metrics: tuple[tuple[str, str, str, str], ...] = field(default=())
    note: str = ""
