"""The dask engine (``--dask tcp://host:8786``): the same tasks as the local pool,
submitted to a running dask.distributed scheduler.

A task is one log: its path goes out (the file is read where it lies, on a path every
worker sees), its rows come back (a few kB), never the log's arrays. Before the first
task every worker imports the pipeline once (:func:`~trials.campaign._work.warm`). A log
whose task kills its worker every time dask retries it (out of memory, say) becomes an
error row, as a log that does not load does; a scheduler that goes away mid-batch stops
the batch with what was done kept.
"""

from __future__ import annotations

import re
import uuid
from collections.abc import Generator, Sequence
from typing import Any, Final

from trials.campaign._local import LOG_TASK, EngineFault, Task
from trials.errors import TrialError

__all__ = ["DaskEngine"]

_ADDRESS: Final = re.compile(r"^(tcp|tls|inproc|ucx|ws|wss)://[^\s/]+$")
#: How long to wait for the scheduler to answer, and then for a worker to join it.
CONNECT_TIMEOUT_S: Final = 5.0
WORKER_TIMEOUT_S: Final = 60.0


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
        self._client.run(self.task.warm)
        info = self._client.scheduler_info(n_workers=-1)
        self._threads = sum(w.get("nthreads", 1) for w in info["workers"].values())

    def close(self) -> None:
        if self._client is not None:
            self._client.close()
            self._client = None

    def describe(self) -> str:
        return f"dask {self.address}, {self._threads} worker threads"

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
        by_future: dict[Any, Any] = {}
        todo = list(reversed(keys))

        def submit() -> Any:
            key = todo.pop()
            fut = client.submit(
                task.work, key, provenance, pure=False, key=f"trial-{task.noun}-{uuid.uuid4().hex}"
            )
            by_future[fut] = key
            return fut

        # A bounded number in flight: an interrupt has little to cancel, and the
        # scheduler holds a few hundred small results at most.
        window = max(2, 2 * self._threads)
        first = [submit() for _ in range(min(window, len(todo)))]
        pending = as_completed(first, loop=client.loop)  # type: ignore[no-untyped-call]
        try:
            for fut in pending:
                key = by_future.pop(fut)
                try:
                    yield fut.result()
                except KilledWorker:
                    why = "killed its dask worker on every try (out of memory?)"
                    yield task.killed(key, why, provenance)
                except (OSError, TimeoutError, FutureCancelledError) as exc:
                    raise EngineFault(
                        f"--dask {self.address}: lost the scheduler ({exc}); "
                        f"{len(todo) + len(by_future) + 1} {task.noun}s not done: "
                        "run again to resume"
                    ) from None
                if todo:
                    pending.add(submit())  # type: ignore[no-untyped-call]
        finally:
            for fut in list(by_future):
                fut.cancel()
            self.close()
