"""python-can's slcan bus with a bulk serial reader.

The stock ``slcanBus._read`` reads the port one byte per call (a ``select`` and a
``read`` system call per byte): about 22 bytes a frame, so a busy bus (10,000 frames/s,
220 kB/s) costs more than a core. This subclass reads whatever the port holds at once
and splits lines from its buffer; the protocol handling (parsing, sending, opening,
closing) stays python-can's own.
"""

from __future__ import annotations

import re
from typing import Final

import serial
from can.exceptions import error_check
from can.interfaces.slcan import slcanBus

__all__ = ["FastSlcanBus"]

_TERMINATOR: Final = re.compile(rb"[\r\a]")


class FastSlcanBus(slcanBus):
    """slcan adapter on a serial port (USB CDC, a pseudo-terminal, ``socket://``...)."""

    def _read(self, timeout: float | None) -> str | None:
        deadline = serial.Timeout(timeout)
        buf: bytearray = self._buffer
        port = self.serialPortOrig
        while True:
            found = _TERMINATOR.search(buf)
            if found is not None:
                end = found.end()
                line = bytes(buf[:end]).decode("ascii", errors="replace")
                del buf[:end]
                return line
            # a vanished adapter (unplugged, pty closed) raises here: python-can's
            # CanOperationError, as the stock reader does
            with error_check("Could not read from serial device"):
                data = port.read(max(1, port.in_waiting))
            if data:
                buf.extend(data)
                continue
            if deadline.expired():
                return None
