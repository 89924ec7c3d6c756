"""Reading and analysing trial logs: ``load`` a log, ``analyse`` it into a ``Report``.

    from pipeline import load
    from pipeline.analyse import analyse
    report = analyse(load("run.mcap"))
    report.to_dict()        # the JSON of `trial analyse --json`

The names below are imported on first use (PEP 562), so ``import pipeline.log`` stays
cheap for the recorder's live viewer. The function ``analyse`` is not re-exported: it
would shadow the module ``pipeline.analyse``. The viewer (``pipeline.viewer``, the only
module that imports rerun) is not imported here either.
"""

from __future__ import annotations

import importlib
from typing import Any

__all__ = [
    "AnalysisParams",
    "DataQuality",
    "Gap",
    "LogInfo",
    "LoggedEvent",
    "Report",
    "Series",
    "TopicInfo",
    "TrialLog",
    "analyse_file",
    "inspect",
    "load",
    "load_topic",
]

_WHERE = {
    "AnalysisParams": "pipeline.analyse",
    "analyse_file": "pipeline.analyse",
    "LogInfo": "pipeline.loginfo",
    "TopicInfo": "pipeline.loginfo",
    "inspect": "pipeline.loginfo",
    "load": "pipeline.loader",
    "load_topic": "pipeline.loader",
    "DataQuality": "pipeline.log",
    "Gap": "pipeline.log",
    "LoggedEvent": "pipeline.log",
    "Series": "pipeline.log",
    "TrialLog": "pipeline.log",
    "Report": "pipeline.report",
}


def __getattr__(name: str) -> Any:
    if name in _WHERE:
        return getattr(importlib.import_module(_WHERE[name]), name)
    raise AttributeError(f"module 'pipeline' has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
