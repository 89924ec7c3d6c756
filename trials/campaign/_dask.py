"""The dask engine (``--dask tcp://host:8786``): the same tasks as the local pool,
submitted to a running dask.distributed scheduler.

A task is one log, or a few small ones (:mod:`~trials.campaign._grouping`: a task's round
trip through the scheduler costs about a tenth of a 30 s log's analysis): the paths go
out (each file is read where it lies, on a path every worker sees), the rows come back
(a few kB a log), never a log's arrays. Before the first task every worker imports the
pipeline once (:func:`~trials.campaign._work.warm`). A log whose task kills its worker
every time dask retries it (out of memory, say) becomes an error row, as a log that does
not load does. A worker's death counts against every task it held, so the keys of a
killed task that ran beside others (its group, the tasks queued on the same worker) are
each run again alone on the cluster, and only one that kills its worker alone is the
culprit. A scheduler that goes away mid-batch stops the batch with what was done kept.

Every worker process is prepared once (:func:`prepare_worker`): the task's warm-up, and
glibc's allocator given back its reuse of freed memory. When the batch connects it
submits one warm-up task to each worker and goes on (it reads its store meanwhile); a
``client.run`` did this on each worker's event loop, and the batch waited for it, 0.5 s,
before it even read its store. A worker that joins later, or that its nanny restarted,
is prepared by its first task. A dask
nanny starts its worker with ``MALLOC_TRIM_THRESHOLD_=65536`` (its
``distributed.nanny.pre-spawn-environ``, to hand memory back to the OS early); setting
that variable also fixes glibc's mmap threshold at 128 kB, so every array over 128 kB is
a fresh ``mmap`` whose pages fault in one by one and go back at ``free``. A 30 s log's
analysis allocates a few hundred such arrays: 53,000 page faults a log against 1,300 in
a pool worker, 1.4x its CPU time (measured, bench/README.md). The worker's memory is
still bounded: freed blocks over 32 MiB are unmapped, and a heap whose free top passes
64 MiB is trimmed.
"""

from __future__ import annotations

import logging
import os
import re
import uuid
from collections.abc import Callable, Generator, Sequence
from typing import Any, Final, TypeVar

from trials.campaign._grouping import take_group
from trials.campaign._local import LOG_TASK, EngineFault, Task
from trials.errors import TrialError

__all__ = ["DaskEngine", "prepare_worker"]

_T = TypeVar("_T")
_ADDRESS: Final = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+$")
#: How long to wait for the scheduler to answer, and then for a worker to join it.
CONNECT_TIMEOUT_S: Final = 5.0
WORKER_TIMEOUT_S: Final = 60.0

#: glibc's mallopt parameters (malloc.h) and the values a prepared worker runs with: the
#: ceiling glibc's own adaptive mmap threshold reaches (32 MiB on 64-bit) and twice it.
_M_TRIM_THRESHOLD: Final = -1
_M_MMAP_THRESHOLD: Final = -3
MMAP_THRESHOLD_BYTES: Final = 32 * 1024 * 1024
TRIM_THRESHOLD_BYTES: Final = 2 * MMAP_THRESHOLD_BYTES

#: Whether this process (a dask worker) has been prepared: set by prepare_worker.
_prepared = False


def _reuse_freed_memory() -> bool:
    """Undo what ``MALLOC_TRIM_THRESHOLD_`` does to glibc's allocator (see the module
    docstring); True when done. Nothing to undo without the variable, and nothing to do
    on a C library without ``mallopt``."""
    if "MALLOC_TRIM_THRESHOLD_" not in os.environ:
        return False
    import ctypes

    try:
        mallopt = ctypes.CDLL(None).mallopt  # the C library this process runs on
    except (OSError, AttributeError):
        return False
    mallopt.argtypes = (ctypes.c_int, ctypes.c_int)
    return bool(mallopt(_M_MMAP_THRESHOLD, MMAP_THRESHOLD_BYTES)) and bool(
        mallopt(_M_TRIM_THRESHOLD, TRIM_THRESHOLD_BYTES)
    )


def prepare_worker(warm: Callable[[], None]) -> None:
    """Prepare this worker process for tasks, once: its allocator (see the module
    docstring), then ``warm``."""
    global _prepared
    if not _prepared:
        _reuse_freed_memory()
        warm()
        _prepared = True


def _run_task(task: Task, keys: list[Any], provenance: dict[str, Any]) -> list[Any]:
    prepare_worker(task.warm)  # once a worker process: at its first task
    return [task.work(key, provenance) for key in keys]


class DaskEngine:
    """Run ``task`` (default: analyse a log) on the workers of the dask scheduler at
    ``address``."""

    def __init__(self, address: str, *, task: Task = LOG_TASK) -> None:
        if not _ADDRESS.match(address):
            raise TrialError(f"--dask {address}: not a scheduler address (tcp://host:8786)")
        self.address = address
        self.task = task
        self._client: Any = None
        self._threads = 0
        self._lost = False  # the scheduler went away mid-batch
        self._warming: list[Any] = []  # the warm-up tasks, held until the batch ends
        self._batched_level: int | None = None  # distributed.batched's, while connected

    def connect(self) -> None:
        """Reach the scheduler and wait for a worker; raises :class:`TrialError` (bad
        input: exit 2) when it does not answer or has no worker."""
        try:
            from distributed import Client
        except ImportError as exc:
            raise TrialError(f"--dask needs dask.distributed ({exc})") from None
        try:
            self._client = Client(  # type: ignore[no-untyped-call]
                self.address, timeout=CONNECT_TIMEOUT_S, set_as_default=False
            )
        except (OSError, TimeoutError) as exc:
            why = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise TrialError(
                f"--dask {self.address}: the scheduler does not answer ({why})"
            ) from None
        try:
            self._client.wait_for_workers(1, timeout=WORKER_TIMEOUT_S)
        except TimeoutError:
            self.close()
            raise TrialError(
                f"--dask {self.address}: no worker joined in {WORKER_TIMEOUT_S:g} s"
            ) from None
        # When the scheduler goes away, the client's background sender logs "Batched Comm
        # Closed" with its traceback on stderr (at INFO, dask's default level), at a moment
        # that depends on what it was sending: the batch says it in one line instead.
        batched = logging.getLogger("distributed.batched")
        self._batched_level = batched.level
        batched.setLevel(logging.WARNING)
        info = self._client.scheduler_info(n_workers=-1)
        self._threads = sum(w.get("nthreads", 1) for w in info["workers"].values())
        # Every worker warms now, in a task of its own (not a client.run on its event
        # loop), while this process reads the store: not waited for here.
        self._warming = [
            self._client.submit(
                prepare_worker,
                self.task.warm,
                workers=[address],
                allow_other_workers=False,
                pure=False,
                key=f"trial-warm-{uuid.uuid4().hex}",
            )
            for address in info["workers"]
        ]

    def close(self) -> None:
        if self._client is None:
            return
        client, self._client = self._client, None
        self._warming = []
        try:
            self._close(client)
        finally:
            if self._batched_level is not None:
                logging.getLogger("distributed.batched").setLevel(self._batched_level)
                self._batched_level = None

    def _close(self, client: Any) -> None:
        if not self._lost:
            client.close()
            return
        # The client is still trying to reconnect to the lost scheduler; closing cancels
        # that, and dask's client logs the cancellation as an ERROR with its traceback on
        # stderr, below the batch's one line that says the scheduler went away.
        logger = logging.getLogger("distributed.client")
        level = logger.level
        logger.setLevel(logging.CRITICAL)
        try:
            client.close()
        finally:
            logger.setLevel(level)

    def describe(self) -> str:
        return f"dask {self.address}, {self._threads} worker threads"

    def start(self, keys: int | None = None) -> None:
        """Nothing to start: the cluster's workers run already (their first tasks warm
        them)."""

    def call(self, fn: Callable[[], _T]) -> _T:
        """``fn()`` on a worker (the code that will analyse: the analysis parameters'
        hash, whose stages a worker imports anyway and this process then never does),
        or here before :meth:`connect`."""
        if self._client is None:
            return fn()
        try:
            return self._client.submit(fn, pure=False).result()  # type: ignore[no-any-return]
        except Exception as exc:  # the function's own failure, or the worker's set-up
            raise self._worker_failed(exc) from None

    def _worker_failed(self, exc: Exception) -> EngineFault:
        why = str(exc).strip().splitlines()[0] if str(exc).strip() else ""
        return EngineFault(
            f"--dask {self.address}: a worker failed outside the analysis "
            f"({type(exc).__name__}: {why}); is trial installed there?"
        )

    def run(self, keys: Sequence[Any], provenance: dict[str, Any]) -> Generator[Any, None, None]:
        if not keys:
            return
        if self._client is None:
            self.connect()
        from distributed import as_completed
        from distributed.client import FutureCancelledError
        from distributed.scheduler import KilledWorker

        client = self._client
        task = self.task
        by_future: dict[Any, tuple[list[Any], bool]] = {}  # its keys, whether run alone
        todo = list(reversed(keys))
        # Keys of a task that killed its worker beside other tasks: each is run again
        # alone on the cluster, since a worker's death counts against every task it held.
        suspects: list[Any] = []

        def submit(group: list[Any], *, alone: bool = False) -> Any:
            fut = client.submit(
                _run_task,
                task,
                group,
                provenance,
                pure=False,
                key=f"trial-{task.noun}-{uuid.uuid4().hex}",
            )
            by_future[fut] = (group, alone)
            return fut

        def more() -> list[Any]:
            if suspects:  # one at a time, once nothing else is in flight
                return [] if by_future else [submit([suspects.pop()], alone=True)]
            new = []
            while todo and len(by_future) < window:
                new.append(submit(take_group(todo, self._threads, task.size_bytes)))
            return new

        # A bounded number in flight: an interrupt has little to cancel, and the
        # scheduler holds a few hundred small results at most.
        window = max(2, 2 * self._threads)
        pending = as_completed(more(), loop=client.loop)  # type: ignore[no-untyped-call]
        try:
            for fut in pending:
                group, alone = by_future.pop(fut)
                try:
                    results = fut.result()
                except KilledWorker:
                    results = []
                    if alone:  # nothing else ran beside it: it is the one
                        why = "killed its dask worker on every try (out of memory?)"
                        results = [task.killed(group[0], why, provenance)]
                    else:
                        suspects.extend(reversed(group))
                except (OSError, TimeoutError, FutureCancelledError) as exc:
                    self._lost = True
                    # dask's own message can run over lines ("... connection-lost.\nClient
                    # lost the connection ..."): its first says what happened
                    why = str(exc).strip().splitlines()[0] if str(exc).strip() else repr(exc)
                    held = sum(len(g) for g, _alone in by_future.values())
                    left = len(todo) + len(suspects) + held + len(group)
                    raise EngineFault(
                        f"--dask {self.address}: lost the scheduler ({why}); "
                        f"{left} {task.noun}s not done: run again to resume"
                    ) from None
                except Exception as exc:  # outside the work's own catch: a worker's set-up
                    raise self._worker_failed(exc) from None
                for new in more():
                    pending.add(new)  # type: ignore[no-untyped-call]
                yield from results
        finally:
            for fut in list(by_future):
                fut.cancel()
            self.close()
