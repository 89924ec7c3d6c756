"""A ring of blocks in shared memory, from the recorder to the live view's child process.

The recorder (one producer) copies each block's arrays into the ring once and tells the
child (one consumer) how far it has written with an 8-byte message on a pipe; the child
copies the blocks out, hands the space back by advancing the read position in the ring's
header, and only then logs them. Compared with pickling batches down a pipe, the
recorder pays one ``memcpy`` per array and one small ``write`` per batch: no
serialisation, no writer thread, no copy into the kernel.

Memory: a ``memfd`` (Linux) or an unlinked temporary file (other POSIX systems), passed
to the child by file descriptor, so nothing is left behind whichever process dies.

Layout: a 64-byte header (``[0]`` the read position, written only by the consumer), then
``capacity_bytes`` of records. Positions are absolute byte counts, the offset is the
position modulo the capacity. A record is a 64-byte head of eight little-endian
``uint64`` (kind, state rows, plant rows, nozzle rows, event bytes, record bytes, 0, 0)
and the raw bytes of the three arrays (contract dtypes) and of the pickled events, padded
to a multiple of 64 bytes. A record never wraps: where the end of the ring is too short
for it, a ``_SKIP`` head sends the reader back to the start.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import tempfile
from collections.abc import Iterator, Sequence
from typing import Final

import numpy as np

from trials.contract import NOZZLE_DTYPE, PLANT_DTYPE, STATE_DTYPE
from trials.source import Block

__all__ = ["RING_BYTES", "RingReader", "RingWriter"]

#: Capacity of the ring: ~5 min of a 1 kHz trial at 1× pace, ~2 s of the simulator flat out.
RING_BYTES: Final = 64 * 1024 * 1024
_HEAD: Final = 64
_BLOCK: Final = 1
_SKIP: Final = 2
_DTYPES: Final = (STATE_DTYPE, PLANT_DTYPE, NOZZLE_DTYPE)


def _round_up(n: int) -> int:
    return (n + _HEAD - 1) // _HEAD * _HEAD


def _shared_fd(size: int) -> int:
    """A file descriptor of ``size`` zeroed bytes that other processes can map."""
    if hasattr(os, "memfd_create"):
        fd = os.memfd_create("trial-live-view", os.MFD_CLOEXEC)
    else:  # pragma: no cover - macOS and other POSIX systems
        fd, path = tempfile.mkstemp(prefix="trial-live-view-")
        os.unlink(path)
    try:
        os.ftruncate(fd, size)
    except OSError:
        os.close(fd)
        raise
    return fd


class _Ring:
    """The mapping both ends share."""

    def __init__(self, fd: int, capacity_bytes: int) -> None:
        if capacity_bytes <= 0 or capacity_bytes % _HEAD:
            raise ValueError(f"capacity must be a positive multiple of {_HEAD} bytes")
        self.fd = fd
        self.capacity_bytes = capacity_bytes
        self._map = mmap.mmap(fd, _HEAD + capacity_bytes)
        self._bytes = np.frombuffer(self._map, np.uint8)
        self._header = self._bytes[:_HEAD].view("<u8")
        self.data = self._bytes[_HEAD:]

    @property
    def read_pos(self) -> int:
        return int(self._header[0])

    @read_pos.setter
    def read_pos(self, pos: int) -> None:
        self._header[0] = pos

    def head_at(self, offset: int) -> np.ndarray:
        return self.data[offset : offset + _HEAD].view("<u8")

    def close(self) -> None:
        """Unmap and close the descriptor (idempotent)."""
        if self._map.closed:
            return
        del self._header, self.data, self._bytes  # exported views keep a map open
        self._map.close()
        with contextlib.suppress(OSError):
            os.close(self.fd)


class RingWriter(_Ring):
    """The recorder's end: creates the shared memory and writes blocks into it."""

    def __init__(self, capacity_bytes: int = RING_BYTES) -> None:
        super().__init__(_shared_fd(_HEAD + capacity_bytes), capacity_bytes)
        #: Where the next record goes (absolute).
        self.write_pos = 0

    def put(self, blocks: Sequence[Block]) -> bool:
        """Copy ``blocks`` in as one record (their arrays joined); ``False`` (nothing
        written) if it does not fit in the space the reader has handed back."""
        columns = [
            [np.ascontiguousarray(a, dtype=dt).view(np.uint8).reshape(-1) for a in arrays]
            for arrays, dt in (
                ([b.state for b in blocks], STATE_DTYPE),
                ([b.plant for b in blocks], PLANT_DTYPE),
                ([b.nozzles for b in blocks], NOZZLE_DTYPE),
            )
        ]
        listed = [e for b in blocks for e in b.events]
        events = pickle.dumps(listed, protocol=pickle.HIGHEST_PROTOCOL) if listed else b""
        nbytes = [sum(r.shape[0] for r in raw) for raw in columns]
        size = _round_up(_HEAD + sum(nbytes) + len(events))
        offset = self.write_pos % self.capacity_bytes
        skip = self.capacity_bytes - offset if offset + size > self.capacity_bytes else 0
        free = self.capacity_bytes - (self.write_pos - self.read_pos)
        if skip + size > free:
            return False
        if skip:
            self.head_at(offset)[:2] = (_SKIP, skip)
            self.write_pos += skip
            offset = 0
        at = offset + _HEAD
        for raw, n in zip(columns, nbytes, strict=True):
            if n:
                np.concatenate(raw, out=self.data[at : at + n])
            at += n
        self.data[at : at + len(events)] = np.frombuffer(events, np.uint8)
        rows = [n // dt.itemsize for n, dt in zip(nbytes, _DTYPES, strict=True)]
        self.head_at(offset)[:6] = (_BLOCK, *rows, len(events), size)
        self.write_pos += size
        return True

    def records(self, blocks: Sequence[Block]) -> Iterator[list[Block]]:
        """``blocks`` in groups of at most an eighth of the ring each, a block too large
        for one cut by rows (its nozzles and events go with its first part)."""
        limit = self.capacity_bytes // 8
        group: list[Block] = []
        held = 0
        for block in blocks:
            for piece in self._pieces(block, limit):
                n = piece.state.nbytes + piece.plant.nbytes + piece.nozzles.nbytes
                if group and held + n > limit:
                    yield group
                    group, held = [], 0
                group.append(piece)
                held += n
        if group:
            yield group

    @staticmethod
    def _pieces(block: Block, limit: int) -> Iterator[Block]:
        if block.state.nbytes + block.plant.nbytes + block.nozzles.nbytes <= limit:
            yield block
            return
        rows = max(1, limit // (2 * (STATE_DTYPE.itemsize + PLANT_DTYPE.itemsize)))
        longest = max(block.state.shape[0], block.plant.shape[0], 1)
        for k0 in range(0, longest, rows):
            first = k0 == 0
            yield Block(
                state=block.state[k0 : k0 + rows],
                plant=block.plant[k0 : k0 + rows],
                nozzles=block.nozzles if first else block.nozzles[:0],
                events=block.events if first else [],
            )


class RingReader(_Ring):
    """The child's end: maps the recorder's descriptor and takes blocks out of it."""

    def take(self, upto_pos: int) -> Iterator[Block]:
        """Every block written before ``upto_pos``, copied out; the space is handed back
        as each is taken."""
        pos = self.read_pos
        while pos < upto_pos:
            offset = pos % self.capacity_bytes
            head = [int(v) for v in self.head_at(offset)[:6]]
            kind = head[0]
            size = head[1] if kind == _SKIP else head[5]
            if kind not in (_BLOCK, _SKIP) or size <= 0 or size % _HEAD:
                raise ValueError(f"live-view ring corrupt at byte {pos}")
            if kind == _BLOCK:
                block = self._block(offset + _HEAD, head[1:5])
            pos += size
            self.read_pos = pos
            if kind == _BLOCK:
                yield block

    def _block(self, at: int, counts: list[int]) -> Block:
        arrays = []
        for n, dt in zip(counts[:3], _DTYPES, strict=True):
            nbytes = n * dt.itemsize
            arrays.append(self.data[at : at + nbytes].copy().view(dt))
            at += nbytes
        events = pickle.loads(self.data[at : at + counts[3]].tobytes()) if counts[3] else []
        return Block(state=arrays[0], plant=arrays[1], nozzles=arrays[2], events=events)
