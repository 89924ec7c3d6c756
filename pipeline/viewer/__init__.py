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
    from pipeline.viewer._replay import ReplayStats, log_blocks, play, replay_window
    from pipeline.viewer._send import (
        APP_ID,
        DEFAULT_VIEWER_PORT,
        LOG_TIME,
        PLANT_VIEWS,
        TIME_VIEWS,
        TOPIC_ENTITIES,
        TRIAL_TIME,
        LiveSink,
        blueprint_for,
        check_outputs,
        run_labels,
        show_analysis,
        show_runs,
    )

__all__ = [
    "APP_ID",
    "DEFAULT_VIEWER_PORT",
    "LOG_TIME",
    "PLANT_VIEWS",
    "TIME_VIEWS",
    "TOPIC_ENTITIES",
    "TRIAL_TIME",
    "LiveSink",
    "ReplayStats",
    "blueprint_for",
    "check_outputs",
    "log_blocks",
    "play",
    "replay_window",
    "run_labels",
    "show_analysis",
    "show_runs",
]

_WHERE = {
    **dict.fromkeys(("ReplayStats", "log_blocks", "play", "replay_window"), "_replay"),
    **dict.fromkeys(
        (
            "APP_ID",
            "DEFAULT_VIEWER_PORT",
            "LOG_TIME",
            "PLANT_VIEWS",
            "TIME_VIEWS",
            "TOPIC_ENTITIES",
            "TRIAL_TIME",
            "LiveSink",
            "blueprint_for",
            "check_outputs",
            "run_labels",
            "show_analysis",
            "show_runs",
        ),
        "_send",
    ),
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(f"pipeline.viewer.{_WHERE[name]}"), name)
    raise AttributeError(f"module 'pipeline.viewer' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
