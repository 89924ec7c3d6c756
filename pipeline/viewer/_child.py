"""The live viewer in a child process, so that a recording keeps its own CPU.

Rerun's encoder costs about 0.4 µs a tick (a row id, two times and the fields of each
topic, LZ4-compressed), some 15–25 % of what the recorder itself spends per tick. In a
child process it runs on the other core. The recorder copies each block into a ring in
shared memory (:mod:`pipeline.viewer._ring`) and, once a batch (``batch_s`` of wall time)
is in, writes the ring's new write position (8 bytes) to the child's stdin; the child
takes the blocks out and sends each batch with one ``send_columns`` per topic. The child
is a fresh interpreter (``python -m pipeline.viewer._child``; not ``multiprocessing``,
which re-imports the parent's ``__main__``), so rerun's import and the blueprint are
paid there too.

A child that fails (a viewer that cannot start, a file that cannot be written) makes the
next ``on_block`` or ``close`` raise :class:`TrialError` with its message; the recorder
then drops the live view and records on. A child that falls behind until the ring is
full holds the recorder for at most ``_FULL_WAIT_S``; then the batch is dropped and
counted.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import pickle
import struct
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from typing import Final

from pipeline.viewer._layout import gather
from pipeline.viewer._ring import RING_BYTES, RingReader, RingWriter
from pipeline.viewer._sink_parts import BatchingSink, SinkOptions
from trials.errors import TrialError
from trials.source import Block
from trials.wording import count

__all__ = ["ChildSink", "child_supported"]

#: How often the child looks for new blocks (and sends them to the viewer as one batch).
_PERIOD_S: Final = 0.05
#: How long a full ring may hold the recorder before a batch is dropped.
_FULL_WAIT_S: Final = 1.0
#: How long closing waits for the child to send what it holds.
_CLOSE_TIMEOUT_S: Final = 180.0
#: The message after the last write position: the recording is over.
_STOP: Final = 2**64 - 1
_MESSAGE: Final = struct.Struct("<Q")
#: Marks the child's own error line among rerun's log lines on its stderr.
_ERROR_MARK: Final = "trial-live-view error: "


def child_supported() -> bool:
    """Whether the live view can run in a child process here (POSIX: descriptors are
    passed to it)."""
    return os.name == "posix"


def _keep_off_this_cpu(pid: int) -> None:
    """Keep the child (and the threads it will start) off the CPU the recorder runs on.

    Rerun's threads (a batcher, a forwarder, tokio workers, a file writer) otherwise
    wake on the recorder's CPU while it sleeps between blocks and leave its caches cold;
    measured on a 1×-paced recorder: +11.3 % pinned against +13–19 % unpinned, before
    the ring's other changes (bench/README.md, Rerun). Linux only; a no-op with one CPU
    or where not allowed.
    """
    if not hasattr(os, "sched_setaffinity"):
        return
    try:
        with open("/proc/self/stat", "rb") as f:
            here = int(f.read().rsplit(b")", 1)[1].split()[36])  # field 39: processor
        others = os.sched_getaffinity(0) - {here}
        if others:
            os.sched_setaffinity(pid, others)
    except (OSError, ValueError, IndexError):
        pass


class ChildSink(BatchingSink):
    """A :class:`pipeline.viewer.LiveView` that batches blocks on the wall clock and
    streams them through a child process, which sends them to the outputs of ``options``
    (picklable: plain ``str`` and ``dict``)."""

    def __init__(
        self,
        options: SinkOptions,
        *,
        batch_s: float,
        clock: Callable[[], float],
        ring_bytes: int = RING_BYTES,
    ) -> None:
        self._ring = RingWriter(ring_bytes)
        # stderr to a file, not a pipe: a chatty child must never block on it.
        self._stderr = tempfile.TemporaryFile()  # noqa: SIM115 (closed in _finish)
        try:
            self._proc = subprocess.Popen(
                [sys.executable, "-m", "pipeline.viewer._child",
                 "--ring-fd", str(self._ring.fd), "--ring-bytes", str(ring_bytes)],
                stdin=subprocess.PIPE,
                stderr=self._stderr,
                pass_fds=(self._ring.fd,),
            )  # fmt: skip
        except OSError as exc:
            self._ring.close()
            self._stderr.close()
            raise TrialError(f"live view: cannot start its process: {exc}") from None
        _keep_off_this_cpu(self._proc.pid)
        assert self._proc.stdin is not None
        self._pipe = self._proc.stdin
        start = pickle.dumps(options, protocol=pickle.HIGHEST_PROTOCOL)
        self._pipe.write(_MESSAGE.pack(len(start)) + start)
        self._pipe.flush()
        os.set_blocking(self._pipe.fileno(), False)  # a stuck child must not stall us
        super().__init__(batch_s=batch_s, clock=clock)
        self._told = 0  # the write position the child has been told of
        self._closed = False
        self.state_rows = 0
        #: Batches dropped because the child fell behind by a whole ring.
        self.dropped_batches = 0

    def _send_batch(self, blocks: list[Block]) -> None:
        rows = 0  # a child that died shows when _tell writes to its pipe
        for group in self._ring.records(blocks):
            if not self._put(group):
                self.dropped_batches += 1
                break
            rows += sum(int(b.state.shape[0]) for b in group)
        self.state_rows += rows
        self._tell()

    def _put(self, blocks: list[Block]) -> bool:
        """Into the ring, waiting (at most ``_FULL_WAIT_S``) for the child to make room."""
        if self._ring.put(blocks):
            return True
        self._tell()  # it can only free what it has been told of
        deadline = time.monotonic() + _FULL_WAIT_S
        while time.monotonic() < deadline and self._proc.poll() is None:
            time.sleep(0.002)
            if self._ring.put(blocks):
                return True
        if self._proc.poll() is not None:
            raise self._failure()
        return False

    def _tell(self) -> None:
        """The child learns the write position (a message it missed is covered by the next)."""
        if self._ring.write_pos == self._told:
            return
        try:
            os.write(self._pipe.fileno(), _MESSAGE.pack(self._ring.write_pos))
        except BlockingIOError:
            return  # its pipe is full: the next message carries a later position
        except OSError:  # the child is gone
            raise self._failure() from None
        self._told = self._ring.write_pos

    def _finish(self) -> None:
        self._closed = True
        with contextlib.suppress(OSError):
            self._pipe.close()
        self._ring.close()
        self._stderr.close()

    def _failure(self) -> TrialError:
        """The child's last error line; the child and the files are done with."""
        self._proc.wait()
        self._stderr.seek(0)
        err = self._stderr.read().decode(errors="replace").strip()
        self._finish()
        lines = err.splitlines()
        marked = [ln.removeprefix(_ERROR_MARK) for ln in lines if ln.startswith(_ERROR_MARK)]
        why = marked[-1] if marked else (lines[-1] if lines else "")
        return TrialError(f"live view: {why or f'exit code {self._proc.returncode}'}")

    def close(self) -> None:
        """Send what is held, let the child finish its recording and wait for it."""
        if self._closed:
            return
        try:
            self._send()
            os.set_blocking(self._pipe.fileno(), True)
            with contextlib.suppress(OSError):  # a child gone is reported below
                self._pipe.write(_MESSAGE.pack(self._ring.write_pos) + _MESSAGE.pack(_STOP))
                self._pipe.close()
            self._proc.wait(_CLOSE_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self._proc.kill()
            self._proc.wait()
            self._finish()
            raise TrialError("live view: the viewer process did not finish in time") from None
        if self._proc.returncode != 0:
            raise self._failure()
        self._finish()
        if self.dropped_batches:
            lost = count(self.dropped_batches, "batch", "batches")
            msg = f"live view: {lost} dropped (the viewer fell behind)"
            raise TrialError(msg)


def _positions(fd: int, period_s: float) -> Iterator[int]:
    """Every ``period_s``, the newest write position the recorder has sent, then
    ``_STOP``; ends early at end of file.

    The child sleeps on its own clock and reads its pipe without blocking, so the
    recorder's write never has a sleeper to wake (on another CPU, in a VM, that wake-up
    cost the recorder ~70 µs a batch); the pipe still orders its memory writes before
    the position it sends.
    """
    os.set_blocking(fd, False)
    held = b""
    while True:
        time.sleep(period_s)
        ended = False
        while True:
            try:
                chunk = os.read(fd, 65536)
            except BlockingIOError:
                break
            if not chunk:
                ended = True
                break
            held += chunk
        whole = len(held) - len(held) % _MESSAGE.size
        values = [v for (v,) in _MESSAGE.iter_unpack(held[:whole])]
        held = held[whole:]
        positions = [v for v in values if v != _STOP]
        if positions:
            yield max(positions)
        if _STOP in values:
            yield _STOP
            return
        if ended:
            return


def _read_start(fd: int) -> SinkOptions:
    def exactly(n: int) -> bytes:
        out = b""
        while len(out) < n:
            if not (chunk := os.read(fd, n - len(out))):
                raise EOFError
            out += chunk
        return out

    (size,) = _MESSAGE.unpack(exactly(_MESSAGE.size))
    options = pickle.loads(exactly(size))
    assert isinstance(options, SinkOptions)
    return options


def _main(argv: list[str] | None = None) -> int:
    """The child: the options of an :class:`InProcessSink`, then write positions, on stdin."""
    from pipeline.viewer._live import InProcessSink

    ap = argparse.ArgumentParser(prog="python -m pipeline.viewer._child")
    ap.add_argument("--ring-fd", type=int, required=True)
    ap.add_argument("--ring-bytes", type=int, required=True)
    args = ap.parse_args(argv)
    stdin = sys.stdin.fileno()
    ring = RingReader(args.ring_fd, args.ring_bytes)
    try:
        sink = InProcessSink(_read_start(stdin), batch_s=0.0)
        try:
            for pos in _positions(stdin, _PERIOD_S):
                if pos == _STOP:
                    break
                blocks = list(ring.take(pos))  # all that came in one period: one batch
                if blocks:
                    sink.on_block(_joined(blocks))
        finally:
            sink.close()
    except EOFError:  # the recorder went away before it began
        return 0
    except TrialError as exc:
        print(f"{_ERROR_MARK}{exc}", file=sys.stderr)
        return 2
    finally:
        ring.close()
    return 0


def _joined(blocks: list[Block]) -> Block:
    return Block(
        state=gather([b.state for b in blocks]),
        plant=gather([b.plant for b in blocks]),
        nozzles=gather([b.nozzles for b in blocks]),
        events=[e for b in blocks for e in b.events],
    )


if __name__ == "__main__":
    sys.exit(_main())
