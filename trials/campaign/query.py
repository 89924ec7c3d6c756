"""``trial query``: SQL (DuckDB) over a store's tables.

The tables are views named ``runs``, ``steps`` and ``checks`` (a campaign store) or
``points`` (a sweep store) over the store's Parquet files, so any DuckDB SQL works (joins,
window functions, ``COPY ... TO``); the store is only read. A store before its first batch
has the views, empty, with their columns.
"""

from __future__ import annotations

import datetime
import math
from dataclasses import dataclass
from typing import Any

from trials.campaign.store import Store, StoreError
from trials.errors import TrialError

__all__ = ["QueryError", "QueryResult", "run_query"]


class QueryError(TrialError, ValueError):
    """DuckDB refused the query (syntax, a missing table or column)."""


@dataclass(frozen=True)
class QueryResult:
    columns: tuple[str, ...]
    rows: list[tuple[Any, ...]]

    def records(self) -> list[dict[str, Any]]:
        """Rows as JSON-ready dicts (NaN and infinities null, times ISO 8601)."""
        return [
            {c: _jsonable(v) for c, v in zip(self.columns, row, strict=True)} for row in self.rows
        ]


def _jsonable(value: Any) -> Any:
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, datetime.date | datetime.time):
        return value.isoformat()
    if isinstance(value, bytes):
        return value.hex()
    if isinstance(value, int | float | str | bool) or value is None:
        return value
    if isinstance(value, list | tuple):
        return [_jsonable(v) for v in value]
    if isinstance(value, dict):
        return {str(k): _jsonable(v) for k, v in value.items()}
    return str(value)  # Decimal, UUID, intervals: their text


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


def connect(store: Store) -> Any:
    """A DuckDB connection (in memory) with the store's tables as views; raises
    :class:`~trials.campaign.store.StoreError` for a table DuckDB cannot read."""
    import duckdb

    con = duckdb.connect(":memory:")
    for name in store.kind.tables:
        path = store.table_path(name)
        if path.is_file():
            literal = str(path).replace("'", "''")
            try:
                con.execute(f"CREATE VIEW {name} AS SELECT * FROM read_parquet('{literal}')")
            except duckdb.Error as exc:  # DuckDB reads the file's footer here: damaged
                con.close()
                raise StoreError(f"{path}: unreadable table ({_first_line(exc)})") from None
        else:
            con.register(f"_{name}_empty", store.read(name))
            con.execute(f"CREATE VIEW {name} AS SELECT * FROM _{name}_empty")
    return con


def run_query(store: Store, sql: str) -> QueryResult:
    """Run ``sql`` on the store; raises :class:`QueryError` with DuckDB's first line."""
    import duckdb

    con = connect(store)
    try:
        cursor = con.execute(sql)
        if cursor.description is None:  # a statement without a result (SET, COPY)
            return QueryResult((), [])
        columns = tuple(d[0] for d in cursor.description)
        return QueryResult(columns, [tuple(r) for r in cursor.fetchall()])
    except duckdb.Error as exc:
        raise QueryError(f"query failed: {_first_line(exc)}") from None
    finally:
        con.close()
