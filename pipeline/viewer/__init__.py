"""The Rerun viewer: analyses, live recordings and replays shown in Rerun (the only
package that imports ``rerun``).

    from pipeline.viewer import show_analysis
    show_analysis(log, report, rrd="run.rrd")

The names below are imported on first use (PEP 562, as in :mod:`pipeline`): a replay's
block source or ``trial repair`` reads :func:`log_blocks` without paying rerun's import,
and the live view's child process imports only what it runs. Entities, timelines and the
layout are described in ``docs/viewer.md`` and in :mod:`pipeline.viewer._send`.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from pipeline.viewer._blueprint import (
        APP_ID,
        LOG_TIME,
        PLANT_VIEWS,
        TIME_VIEWS,
        TOPIC_ENTITIES,
        TRIAL_TIME,
        blueprint_for,
    )
    from pipeline.viewer._layout import run_labels
    from pipeline.viewer._live import InProcessSink, LiveSink, LiveView
    from pipeline.viewer._send import BATCH_ROWS, check_outputs, show_analysis, show_runs
    from pipeline.viewer._spawn import DEFAULT_VIEWER_PORT

__all__ = [
    "APP_ID",
    "BATCH_ROWS",
    "DEFAULT_VIEWER_PORT",
    "LOG_TIME",
    "PLANT_VIEWS",
    "TIME_VIEWS",
    "TOPIC_ENTITIES",
    "TRIAL_TIME",
    "InProcessSink",
    "LiveSink",
    "LiveView",
    "blueprint_for",
    "check_outputs",
    "run_labels",
    "show_analysis",
    "show_runs",
]

_WHERE = {
    **dict.fromkeys(
        ("APP_ID", "LOG_TIME", "PLANT_VIEWS", "TIME_VIEWS", "TOPIC_ENTITIES", "TRIAL_TIME"),
        "_blueprint",
    ),
    "blueprint_for": "_blueprint",
    "run_labels": "_layout",
    **dict.fromkeys(("InProcessSink", "LiveSink", "LiveView"), "_live"),
    **dict.fromkeys(("BATCH_ROWS", "check_outputs", "show_analysis", "show_runs"), "_send"),
    "DEFAULT_VIEWER_PORT": "_spawn",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"pipeline.viewer.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'pipeline.viewer' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
