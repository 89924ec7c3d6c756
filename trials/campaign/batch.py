"""``trial batch``: analyse every log under some paths into a campaign store, once.

Flow: find the logs (``.mcap`` files under the folders, any file named itself), key each
by its content hash (blake2b, streamed), skip those the store holds with the same hash
and analysis parameters (unless ``force``), hand the rest to an engine (local process
pool, or a dask cluster), write results to fragments as they come, and compact once at
the end. An interrupt (Ctrl-C, SIGTERM) or a dead worker still writes and compacts what
was done; the next batch analyses only the rest.

Hashing is skipped for a log whose path, size and modification time (ns) equal the
store's: an edit that keeps both is not noticed without ``--force``. A log the store
does not hold yet is hashed by the worker that analyses it (``_work``), not here: the
parent only hashes a known log whose size or time changed, to tell an edit from a touch.
A batch with nothing to analyse reads a few columns of ``runs`` and starts no worker.
One with work starts the engine's workers as soon as it knows (they import the
pipeline meanwhile), largest log first; the parameters' hash, when the manifest does
not hold it for this code, comes from a worker (:meth:`Engine.call`), so that the parent
does not import the stages for it.
"""

from __future__ import annotations

import contextlib
import signal
import time
from collections.abc import Callable, Generator, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, TypeVar

import trials
from trials.campaign._find import find_logs
from trials.campaign._rows import FileKey
from trials.campaign._work import code_fingerprint, hash_file, params_hash
from trials.campaign.store import Store

__all__ = ["BatchSummary", "Engine", "drain", "find_logs", "hash_file", "run_batch"]

_T = TypeVar("_T")

#: Results buffered before they are written as a fragment (and after at most this long).
FLUSH_EVERY = 32
FLUSH_AFTER_S = 10.0


class Engine(Protocol):
    def describe(self) -> str: ...

    def close(self) -> None:
        """Release the engine (a cluster connection); :meth:`run` also does at its end."""
        ...

    def start(self, keys: int | None = None) -> None:
        """Start the workers ahead of :meth:`run` (no more than ``keys``, when known), if
        the engine has any to start; a second call does nothing."""
        ...

    def call(self, fn: Callable[[], _T]) -> _T:
        """``fn()`` where the work runs (a started worker), or here."""
        ...

    def run(self, keys: Sequence[Any], provenance: dict[str, Any]) -> Generator[Any, None, None]:
        """The result of every key (a log's rows, a point's row), in any order, each as
        it is done; closing the generator stops the work not yet started."""
        ...


@dataclass(frozen=True)
class BatchSummary:
    found: int
    analysed: int
    unchanged: int
    errors: int
    logs_with_failed_checks: int
    store_runs: int
    elapsed_s: float
    stopped_by: int = 0
    """The signal that stopped the batch (``signal.SIGINT``, ``signal.SIGTERM``), 0 if none."""

    @property
    def interrupted(self) -> bool:
        return self.stopped_by != 0

    def line(self, store: Path) -> str:
        stop = " (interrupted: run it again to resume)" if self.interrupted else ""
        return (
            f"batch: {self.found} logs, {self.analysed} analysed, {self.unchanged} unchanged, "
            f"{self.errors} errors, {self.logs_with_failed_checks} with a failed check; "
            f"{store}: {self.store_runs} runs; {self.elapsed_s:.1f} s{stop}"
        )


def _keys(logs: Sequence[Path], known: dict[str, tuple[str, int, int]]) -> list[FileKey]:
    """Each log's key; an empty ``content_hash`` for a log new to the store (its worker
    hashes it)."""
    keys = []
    for path in logs:
        try:
            st = path.stat()
            old = known.get(str(path))
            if old is None or not old[0]:
                digest = ""
            elif (old[1], old[2]) == (st.st_size, st.st_mtime_ns):
                digest = old[0]
            else:
                digest = hash_file(path)
        except OSError as exc:  # vanished or unreadable: an error row, not a stop
            keys.append(FileKey(str(path), f"unreadable: {exc.strerror or exc}", 0, 0))
            continue
        keys.append(FileKey(str(path), digest, st.st_size, st.st_mtime_ns))
    return keys


def _changed(key: FileKey, by_path: dict[str, dict[str, Any]]) -> bool:
    """Whether ``key`` is new to the store or its content changed (by its hash)."""
    return (
        not key.content_hash  # new, or one its worker could not hash: its worker hashes it
        or key.path not in by_path
        or by_path[key.path]["content_hash"] != key.content_hash
    )


class _Interrupted(BaseException):
    """SIGTERM, raised where the process is, as Ctrl-C raises KeyboardInterrupt: a
    BaseException, so that no ``except Exception`` swallows it. One worker runs the work
    in this process, where a stage's, a point's or numba's compiler's ``except
    Exception`` did: the log being analysed became a failed check, and the batch or the
    sweep went on to its end, exit 0."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


def _raise_interrupt(signum: int, _frame: Any) -> None:
    raise _Interrupted(signum)


def _on_sigterm(handler: Any) -> Any:
    """Install ``handler`` for SIGTERM (the main thread only can); return the old one."""
    try:
        return signal.signal(signal.SIGTERM, handler)
    except ValueError:  # not the main thread (an embedding application): leave it
        return None


def drain(
    store: Store,
    engine: Engine,
    todo: Sequence[Any],
    provenance: dict[str, Any],
    *,
    progress: Callable[[int, int], None] | None = None,
    flush_every: int = FLUSH_EVERY,
) -> tuple[int, int]:
    """Run ``todo`` on ``engine`` into ``store``: results go to a fragment every
    ``flush_every`` (or :data:`FLUSH_AFTER_S`), and whatever ends the run (the end,
    Ctrl-C, SIGTERM, an engine's fault) the last fragment is written and the store
    compacted. Returns (results, the signal that stopped the run: ``signal.SIGINT`` for
    Ctrl-C, ``signal.SIGTERM``, or 0 when it ran to its end); an engine's fault propagates
    after that. ``trial batch`` and ``trial sweep`` both run through here."""
    buffer: list[Any] = []
    count = 0
    stopped_by = 0
    last_flush = time.monotonic()
    previous = _on_sigterm(_raise_interrupt)
    done = engine.run(todo, provenance)
    try:
        if progress is not None:
            progress(0, len(todo))
        for result in done:
            buffer.append(result)
            count += 1
            if len(buffer) >= flush_every or time.monotonic() - last_flush > FLUSH_AFTER_S:
                store.write_fragment(buffer)
                buffer.clear()
                last_flush = time.monotonic()
            if progress is not None:
                progress(count, len(todo))
    except KeyboardInterrupt:
        stopped_by = signal.SIGINT
    except _Interrupted as exc:
        stopped_by = exc.signum
    finally:
        done.close()  # stops the pool: what is not started is cancelled
        if previous is not None:
            _on_sigterm(previous)
        with _signals_ignored():
            store.write_fragment(buffer)  # whatever happened, what is done is kept
            store.compact()
    return count, stopped_by


@contextlib.contextmanager
def _signals_ignored() -> Iterator[None]:
    """Ctrl-C and SIGTERM ignored while the last results are written and compacted: a
    second Ctrl-C there, the impatient kind, lost every result the first one had kept.
    SIGKILL still stops it; the tables stay whole either way."""
    try:
        old = {s: signal.signal(s, signal.SIG_IGN) for s in (signal.SIGINT, signal.SIGTERM)}
    except ValueError:  # not the main thread (an embedding application): leave them
        yield
        return
    try:
        yield
    finally:
        for signum, handler in old.items():
            signal.signal(signum, handler)


def run_batch(
    paths: Sequence[Path],
    store: Store,
    engine: Engine,
    *,
    force: bool = False,
    progress: Callable[[int, int], None] | None = None,
    flush_every: int = FLUSH_EVERY,
) -> BatchSummary:
    """Analyse the logs under ``paths`` into ``store`` (see the module docstring).

    Raises :class:`TrialError` for bad paths; :class:`~trials.campaign.store.StoreError`
    for a store this version does not read; an engine's fault after keeping what is done.
    """
    t0 = time.perf_counter()
    logs = find_logs(paths, skip=store.root)
    store.verify()  # a damaged table stops the batch now, not after its work
    store.compact()  # an interrupted batch's fragments first: they count as done
    columns = ("path", "content_hash", "size_bytes", "mtime_ns", "params_hash")
    runs = store.read("runs", [*columns, "status", "checks_failed"]).to_pylist()
    by_path = {r["path"]: r for r in runs}
    known = {p: (r["content_hash"], r["size_bytes"], r["mtime_ns"]) for p, r in by_path.items()}
    keys = _keys(logs, known)
    fingerprint = code_fingerprint()
    current = store.known_params_hash(fingerprint)
    if current is None:  # the analysis code changed, or a new store
        if force or any(_changed(k, by_path) for k in keys):
            # There is work: the workers start (importing the pipeline, seconds) while
            # the first of them computes the parameters' hash; the parent never imports
            # the stages for it.
            engine.start(len(keys))
        current = engine.call(params_hash)
        store.remember_params_hash(fingerprint, current)
    todo = [
        k
        for k in keys
        if force or _changed(k, by_path) or by_path[k.path]["params_hash"] != current
    ]
    todo.sort(key=lambda k: -k.size_bytes)  # the largest first: the shortest tail
    provenance = {"software_version": trials.__version__, "params_hash": current}
    analysed, stopped_by = 0, 0
    final = by_path
    if todo:  # nothing to do: no engine started, no table rewritten or read again
        analysed, stopped_by = drain(
            store, engine, todo, provenance, progress=progress, flush_every=flush_every
        )
        final = {
            r["path"]: r
            for r in store.read("runs", ["path", "status", "checks_failed"]).to_pylist()
        }
    named = [final[k.path] for k in keys if k.path in final]
    return BatchSummary(
        found=len(logs),
        analysed=analysed,
        unchanged=len(keys) - len(todo),
        errors=sum(1 for r in named if r["status"] == "error"),
        logs_with_failed_checks=sum(1 for r in named if (r["checks_failed"] or 0) > 0),
        store_runs=len(final),
        elapsed_s=time.perf_counter() - t0,
        stopped_by=stopped_by,
    )
