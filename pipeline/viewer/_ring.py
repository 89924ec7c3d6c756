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
to a multiple of 64 bytes. A record never wraps: where the end of the ring (or of the
writer's lap, see :attr:`RingWriter.lap_bytes`) is too short for it, a ``_SKIP`` head
sends the reader back to the start.
"""

from __future__ import annotations

import contextlib
import mmap
import os
import pickle
import struct
import tempfile
from collections.abc import Iterator, Sequence
from typing import Final

import numpy as np

from trials.contract import FIXED_DTYPES, PLANT_DTYPE, STATE_DTYPE
from trials.source import Block

__all__ = ["RING_BYTES", "RingReader", "RingWriter"]

#: Capacity of the ring: ~5 min of a 1 kHz trial at 1× pace, ~2 s of the simulator flat out.
RING_BYTES: Final = 64 * 1024 * 1024
_HEAD: Final = 64
_FIRST_LAP: Final = 1024 * 1024
_BLOCK: Final = 1
_SKIP: Final = 2
#: The dtypes of the fixed-size topics, in the contract's order (state, plant, nozzles).
_DTYPES: Final = tuple(FIXED_DTYPES.values())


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


_POS: Final = struct.Struct("<Q")
_RECORD_HEAD: Final = struct.Struct("<6Q")


class _Ring:
    """The mapping both ends share. The writer's path is plain ``mmap`` and ``struct``
    calls: with the recorder asleep between blocks its caches are cold, and each numpy
    call it saves is worth several microseconds then."""

    def __init__(self, fd: int, capacity_bytes: int) -> None:
        if capacity_bytes <= 0 or capacity_bytes % _HEAD:
            raise ValueError(f"capacity must be a positive multiple of {_HEAD} bytes")
        self.fd = fd
        self.capacity_bytes = capacity_bytes
        self._map = mmap.mmap(fd, _HEAD + capacity_bytes)

    @property
    def read_pos(self) -> int:
        (pos,) = _POS.unpack_from(self._map, 0)
        return int(pos)

    @read_pos.setter
    def read_pos(self, pos: int) -> None:
        _POS.pack_into(self._map, 0, pos)

    def head_at(self, offset: int) -> tuple[int, ...]:
        """The six words of the record head at ``offset`` (into the data)."""
        return tuple(_RECORD_HEAD.unpack_from(self._map, _HEAD + offset))

    def set_head(self, offset: int, *words: int) -> None:
        _RECORD_HEAD.pack_into(self._map, _HEAD + offset, *words, *([0] * (6 - len(words))))

    def close(self) -> None:
        """Unmap and close the descriptor (idempotent)."""
        if self._map.closed:
            return
        self._map.close()
        with contextlib.suppress(OSError):
            os.close(self.fd)


def _raw(array: np.ndarray, dtype: np.dtype) -> np.ndarray:
    if array.dtype is not dtype and array.dtype != dtype:
        array = array.astype(dtype)
    return array if array.flags.c_contiguous else np.ascontiguousarray(array)


class RingWriter(_Ring):
    """The recorder's end: creates the shared memory and writes blocks into it."""

    def __init__(self, capacity_bytes: int = RING_BYTES) -> None:
        super().__init__(_shared_fd(_HEAD + capacity_bytes), capacity_bytes)
        #: Where the next record goes (absolute).
        self.write_pos = 0
        #: Where the writer goes back to the start: it grows (to the capacity) when a
        #: record finds the ring full or is over a quarter of it, so a recording at 1×
        #: pace keeps reusing its first MiB instead of faulting in fresh pages (~4 µs
        #: each, far more in a VM) for five minutes.
        self.lap_bytes = min(capacity_bytes, _FIRST_LAP)

    def put(self, blocks: Sequence[Block]) -> bool:
        """Copy ``blocks`` in as one record (their arrays joined); ``False`` (nothing
        written) if it does not fit in the space the reader has handed back."""
        columns = [[_raw(getattr(b, f), dt) for b in blocks] for f, dt in FIXED_DTYPES.items()]
        listed = [e for b in blocks for e in b.events]
        events = pickle.dumps(listed, protocol=pickle.HIGHEST_PROTOCOL) if listed else b""
        rows = [sum(a.shape[0] for a in arrays) for arrays in columns]
        nbytes = sum(n * dt.itemsize for n, dt in zip(rows, _DTYPES, strict=True))
        size = _round_up(_HEAD + nbytes + len(events))
        if 4 * size > self.lap_bytes:
            self._grow(4 * size)
        offset = self.write_pos % self.capacity_bytes
        skip = self.capacity_bytes - offset if offset + size > self.lap_bytes else 0
        free = self.capacity_bytes - (self.write_pos - self.read_pos)
        if skip + size > free:
            self._grow(2 * self.lap_bytes)
            return False
        if skip:
            self.set_head(offset, _SKIP, skip)
            self.write_pos += skip
            offset = 0
        out = self._map
        out.seek(_HEAD + offset + _HEAD)
        for arrays in columns:
            for a in arrays:
                out.write(a.data)  # its buffer, copied once
        out.write(events)
        self.set_head(offset, _BLOCK, *rows, len(events), size)
        self.write_pos += size
        return True

    def _grow(self, lap_bytes: int) -> None:
        self.lap_bytes = min(self.capacity_bytes, _round_up(max(lap_bytes, self.lap_bytes)))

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
            kind, *counts, size = self.head_at(offset)
            if kind == _SKIP:
                size = counts[0]
            if kind not in (_BLOCK, _SKIP) or size <= 0 or size % _HEAD:
                raise ValueError(f"live-view ring corrupt at byte {pos}")
            block = self._block(offset + _HEAD, counts) if kind == _BLOCK else None
            pos += size
            self.read_pos = pos
            if block is not None:
                yield block

    def _block(self, at: int, counts: list[int]) -> Block:
        arrays = []
        at += _HEAD  # the data start after the map's own header
        for n, dt in zip(counts[: len(_DTYPES)], _DTYPES, strict=True):
            nbytes = n * dt.itemsize
            arrays.append(np.frombuffer(self._map[at : at + nbytes], dtype=dt))
            at += nbytes
        event_bytes = counts[len(_DTYPES)]
        events = pickle.loads(self._map[at : at + event_bytes]) if event_bytes else []
        return Block(state=arrays[0], plant=arrays[1], nozzles=arrays[2], events=events)
