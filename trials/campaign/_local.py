"""The local engine: a process pool on this machine (``--workers N``), or the calling
process itself for one worker (no pool to start, the same rows)."""

from __future__ import annotations

import multiprocessing
import signal
from collections.abc import Generator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from typing import Any

from trials.campaign._rows import FileKey, LogRows
from trials.campaign._work import analyse_log, warm
from trials.errors import TrialError

__all__ = ["EngineFault", "LocalEngine"]


class EngineFault(TrialError, RuntimeError):
    """A worker died or the cluster went away mid-batch (exit 3; what was done is kept)."""


def _init_worker() -> None:
    # Ctrl-C reaches the whole process group: only the parent acts on it (it keeps what
    # is done and stops the pool); a worker interrupted mid-log would break the pool.
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    warm()


class LocalEngine:
    """Analyse logs on ``workers`` processes, yielding rows as each log is done."""

    def __init__(self, workers: int) -> None:
        if workers < 1:
            raise TrialError(f"--workers {workers}: must be at least 1")
        self.workers = workers

    def close(self) -> None:
        """Nothing to release: the pool lives only while :meth:`run` runs."""

    def describe(self) -> str:
        return f"{self.workers} local worker{'s' if self.workers != 1 else ''}"

    def run(
        self, keys: Sequence[FileKey], provenance: dict[str, Any]
    ) -> Generator[LogRows, None, None]:
        if not keys:
            return
        if self.workers == 1 or len(keys) == 1:
            warm()
            for key in keys:
                yield analyse_log(key, provenance)
            return
        context = multiprocessing.get_context("spawn")  # no fork of a threaded parent
        pool = ProcessPoolExecutor(
            max_workers=min(self.workers, len(keys)), mp_context=context, initializer=_init_worker
        )
        try:
            # At most two tasks a worker in flight: an interrupt has little to cancel.
            todo = list(reversed(keys))
            running: set[Future[LogRows]] = set()
            while todo or running:
                while todo and len(running) < 2 * self.workers:
                    running.add(pool.submit(analyse_log, todo.pop(), provenance))
                done, running = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        left = len(todo) + len(running) + 1
                        raise EngineFault(
                            f"a worker process died (killed, or out of memory); {left} logs "
                            "not analysed: run the batch again to resume"
                        ) from None
        finally:
            pool.shutdown(wait=False, cancel_futures=True)
