"""The campaign store's tables, column by column (``docs/campaigns.md`` shows the same).

Each table is a tuple of (name, Arrow type): the one place a column is declared. Every
row of every table starts with the log's key, ``path`` and ``content_hash``. A column
that a log cannot fill (a rig log has no plant, a failed log has no metric) is null,
never 0.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Final

if TYPE_CHECKING:  # pyarrow is imported where a table is built, not by a worker's rows
    import pyarrow as pa

__all__ = [
    "CHECK_COLUMNS",
    "COLUMN_STAGES",
    "KEY_COLUMNS",
    "MANIFEST",
    "METADATA_COLUMNS",
    "RUN_COLUMNS",
    "STEP_COLUMNS",
    "STORE_FORMAT",
    "STORE_SCHEMA_VERSION",
    "SWEEP_FORMAT",
    "TABLES",
    "Columns",
    "StoreKind",
    "campaign_kind",
    "point_columns",
    "schema_for",
    "schema_of",
    "sweep_kind",
]

#: The store's manifest, in its folder: JSON, its ``format`` one of the two below.
MANIFEST: Final = "store.json"
#: The manifest's ``format``: what tells a store from any other folder.
STORE_FORMAT: Final = "trial-campaign-store"
#: The manifest's ``format`` of a sweep's store (``trial sweep``: ``points.parquet``).
SWEEP_FORMAT: Final = "trial-sweep-store"
#: Bumped when a column changes meaning or disappears (adding one does not bump it).
STORE_SCHEMA_VERSION: Final = 1

#: A column's type, by pyarrow's name of it (``pa.type_for_alias``): a worker turns a report
#: into rows with these names without importing pyarrow (0.1 s of its start).
_S, _F, _I, _B = "string", "double", "int64", "bool"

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
    # a PID's gains (the SMC's are E, a, h_hat_s)
    ("kp_v_per_bar", _F),
    ("ki_v_per_bar_s", _F),
    ("kd_v_s_per_bar", _F),
    ("inner_kp_v_per_deg", _F),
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
    ("off_setpoint_count", _I),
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

#: The analysis stage whose result fills each metric column of ``runs`` and ``points``.
#: ``trial batch`` runs every stage; a sweep may run fewer (``trial sweep --stages``): a
#: column whose stage did not run is null, and the point's ``stages`` column says why.
#: The ``checks_*`` counts count the checks of the stages that ran.
COLUMN_STAGES: Final = {
    "step_count": "steps",
    "settled_count": "settling",
    "off_setpoint_count": "settling",
    "settling_time_s": "settling",
    "settling_time_max_s": "settling",
    "rise_time_s": "settling",
    "overshoot_pct": "settling",
    "loop_delay_s": "delay",
    "opening_delay_s": "delay",
    "closing_delay_s": "delay",
    "pump_fundamental_hz": "pump",
    "ripple_pp_bar": "pump",
    "ripple_thd": "pump",
    "switching_hz": "chattering",
    "chattering_visible": "chattering",
    "limit_cycle": "limit_cycle",
    "limit_cycle_hz": "limit_cycle",
    "limit_cycle_pp_bar": "limit_cycle",
    "passes_theorem2": "design",
}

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
    ("on_setpoint", _B),
    ("setpoint_error_bar", _F),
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


Columns = Sequence[tuple[str, str]]
"""A table's columns: (name, type by pyarrow's alias: ``double``, ``string``, ...)."""


def schema_for(columns: Columns) -> pa.Schema:
    import pyarrow as pa

    return pa.schema([pa.field(name, pa.type_for_alias(kind)) for name, kind in columns])


def schema_of(table: str) -> pa.Schema:
    return schema_for(TABLES[table])


@dataclass(frozen=True)
class StoreKind:
    """What kind of store a folder is, told apart by its manifest's ``format``: its
    tables (name → columns, the last one marks a fragment complete), the column that
    keys a result (a result's newest rows win at compaction) and each table's sort."""

    format: str
    tables: Mapping[str, Columns]
    key: str
    sort: Mapping[str, Sequence[str]]
    #: Written into the manifest, and what an existing store's must equal (a sweep's axes).
    extra: Mapping[str, Any]
    #: One result (of an engine's task) → its rows, by table.
    parts: Callable[[Any], Mapping[str, Sequence[Mapping[str, Any]]]]

    def schema(self, table: str) -> pa.Schema:
        return schema_for(self.tables[table])


def _log_parts(rows: Any) -> Mapping[str, Sequence[Mapping[str, Any]]]:
    return {"steps": rows.steps, "checks": rows.checks, "runs": [rows.run]}


def campaign_kind() -> StoreKind:
    """The store of ``trial batch``: runs, steps, checks of logs keyed by ``path``."""
    return StoreKind(
        format=STORE_FORMAT,
        tables=TABLES,
        key="path",
        sort={"steps": ("path", "number"), "checks": ("path", "number"), "runs": ("path",)},
        extra={},
        parts=_log_parts,
    )


#: The columns of ``runs`` a point does not have: it is no file, and its plan is the key.
_NOT_A_POINT: Final = {"path", "content_hash", "size_bytes", "mtime_ns", "seed", "metadata_json"}

#: The column of ``points`` before the swept keys: the point's identity.
POINT_KEY_COLUMNS: Final = (("point", _S),)


def point_columns(axes: Columns) -> Columns:
    """``points``: the point's key (blake2b of its plan, overrides and seed), one
    column per swept key (named by the key, ``controller.E``), the seed, then the columns
    of ``runs`` that a simulated trial fills (status, metrics, verdicts, provenance), the
    simulation's time and the analysis stages that ran (``stages``, comma-separated, in
    run order: the columns of the others are null, :data:`COLUMN_STAGES`)."""
    taken = {name for name, _ in axes}
    rest = [(n, k) for n, k in RUN_COLUMNS if n not in _NOT_A_POINT and n not in taken]
    tail = (("simulation_s", _F), ("stages", _S))
    return (*POINT_KEY_COLUMNS, *axes, ("seed", _I), *rest, *tail)


def _point_parts(rows: Any) -> Mapping[str, Sequence[Mapping[str, Any]]]:
    return {"points": list(rows)}  # a sweep's task returns the rows of a few points


def sweep_kind(axes: Columns, *, plan: str) -> StoreKind:
    """The store of ``trial sweep`` over ``axes`` (key, type) of ``plan``: one table,
    ``points``, keyed by ``point`` and sorted by the axes then the seed."""
    return StoreKind(
        format=SWEEP_FORMAT,
        tables={"points": point_columns(axes)},
        key="point",
        sort={"points": (*(name for name, _ in axes), "seed", "point")},
        extra={"plan": plan, "axes": [[name, kind] for name, kind in axes]},
        parts=_point_parts,
    )
