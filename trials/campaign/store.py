"""The campaign store: a folder of plain Parquet tables and a manifest.

Two kinds share this code, told apart by the manifest's ``format``
(:class:`~trials.campaign._schema.StoreKind`): the store of ``trial batch`` (below) and
the store of ``trial sweep`` (``points.parquet`` only, keyed by ``point``; its manifest
also names the plan and the swept keys). Everything below holds for both, with the
kind's tables and key column in place of runs/steps/checks and ``path``.

Layout::

    STORE/store.json         {"format": "trial-campaign-store", "schema_version": 1, ...}
    STORE/runs.parquet       one row per log      (columns: trials.campaign._schema)
    STORE/steps.parquet      one row per set-point step of every log
    STORE/checks.parquet     one row per check of every log
    STORE/fragments/         results not yet compacted (a batch in progress, or one
                             that was interrupted); empty after a clean batch
    STORE/.lock              flock-ed by the one batch writing the store (readers
                             need no lock)

Durability. A table is only ever replaced whole: written under a temporary name in the
store, fsynced, renamed over the old one (rename is atomic on POSIX), then the folder is
fsynced. So a reader sees the last good table or the new one, never half of one, and a
full disk or a kill while writing leaves the old tables. Results reach the store in
fragments first (``fragments/NNNNNN.TABLE.parquet``, each written the same way, the
``runs`` part last: a fragment without it does not count). :meth:`Store.compact` merges
the tables and every complete fragment (a log's newest rows win), replaces the three
tables, then deletes the fragments it merged. A crash between the table renames leaves
rows of a log in one table that another does not list yet; the next compaction settles
it, because rows are chosen per log (``path``) from one source, the newest.
"""

from __future__ import annotations

import contextlib
import json
import os
import re
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, Final

import pyarrow as pa
import pyarrow.parquet as pq

from trials.campaign._schema import (
    MANIFEST,
    STORE_FORMAT,
    STORE_SCHEMA_VERSION,
    SWEEP_FORMAT,
    StoreKind,
    campaign_kind,
)
from trials.errors import EXIT_FAULT, TrialError

__all__ = ["LOCK", "MANIFEST", "Store", "StoreError", "StoreWriteError"]

_FRAGMENTS: Final = "fragments"
#: The lock file's name (``trial batch`` removes a store it made for nothing).
LOCK: Final = ".lock"
_FRAGMENT_NAME: Final = re.compile(r"^(\d{6})\.(\w+)\.parquet$")
#: A file :func:`_write_atomic` had not renamed yet when it was stopped.
_TEMPORARY: Final = re.compile(r"^\..+\.\d+\.tmp$")
#: What each known ``format`` is called in an error (a store of the wrong kind).
_KIND_NAMES: Final = {STORE_FORMAT: "a campaign store", SWEEP_FORMAT: "a sweep store"}
#: A source's rank while compacting: the tables are older than any fragment.
_SOURCE: Final = "__source"


class StoreError(TrialError, ValueError):
    """A folder that is not a campaign store, or one this version does not read."""


class StoreWriteError(TrialError, OSError):
    """The store could not be written (a full disk, no permission); it is unchanged."""

    exit_code = EXIT_FAULT


def _fsync_dir(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _write_atomic(table: pa.Table, target: Path) -> None:
    tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
    try:
        pq.write_table(table, tmp, compression="zstd")
        with tmp.open("rb") as fh:
            os.fsync(fh.fileno())
        os.replace(tmp, target)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        msg = f"{target}: cannot write it ({exc.strerror or exc}); the store is unchanged"
        raise StoreWriteError(msg) from None


def _table(schema: pa.Schema, rows: Sequence[Mapping[str, Any]]) -> pa.Table:
    return pa.Table.from_pylist(list(rows), schema=schema)


def _read_parquet(path: Path, columns: Sequence[str] | None = None) -> pa.Table:
    # Not pq.read_table: it goes through pyarrow.dataset, which imports pandas (about a
    # second of CPU), and a batch with nothing new to analyse only reads a few columns.
    with pq.ParquetFile(path) as fh:
        return fh.read(columns=list(columns) if columns is not None else None)


def _conform(table: pa.Table, schema: pa.Schema) -> pa.Table:
    """``table`` with ``schema``'s columns, in its order and types. A column the table
    lacks is null: a store written by an earlier version of the same schema version (columns
    are only ever added within one) reads as if that column had not been computed, and its
    rows are analysed again anyway, since their parameters' hash covers the analysis code
    (:func:`trials.campaign._work.params_hash`)."""
    for column in schema:
        if column.name not in table.column_names:
            table = table.append_column(column, pa.nulls(table.num_rows, type=column.type))
    return table.select(schema.names).cast(schema)


@dataclass(frozen=True)
class Store:
    """An open store at ``root`` (see the module docstring)."""

    root: Path
    kind: StoreKind = field(default_factory=campaign_kind)

    # -- opening ------------------------------------------------------------------------

    @classmethod
    def open(
        cls, root: str | os.PathLike[str], *, create: bool = False, kind: StoreKind | None = None
    ) -> Store:
        """Open the store of ``kind`` (default: a campaign store) at ``root``; with
        ``create``, make one in a missing or empty folder. Raises :class:`StoreError` for
        a folder that is not a store (files but no manifest), a store of another kind or
        (for a sweep) of other swept keys, or one of a newer schema."""
        kind = kind or campaign_kind()
        what = _KIND_NAMES.get(kind.format, kind.format)
        path = Path(root)
        manifest = path / MANIFEST
        if path.exists() and not path.is_dir():
            raise StoreError(f"{path}: is a file, not {what} folder")
        if manifest.is_file():
            doc = cls.read_manifest(path)
            cls._check_manifest(manifest, doc, kind)
            return cls(path, kind)
        if path.is_dir() and any(path.iterdir()):
            raise StoreError(
                f"{path}: not {what} (no {MANIFEST}) and not empty; give a new or empty folder"
            )
        if not create:
            run = "trial sweep" if kind.format == SWEEP_FORMAT else "trial batch"
            raise StoreError(f"{path}: no {what[2:]} here (run '{run}' first)")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise StoreWriteError(f"{path}: cannot create it ({exc.strerror or exc})") from None
        store = cls(path, kind)
        store._write_manifest()
        return store

    @staticmethod
    def read_manifest(root: Path) -> dict[str, Any]:
        """The manifest of the store at ``root`` (:class:`StoreError` if unreadable)."""
        manifest = root / MANIFEST
        if not manifest.is_file():
            raise StoreError(f"{root}: not a store (no {MANIFEST})")
        try:
            doc = json.loads(manifest.read_text(encoding="utf-8"))
        except (OSError, ValueError) as exc:
            raise StoreError(f"{manifest}: unreadable store manifest ({exc})") from None
        if not isinstance(doc, dict):
            raise StoreError(f"{manifest}: not a store manifest")
        return doc

    @staticmethod
    def _check_manifest(manifest: Path, doc: Mapping[str, Any], kind: StoreKind) -> None:
        found = doc.get("format")
        want = _KIND_NAMES.get(kind.format, kind.format)
        if found != kind.format:
            if isinstance(found, str) and found in _KIND_NAMES:
                raise StoreError(f"{manifest.parent}: {_KIND_NAMES[found]}, not {want}")
            raise StoreError(f"{manifest}: not {want} manifest")
        version = doc.get("schema_version")
        if not isinstance(version, int) or version > STORE_SCHEMA_VERSION:
            msg = f"{manifest}: store schema {version} is newer than this version reads"
            raise StoreError(f"{msg} ({STORE_SCHEMA_VERSION})")
        for key, value in kind.extra.items():
            if doc.get(key) != value:
                raise StoreError(
                    f"{manifest.parent}: holds a sweep of {key} {doc.get(key)!r}, not "
                    f"{value!r}; give another store"
                )

    def _manifest(self) -> dict[str, Any]:
        try:
            doc = json.loads((self.root / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            return {}
        return doc if isinstance(doc, dict) else {}

    def _write_manifest(self, **extra: Any) -> None:
        doc = {
            **self._manifest(),  # keeps what earlier writes recorded (the params cache)
            "format": self.kind.format,
            "schema_version": STORE_SCHEMA_VERSION,
            "tables": {name: f"{name}.parquet" for name in self.kind.tables},
            **self.kind.extra,
            "updated_at": datetime.now(UTC).isoformat(timespec="seconds"),
            **extra,
        }
        target = self.root / MANIFEST
        tmp = self.root / f".{MANIFEST}.{os.getpid()}.tmp"
        try:
            tmp.write_text(json.dumps(doc, indent=2) + "\n", encoding="utf-8")
            with tmp.open("rb") as fh:
                os.fsync(fh.fileno())
            os.replace(tmp, target)
            _fsync_dir(self.root)
        except OSError as exc:
            tmp.unlink(missing_ok=True)
            raise StoreWriteError(f"{target}: cannot write it ({exc.strerror or exc})") from None

    # -- one writer at a time ---------------------------------------------------------

    @contextlib.contextmanager
    def writing(self) -> Iterator[None]:
        """Hold the store's write lock (``STORE/.lock``, flock) for a batch: two batches
        on one store would number their fragments alike. Readers need no lock."""
        import fcntl

        try:
            fh = (self.root / LOCK).open("a+")
        except OSError as exc:
            raise StoreWriteError(f"{self.root}: cannot lock it ({exc.strerror or exc})") from None
        with fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                raise StoreError(
                    f"{self.root}: another trial batch or sweep is writing this store; wait for it"
                ) from None
            try:
                yield
            finally:
                fcntl.flock(fh.fileno(), fcntl.LOCK_UN)

    # -- the analysis parameters' hash, by the analysis code's fingerprint --------------

    def known_params_hash(self, fingerprint: str) -> str | None:
        """The parameters' hash an earlier batch computed for code of ``fingerprint``."""
        cache = self._manifest().get("params_cache")
        value = cache.get("params_hash") if isinstance(cache, dict) else None
        if isinstance(cache, dict) and cache.get("fingerprint") == fingerprint:
            return value if isinstance(value, str) else None
        return None

    def remember_params_hash(self, fingerprint: str, params_hash: str) -> None:
        if self.known_params_hash(fingerprint) != params_hash:
            self._write_manifest(
                params_cache={"fingerprint": fingerprint, "params_hash": params_hash}
            )

    # -- reading ------------------------------------------------------------------------

    def table_path(self, name: str) -> Path:
        return self.root / f"{name}.parquet"

    def read(self, name: str, columns: Sequence[str] | None = None) -> pa.Table:
        """Table ``name`` as compacted (empty, with its columns, before the first batch);
        only ``columns`` if given."""
        path = self.table_path(name)
        if not path.exists():
            # not Schema.empty_table(): it goes through pyarrow's pandas shim, which
            # imports pandas (0.4 s) in a batch that never needs it
            empty = pa.Table.from_batches([], schema=self.kind.schema(name))
            return empty if columns is None else empty.select(list(columns))
        if not path.is_file():
            raise StoreError(f"{path}: not a table file; the store is damaged")
        try:
            table = _read_parquet(path, columns)
        except (OSError, pa.ArrowInvalid) as exc:
            raise StoreError(f"{path}: unreadable table ({exc})") from None
        schema = self.kind.schema(name)
        missing = [c for c in columns or () if c not in table.column_names]
        unknown = [c for c in missing if c not in schema.names]
        if unknown:  # ParquetFile.read leaves out a column it does not find
            raise StoreError(f"{path}: no column {', '.join(unknown)}; the store is damaged")
        if missing or (columns is None and table.column_names != schema.names):
            whole = _conform(table, schema)
            table = whole if columns is None else whole.select(list(columns))
        return table

    def verify(self) -> None:
        """Raise :class:`StoreError` if a table is damaged: not a file, not Parquet, cut
        short, or without the key column. Only each file's footer is read (a millisecond
        a table), so that a batch stops before its work, not at its last compaction, and
        a batch with nothing to analyse, which reads only ``runs``, still says so."""
        for name in self.kind.tables:
            path = self.table_path(name)
            if not path.exists():
                continue
            if not path.is_file():
                raise StoreError(f"{path}: not a table file; the store is damaged")
            try:
                with pq.ParquetFile(path) as fh:
                    names = fh.schema_arrow.names
            except (OSError, pa.ArrowInvalid) as exc:
                raise StoreError(f"{path}: unreadable table ({exc})") from None
            if self.kind.key not in names:
                raise StoreError(f"{path}: no column {self.kind.key}; the store is damaged")

    # -- writing ------------------------------------------------------------------------

    def _fragment_dir(self) -> Path:
        return self.root / _FRAGMENTS

    def _fragments(self) -> list[int]:
        """Numbers of the complete fragments (their last table's part exists), in order."""
        folder = self._fragment_dir()
        if not folder.is_dir():
            return []
        last = list(self.kind.tables)[-1]
        found = (_FRAGMENT_NAME.match(p.name) for p in folder.iterdir())
        return sorted({int(m[1]) for m in found if m is not None and m[2] == last})

    def pending(self) -> int:
        """How many fragments wait for compaction (a batch was interrupted)."""
        return len(self._fragments())

    def write_fragment(self, results: Iterable[Any]) -> None:
        """Add ``results`` as one fragment (durable on return; not yet in the tables)."""
        done = list(results)
        if not done:
            return
        folder = self._fragment_dir()
        try:
            folder.mkdir(exist_ok=True)
        except OSError as exc:
            raise StoreWriteError(f"{folder}: cannot create it ({exc.strerror or exc})") from None
        taken = [int(m[1]) for p in folder.iterdir() if (m := _FRAGMENT_NAME.match(p.name))]
        number = max(taken, default=0) + 1
        split = [self.kind.parts(r) for r in done]
        for name in self.kind.tables:  # the last table (runs) marks the fragment complete
            rows = [row for parts in split for row in parts[name]]
            target = folder / f"{number:06d}.{name}.parquet"
            _write_atomic(_table(self.kind.schema(name), rows), target)
        _fsync_dir(folder)

    def _drop_cut_short(self, complete: Sequence[int]) -> None:
        """Remove what a fragment write cut short (a full disk, a kill) left: parts of a
        fragment without its last part, and temporary files. They never count; only the
        one writer (it holds :meth:`writing`) writes fragments, so none is in progress."""
        folder = self._fragment_dir()
        if not folder.is_dir():
            return
        keep = set(complete)
        for p in folder.iterdir():
            m = _FRAGMENT_NAME.match(p.name)
            if (int(m[1]) not in keep) if m is not None else _TEMPORARY.match(p.name):
                p.unlink(missing_ok=True)

    def compact(self) -> int:
        """Merge every complete fragment into the tables; return how many were merged.
        What a cut-short fragment write left is removed."""
        numbers = self._fragments()
        self._drop_cut_short(numbers)
        if not numbers:
            return 0
        folder = self._fragment_dir()
        sources: dict[str, list[pa.Table]] = {name: [] for name in self.kind.tables}
        for rank, number in enumerate([0, *numbers]):
            for name in self.kind.tables:
                if number == 0:
                    table = self.read(name)
                else:
                    table = _read_parquet(folder / f"{number:06d}.{name}.parquet")
                table = _conform(table, self.kind.schema(name))
                rank_col = pa.array([rank] * table.num_rows, type=pa.int64())
                sources[name].append(table.append_column(_SOURCE, rank_col))
        last = list(self.kind.tables)[-1]
        runs = pa.concat_tables(sources[last])
        newest: dict[str, int] = {}  # a log's rows come from its newest source only
        key = self.kind.key
        for path, rank in zip(
            runs.column(key).to_pylist(), runs.column(_SOURCE).to_pylist(), strict=True
        ):
            newest[path] = max(rank, newest.get(path, -1))
        chosen = set(newest.items())
        merged: dict[str, pa.Table] = {}
        for name in self.kind.tables:
            whole = pa.concat_tables(sources[name])
            paths, ranks = whole.column(key).to_pylist(), whole.column(_SOURCE).to_pylist()
            keys = zip(paths, ranks, strict=True)
            mask = pa.array([k in chosen for k in keys], type=pa.bool_())
            kept = whole.filter(mask).drop_columns([_SOURCE])
            merged[name] = kept.sort_by([(c, "ascending") for c in self.kind.sort[name]])
        for name in self.kind.tables:  # steps, checks, then runs (the table readers start from)
            _write_atomic(merged[name], self.table_path(name))
        _fsync_dir(self.root)
        self._write_manifest(**{last: merged[last].num_rows})
        for number in numbers:
            for name in self.kind.tables:
                (folder / f"{number:06d}.{name}.parquet").unlink(missing_ok=True)
        return len(numbers)
