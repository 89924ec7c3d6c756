"""Self-contained HTML reports: one file per trial, and one comparing several trials.

The page opens offline in any browser: BokehJS, styles, the zoom script and all data are
inside it, and it makes no request to any host. Long series are drawn decimated
(MinMaxLTTB) and switch to the full data when zoomed in, with no server
(:mod:`pipeline.html._series`). What the page shows is read from the report in one module,
:mod:`pipeline.html._model`; the campaign report (a store of many runs) is to be a third
page beside ``trial_html`` and ``compare_html``, drawn from plain records that
``trials.campaign`` builds (``pipeline`` never imports it).
"""

from __future__ import annotations

from collections.abc import Sequence

from pipeline.html._model import ComparePage, TrialPage, compare_page, trial_page
from pipeline.html._page import compare_html, trial_html
from pipeline.log import TrialLog
from pipeline.report import Report

__all__ = [
    "ComparePage",
    "TrialPage",
    "compare_page",
    "render_compare",
    "render_trial",
    "trial_page",
]


def render_trial(log: TrialLog, report: Report) -> str:
    """The HTML page of ``log`` and its ``report`` (a whole document, as a string)."""
    return trial_html(trial_page(log, report))


def render_compare(runs: Sequence[tuple[TrialLog, Report]], names: Sequence[str]) -> str:
    """The HTML page comparing ``runs`` (log and report each), one title per run."""
    return compare_html(compare_page(runs, names))
