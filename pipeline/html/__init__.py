"""Self-contained HTML reports: one file per trial, and one comparing several trials.

The page opens offline in any browser: BokehJS, styles, the zoom script and all data are
inside it, and it makes no request to any host. Long series are drawn decimated
(MinMaxLTTB) and switch to the full data when zoomed in, with no server
(:mod:`pipeline.html._series`). What the page shows is read from the report in one module,
:mod:`pipeline.html._model`. The campaign and sweep pages (a store of many runs) are
drawn from the plain records of :mod:`pipeline.html._campaign_model`, which
``trials.campaign`` fills from a store (``pipeline`` never imports it).
"""

from __future__ import annotations

from collections.abc import Sequence

from pipeline.html._campaign_model import (
    Axis,
    CampaignPage,
    ErrorRow,
    GroupRow,
    OutlierRow,
    Scatter,
    SweepMap,
    SweepPage,
)
from pipeline.html._campaign_page import campaign_html, sweep_html
from pipeline.html._model import ComparePage, TrialPage, compare_page, trial_page
from pipeline.html._page import compare_html, trial_html
from pipeline.log import TrialLog
from pipeline.report import Report

__all__ = [
    "Axis",
    "CampaignPage",
    "ComparePage",
    "ErrorRow",
    "GroupRow",
    "OutlierRow",
    "Scatter",
    "SweepMap",
    "SweepPage",
    "TrialPage",
    "compare_page",
    "render_campaign",
    "render_compare",
    "render_sweep",
    "render_trial",
    "trial_page",
]


def render_trial(log: TrialLog, report: Report) -> str:
    """The HTML page of ``log`` and its ``report`` (a whole document, as a string)."""
    return trial_html(trial_page(log, report))


def render_compare(runs: Sequence[tuple[TrialLog, Report]], names: Sequence[str]) -> str:
    """The HTML page comparing ``runs`` (log and report each), one title per run."""
    return compare_html(compare_page(runs, names))


def render_campaign(page: CampaignPage) -> str:
    """The HTML page of a campaign store's ``page`` (built by ``trials.campaign``)."""
    return campaign_html(page)


def render_sweep(page: SweepPage) -> str:
    """The HTML page of a sweep store's ``page`` (built by ``trials.campaign``)."""
    return sweep_html(page)
