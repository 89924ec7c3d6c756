"""Opening a python-can bus, and the conversions between python-can and trial frames."""

from __future__ import annotations

import contextlib
import gc
import logging
import socket
from collections.abc import Iterator
from typing import Any

import can

from recorder.can._slcan import FastSlcanBus
from trials.errors import EXIT_BAD_INPUT, BusError
from trials.source import CanFrame

__all__ = [
    "BusOpenError",
    "frame_from_message",
    "message_from_frame",
    "open_bus",
    "time_ns_from_timestamp",
]


class BusOpenError(BusError):
    """The bus could not be opened (bad interface or channel, adapter missing), or was
    asked for settings it cannot take (a speed or timeout that is not > 0): bad input."""

    exit_code = EXIT_BAD_INPUT


def time_ns_from_timestamp(timestamp: float) -> int:
    """python-can's float seconds → int64 ns without losing the sub-µs part to float
    rounding of the product (1.7e18 ns does not fit a double's mantissa)."""
    sec = int(timestamp)
    return sec * 1_000_000_000 + round((timestamp - sec) * 1e9)


def frame_from_message(msg: can.Message, channel: str) -> CanFrame:
    return CanFrame(
        time_ns=time_ns_from_timestamp(msg.timestamp),
        arbitration_id=int(msg.arbitration_id),
        is_extended_id=bool(msg.is_extended_id),
        is_error_frame=bool(msg.is_error_frame),
        is_remote_frame=bool(msg.is_remote_frame),
        dlc=int(msg.dlc),
        data=bytes(msg.data) if not msg.is_remote_frame else b"",
        channel=channel,
    )


def message_from_frame(frame: CanFrame) -> can.Message:
    return can.Message(
        timestamp=frame.time_ns * 1e-9,
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended_id,
        is_error_frame=frame.is_error_frame,
        is_remote_frame=frame.is_remote_frame,
        dlc=frame.dlc,
        data=None if frame.is_remote_frame else frame.data,
        check=False,
    )


def open_bus(*, interface: str, channel: str, bitrate: int = 500_000, **options: Any) -> can.BusABC:
    """Open ``interface``/``channel`` (any python-can interface). Raises :class:`BusError`
    with one line naming what failed.

    ``slcan`` uses :class:`~recorder.can._slcan.FastSlcanBus` (python-can's slcan bus,
    reading the serial port in bulk); ``virtual`` ignores the bitrate.
    """
    if interface not in can.VALID_INTERFACES:
        valid = ", ".join(sorted(can.VALID_INTERFACES))
        raise BusOpenError(f"unknown CAN interface {interface!r}; python-can knows: {valid}")
    if not channel:
        raise BusOpenError(f"--channel is required for the {interface} interface")
    failure = None
    with _quiet_half_built_buses():
        try:
            if interface == "virtual":
                return can.Bus(interface="virtual", channel=channel, **options)
            if interface == "slcan":
                return FastSlcanBus(channel=channel, bitrate=bitrate, **options)
            bus = can.Bus(interface=interface, channel=channel, bitrate=bitrate, **options)
        except (can.CanError, OSError, ValueError, ImportError, TypeError) as exc:
            detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            failure = BusOpenError(f"cannot open CAN {interface} channel {channel}: {detail}")
        if failure is not None:
            gc.collect()  # a bus whose constructor failed goes now, while its warning is muted
    if failure is not None:
        raise failure
    if interface == "udp_multicast":
        _widen_receive_buffer(bus)
    return bus


class _NotShutDown(logging.Filter):
    def filter(self, record: logging.LogRecord) -> bool:
        return "was not properly shut down" not in record.getMessage()


@contextlib.contextmanager
def _quiet_half_built_buses() -> Iterator[None]:
    """python-can warns "… was not properly shut down" when a bus whose constructor
    raised is collected (``udp_multicast`` with a bad group does): that is not news after
    the error line that says why it failed."""
    logger, muted = logging.getLogger("can.bus"), _NotShutDown()
    logger.addFilter(muted)
    try:
        yield
    finally:
        logger.removeFilter(muted)


#: What ``udp_multicast`` asks its socket to buffer. A frame's datagram takes ~830 bytes
#: of it (measured here), so the default 208 KiB holds 256 frames, 0.13 s of the rig's
#: 2,011 frames/s; Linux caps the request at ``net.core.rmem_max`` (4 MiB here, then
#: doubled: ~5 s), so a recorder busy writing a chunk does not drop datagrams.
_UDP_RECEIVE_BUFFER_BYTES = 4 * 1024 * 1024


def _widen_receive_buffer(bus: can.BusABC) -> None:
    sock = getattr(getattr(bus, "_multicast", None), "_socket", None)  # python-can 4.x
    if isinstance(sock, socket.socket):
        with contextlib.suppress(OSError):
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, _UDP_RECEIVE_BUFFER_BYTES)
