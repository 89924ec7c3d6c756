"""File bytes as they may appear in an error or a warning: printable ASCII, or hex.

A damaged or foreign file puts arbitrary bytes where a topic, a schema line or a
metadata value should be. Echoed as they are, they garble the terminal (control
characters, escape sequences) and tell the user nothing; a few bytes of hex say what
was there.
"""

from __future__ import annotations

from typing import Final

__all__ = ["plain", "printable"]

_ASCII: Final = frozenset(range(0x20, 0x7F))


def printable(value: str | bytes, *, limit: int = 60) -> str:
    """``value`` quoted when it is printable ASCII (cut to ``limit`` characters with
    ``...``), else as ``bytes 89 4d 43 ... (N bytes)``: the first 8 bytes in hex (of its
    UTF-8 for a ``str``, where a byte the file had that was not UTF-8 is ``ef bf bd``)."""
    raw = value.encode("utf-8", errors="replace") if isinstance(value, str) else value
    if all(b in _ASCII for b in raw):
        text = raw.decode("ascii")
        return repr(text if len(text) <= limit else text[:limit] + "...")
    shown = " ".join(f"{b:02x}" for b in raw[:8])
    return f"bytes {shown}{' ...' if len(raw) > 8 else ''} ({len(raw)} bytes)"


def plain(value: str | bytes, *, limit: int = 60) -> str:
    """``value`` as is when it is printable ASCII, else :func:`printable` (hex): for
    names (topics, schema names) that read best unquoted."""
    raw = value.encode("utf-8", errors="replace") if isinstance(value, str) else value
    if all(b in _ASCII for b in raw) and len(raw) <= limit:
        return raw.decode("ascii")
    return printable(raw, limit=limit)
