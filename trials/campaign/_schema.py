"""The campaign store's tables, column by column (``docs/campaigns.md`` shows the same).

Each table is a tuple of (name, Arrow type): the one place a column is declared. Every
row of every table starts with the log's key, ``path`` and ``content_hash``. A column
that a log cannot fill (a rig log has no plant, a failed log has no metric) is null,
never 0.
"""

from __future__ import annotations

from typing import Final

import pyarrow as pa

__all__ = [
    "CHECK_COLUMNS",
    "KEY_COLUMNS",
    "METADATA_COLUMNS",
    "RUN_COLUMNS",
    "STEP_COLUMNS",
    "STORE_FORMAT",
    "STORE_SCHEMA_VERSION",
    "TABLES",
    "schema_of",
]

#: The manifest's ``format``: what tells a store from any other folder.
STORE_FORMAT: Final = "trial-campaign-store"
#: Bumped when a column changes meaning or disappears (adding one does not bump it).
STORE_SCHEMA_VERSION: Final = 1

_S, _F, _I, _B = pa.string(), pa.float64(), pa.int64(), pa.bool_()

KEY_COLUMNS: Final = (("path", _S), ("content_hash", _S))

#: Metadata keys of the ``trial`` record copied into ``runs`` (float: read as numbers).
METADATA_COLUMNS: Final = (
    ("plan", _S),
    ("controller", _S),
    ("plant", _S),
    ("source", _S),
    ("delay_model", _S),
    ("seed", _S),
    ("started_at", _S),
    ("E", _F),
    ("a", _F),
    ("h_hat_s", _F),
    ("u_d_deg_s", _F),
    ("Km_deg_per_vs", _F),
    ("c0_v", _F),
    ("c1_v", _F),
    ("h_min_s", _F),
    ("h_max_s", _F),
    ("pump_rpm", _F),
    ("nozzle_sections", _F),
    ("sample_rate_hz", _F),
)

RUN_COLUMNS: Final = (
    *KEY_COLUMNS,
    ("size_bytes", _I),
    ("mtime_ns", _I),
    ("status", _S),
    ("error", _S),
    *METADATA_COLUMNS,
    ("metadata_json", _S),
    # data quality
    ("duration_s", _F),
    ("ticks", _I),
    ("gap_count", _I),
    ("lost_ticks", _I),
    ("finished", _B),
    ("ended", _S),
    ("warning_count", _I),
    # headline metrics
    ("step_count", _I),
    ("settled_count", _I),
    ("settling_time_s", _F),
    ("settling_time_max_s", _F),
    ("rise_time_s", _F),
    ("overshoot_pct", _F),
    ("loop_delay_s", _F),
    ("opening_delay_s", _F),
    ("closing_delay_s", _F),
    ("pump_fundamental_hz", _F),
    ("ripple_pp_bar", _F),
    ("ripple_thd", _F),
    ("switching_hz", _F),
    ("chattering_visible", _B),
    ("limit_cycle", _B),
    ("limit_cycle_hz", _F),
    ("limit_cycle_pp_bar", _F),
    ("passes_theorem2", _B),
    # checks
    ("checks_passed", _I),
    ("checks_warned", _I),
    ("checks_failed", _I),
    ("checks_skipped", _I),
    # provenance
    ("software_version", _S),
    ("params_hash", _S),
    ("analysed_at", _S),
    ("analysis_s", _F),
)

STEP_COLUMNS: Final = (
    *KEY_COLUMNS,
    ("number", _I),
    ("time_s", _F),
    ("from_bar", _F),
    ("to_bar", _F),
    ("size_bar", _F),
    ("settled", _B),
    ("reaction_time_s", _F),
    ("rise_time_s", _F),
    ("settling_time_s", _F),
    ("transient_time_s", _F),
    ("overshoot_pct", _F),
    ("undershoot_pct", _F),
    ("peak_bar", _F),
    ("steady_state_error_bar", _F),
    ("iae_bar_s", _F),
    ("reason", _S),
)

CHECK_COLUMNS: Final = (
    *KEY_COLUMNS,
    ("number", _I),
    ("name", _S),
    ("status", _S),
    ("detail", _S),
)

#: Table name → its columns, in the order compaction writes them (``runs`` last: a
#: fragment counts only once its ``runs`` part exists).
TABLES: Final = {"steps": STEP_COLUMNS, "checks": CHECK_COLUMNS, "runs": RUN_COLUMNS}


def schema_of(table: str) -> pa.Schema:
    return pa.schema([pa.field(name, kind) for name, kind in TABLES[table]])
