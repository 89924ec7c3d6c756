"""The local engine: a process pool on this machine (``--workers N``), or the calling
process itself for one worker (no pool to start, the same rows).

An engine runs a :class:`Task`: analyse a log (``trial batch``, the default) or simulate
and analyse a point of a sweep (``trial sweep``); both engines take either."""

from __future__ import annotations

import multiprocessing
import os
import signal
import sys
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import TYPE_CHECKING, Any, Final, NamedTuple, TypeVar

from trials.campaign._work import analyse_log, warm
from trials.errors import EXIT_FAULT, TrialError

if TYPE_CHECKING:  # the rows (numpy under them) load in the worker, with its first log
    from trials.campaign._rows import FileKey, LogRows

__all__ = ["LOG_TASK", "EngineFault", "LocalEngine", "Task"]

_T = TypeVar("_T")

#: The variables that size the BLAS/OpenMP thread pools of numpy and scipy.
_BLAS_THREADS: Final = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


class Task(NamedTuple):
    """What an engine runs: ``work(key, provenance)`` per key (module-level functions, so
    that they pickle by name), ``warm()`` once per worker before its first key, and
    ``killed(key, message, provenance)``: the result of a key whose task killed its
    worker on every retry. ``noun`` names a key in messages (``log``, ``point``).
    ``size_bytes(key)``, when given, lets an engine whose every task costs a round trip
    (dask) put several small keys in one task (:mod:`trials.campaign._grouping`)."""

    work: Callable[[Any, dict[str, Any]], Any]
    warm: Callable[[], None]
    killed: Callable[[Any, str, dict[str, Any]], Any]
    noun: str
    size_bytes: Callable[[Any], int] | None = None


def _killed_log(key: FileKey, message: str, provenance: dict[str, Any]) -> LogRows:
    from trials.campaign._rows import error_rows

    return error_rows(key, f"{key.path}: {message}", provenance=provenance)


def _log_bytes(key: FileKey) -> int:
    return key.size_bytes


#: ``trial batch``'s task: one log analysed into its rows.
LOG_TASK: Final = Task(analyse_log, warm, _killed_log, "log", _log_bytes)


class EngineFault(TrialError, RuntimeError):
    """A worker died or the cluster went away mid-batch (exit 3; what was done is kept)."""

    exit_code = EXIT_FAULT


def _started() -> None:
    """A no-op call: submitted once a worker, it makes the pool start them all."""


#: prctl(2): the signal a process gets when the thread that started it ends.
_PR_SET_PDEATHSIG: Final = 1


def _die_with(parent: int) -> None:
    """End this worker when ``parent`` does. A pool's workers all hold both ends of its
    task queue, so none ever reads an end of file there: when the batch was killed
    (SIGKILL, the OOM killer) they waited forever, each with the pipeline in memory. Linux
    only (elsewhere they still wait); the pool starts its workers from the thread that
    submits, the one whose end the signal follows."""
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        prctl = ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):
        return
    prctl(_PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() != parent:  # it ended before the line above
        os._exit(1)


def _init_worker(warm_up: Callable[[], None], every_core: bool, parent: int) -> None:
    _die_with(parent)
    # Ctrl-C reaches the whole process group: only the parent acts on it (it keeps what
    # is done and stops the pool); a worker interrupted mid-log would break the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if every_core:  # no idle core for the loader's read-ahead thread to use
        from pipeline.loader import use_read_ahead

        use_read_ahead(False)
    warm_up()


def _cores() -> int:
    """The cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


class LocalEngine:
    """Run ``task`` (default: analyse a log) on ``workers`` processes, yielding each
    key's result as it is done."""

    def __init__(self, workers: int, *, task: Task = LOG_TASK) -> None:
        if workers < 1:
            raise TrialError(f"--workers {workers}: must be at least 1")
        self.workers = workers
        self.task = task
        self._pool: ProcessPoolExecutor | None = None

    def close(self) -> None:
        """Stop the pool if :meth:`start` started one that :meth:`run` did not use."""
        if self._pool is not None:
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None

    def describe(self) -> str:
        return f"{self.workers} local worker{'s' if self.workers != 1 else ''}"

    def start(self, keys: int | None = None) -> None:
        """Start every worker now (no more than ``keys``, when the caller knows how many
        it has), so that they import the pipeline while the caller goes on (it imports
        the store, hashes, reads the store, waits for :meth:`call`); :meth:`run` uses
        them. Nothing to start for one worker or one key (the calling process does the
        work)."""
        workers = self.workers if keys is None else min(self.workers, keys)
        if workers > 1 and self._pool is None:
            self._pool = self._start(workers)

    def _start(self, workers: int) -> ProcessPoolExecutor:
        # One BLAS thread a worker, set before the workers start: a spawned worker loads
        # numpy (and OpenBLAS, which reads these once) while it unpickles its first call,
        # before warm() runs; two workers of two BLAS threads each oversubscribe the cores.
        for var in _BLAS_THREADS:
            os.environ.setdefault(var, "1")
        context = multiprocessing.get_context("spawn")  # no fork of a threaded parent
        pool = ProcessPoolExecutor(
            max_workers=workers,
            mp_context=context,
            initializer=_init_worker,
            initargs=(self.task.warm, workers >= _cores(), os.getpid()),
        )
        # A spawning pool starts a process per submit while none is idle (Python >= 3.9):
        # one call each starts them all at once, not one by one as tasks come.
        for _ in range(workers):
            pool.submit(_started)
        return pool

    def call(self, fn: Callable[[], _T]) -> _T:
        """``fn()`` in a worker of the started pool (the first one warm), else here."""
        if self._pool is None:
            return fn()
        try:
            return self._pool.submit(fn).result()
        except BrokenProcessPool:
            raise EngineFault("a worker process died while it started") from None

    def run(self, keys: Sequence[Any], provenance: dict[str, Any]) -> Generator[Any, None, None]:
        if not keys:
            return
        task = self.task
        if self._pool is None and (self.workers == 1 or len(keys) == 1):
            task.warm()
            for key in keys:
                yield task.work(key, provenance)
            return
        # the started pool, or one of no more workers than keys; this run shuts it down
        pool = self._pool or self._start(min(self.workers, len(keys)))
        self._pool = None
        todo = list(reversed(keys))
        running: set[Future[Any]] = set()
        yielded = 0
        try:
            # At most two tasks a worker in flight: an interrupt has little to cancel.
            while todo or running:
                while todo and len(running) < 2 * self.workers:
                    # submit() raises too once a worker has died since the last result
                    running.add(pool.submit(task.work, todo.pop(), provenance))
                done, running = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    yield fut.result()
                    yielded += 1
        except BrokenProcessPool:
            # every task in flight fails with the pool, several of them in one `done`
            left = len(keys) - yielded
            raise EngineFault(
                f"a worker process died (killed, or out of memory); {left} "
                f"{task.noun}s not done: run it again to resume"
            ) from None
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
