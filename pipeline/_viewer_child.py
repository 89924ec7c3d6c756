"""The live viewer in a child process, so that a recording keeps its own CPU.

Rerun's encoder costs about 0.4 µs a tick (a row id, two times and the fields of each
topic, LZ4-compressed), some 15–25 % of what the recorder itself spends per tick. In a
child process it runs on the other core: the recorder only gathers each batch and a
writer thread pickles it into the child's stdin. The child is a fresh interpreter
(``python -m pipeline._viewer_child``; not ``multiprocessing``, which re-imports the
parent's ``__main__``), so rerun's import and the blueprint are paid there too.

A child that fails (a viewer that cannot start, a file that cannot be written) makes the
next ``on_block`` or ``close`` raise :class:`TrialError` with its message; the recorder
then drops the live view and records on.
"""

from __future__ import annotations

import contextlib
import pickle
import queue
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable, Mapping
from typing import IO, Any, Final

from pipeline._viewer_layout import gather
from trials.errors import TrialError
from trials.source import Block

__all__ = ["ChildSink"]

#: Batches held for the child (at 75 ms a batch: 20 s) before batches are dropped.
_QUEUE_BATCHES: Final = 256
#: How long closing waits for the child to send what it holds.
_CLOSE_TIMEOUT_S: Final = 180.0
_STOP: Final = None
#: Marks the child's own error line among rerun's log lines on its stderr.
_ERROR_MARK: Final = "trial-live-view error: "


class ChildSink:
    """Batches blocks on the wall clock and streams them through a child process."""

    def __init__(
        self, kwargs: Mapping[str, Any], *, batch_s: float, clock: Callable[[], float]
    ) -> None:
        # stderr to a file, not a pipe: a chatty child must never block on it.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (closed in close/_failure)
        self._proc = subprocess.Popen(
            [sys.executable, "-m", "pipeline._viewer_child"],
            stdin=subprocess.PIPE,
            stderr=self._stderr,
        )
        self._outbox: queue.Queue[Any] = queue.Queue(maxsize=_QUEUE_BATCHES)
        self._outbox.put(dict(kwargs))
        self._writer = threading.Thread(target=self._write, name="trial-live-view", daemon=True)
        self._writer.start()
        self._batch_s = batch_s
        self._clock = clock
        self._last = clock()
        self._pending: list[Block] = []
        self._closed = False
        self.state_rows = 0
        #: Batches dropped because the child fell 20 s behind.
        self.dropped_batches = 0

    def _write(self) -> None:
        pipe: IO[bytes] | None = self._proc.stdin
        assert pipe is not None
        try:
            while True:
                item = self._outbox.get()
                pickle.dump(item, pipe, protocol=pickle.HIGHEST_PROTOCOL)
                pipe.flush()
                if item is _STOP:
                    break
        except (BrokenPipeError, OSError, ValueError):
            pass  # the child is gone: on_block/close report why
        finally:
            with contextlib.suppress(OSError):
                pipe.close()

    def _failure(self) -> TrialError:
        """The child's last error line; the child, the writer and the files are done with."""
        self._closed = True
        self._proc.wait()
        with contextlib.suppress(queue.Full):
            self._outbox.put_nowait(_STOP)
        self._writer.join(5.0)
        self._stderr.seek(0)
        err = self._stderr.read().decode(errors="replace").strip()
        self._stderr.close()
        lines = err.splitlines()
        marked = [ln.removeprefix(_ERROR_MARK) for ln in lines if ln.startswith(_ERROR_MARK)]
        why = marked[-1] if marked else (lines[-1] if lines else "")
        return TrialError(f"live view: {why or f'exit code {self._proc.returncode}'}")

    def on_block(self, block: Block) -> None:
        self._pending.append(block)
        if self._clock() - self._last >= self._batch_s:
            self._send()

    def _send(self) -> None:
        blocks, self._pending = self._pending, []
        self._last = self._clock()
        if not blocks:
            return
        if self._proc.poll() is not None:
            raise self._failure()
        batch = Block(
            state=gather([b.state for b in blocks]),
            plant=gather([b.plant for b in blocks]),
            nozzles=gather([b.nozzles for b in blocks]),
            events=[e for b in blocks for e in b.events],
        )
        try:
            self._outbox.put(batch, timeout=1.0)
        except queue.Full:  # a stuck viewer must not stall the recording
            self.dropped_batches += 1
            return
        self.state_rows += int(batch.state.shape[0])

    def close(self) -> None:
        """Send what is held, let the child finish its recording and wait for it."""
        if self._closed:
            return
        self._closed = True
        try:
            if self._proc.poll() is None:
                self._send()
        finally:
            self._outbox.put(_STOP)
            self._writer.join(_CLOSE_TIMEOUT_S)
            try:
                self._proc.wait(_CLOSE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self._proc.kill()
                self._proc.wait()
                self._stderr.close()
                raise TrialError("live view: the viewer process did not finish in time") from None
        if self._proc.returncode != 0:
            raise self._failure()
        self._stderr.close()
        if self.dropped_batches:
            msg = f"live view: {self.dropped_batches} batches dropped (the viewer fell behind)"
            raise TrialError(msg)


def _main() -> int:
    """The child: kwargs for :class:`LiveSink`, then blocks until ``None``, on stdin."""
    from pipeline.viewer import LiveSink

    stdin = sys.stdin.buffer
    try:
        kwargs = pickle.load(stdin)
        sink = LiveSink(**kwargs, batch_s=0.0, in_process=True)
        try:
            while (block := pickle.load(stdin)) is not _STOP:
                sink.on_block(block)
        finally:
            sink.close()
    except EOFError:  # the recorder went away without a goodbye: keep what came
        return 0
    except TrialError as exc:
        print(f"{_ERROR_MARK}{exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(_main())
