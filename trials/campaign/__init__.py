"""Campaigns: many trial logs analysed once into one store of Parquet tables, queried
with DuckDB and summarised (``docs/campaigns.md``).

It sits above ``pipeline`` (it analyses) and beside the CLI; nothing in ``pipeline``
imports it. Only :mod:`trials.campaign._rows` reads a report.

The names below load with their module at first use: a pool's worker imports
:mod:`trials.campaign._local` and :mod:`~trials.campaign._work` only, not the store, the
batch and pyarrow under them (0.1 s of every worker's start).
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:
    from trials.campaign._dask import DaskEngine
    from trials.campaign._local import EngineFault, LocalEngine
    from trials.campaign.batch import BatchSummary, Engine, find_logs, hash_file, run_batch
    from trials.campaign.store import Store, StoreError, StoreWriteError

__all__ = [
    "BatchSummary",
    "DaskEngine",
    "Engine",
    "EngineFault",
    "LocalEngine",
    "Store",
    "StoreError",
    "StoreWriteError",
    "find_logs",
    "hash_file",
    "run_batch",
]

_HOME: Final = {
    "DaskEngine": "_dask",
    "EngineFault": "_local",
    "LocalEngine": "_local",
    "BatchSummary": "batch",
    "Engine": "batch",
    "find_logs": "batch",
    "hash_file": "batch",
    "run_batch": "batch",
    "Store": "store",
    "StoreError": "store",
    "StoreWriteError": "store",
}


def __getattr__(name: str) -> Any:
    home = _HOME.get(name)
    if home is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    # __import__, not importlib.import_module: -X importtime (the tests of what a command
    # imports read it) reports only imports made through __import__
    module = __import__(f"{__name__}.{home}", fromlist=[name])
    return getattr(module, name)


def __dir__() -> list[str]:
    return sorted([*globals(), *__all__])
