"""Campaigns: many trial logs analysed once into one store of Parquet tables, queried
with DuckDB and summarised (``docs/campaigns.md``).

It sits above ``pipeline`` (it analyses) and beside the CLI; nothing in ``pipeline``
imports it. Only :mod:`trials.campaign._rows` reads a report.
"""

from __future__ import annotations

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
