"""ros2msg schema text → a field tree, a fixed CDR layout where one exists, a CDR decoder.

The loader finds every field by name in the schema embedded in the log. A message whose
fields are all fixed-size (primitives, fixed arrays, nested messages of those) has one
byte layout for every message: :func:`fixed_dtype` turns it into a numpy structured
dtype so a whole chunk decodes with one gather. Anything else (strings, sequences) goes
through :func:`decode`, one message at a time.

CDR rules used (XCDR1, as ROS 2 writes it): a 4-byte encapsulation header (byte 1 odd =
little endian), then each primitive aligned to its size (at most 8) counted from the
end of the header; strings and sequences are a uint32 count then the elements; a string
count includes its NUL terminator.
"""

from __future__ import annotations

import re
import struct
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Final

import numpy as np

from pipeline._printable import printable
from trials.errors import LogFormatError

__all__ = [
    "Field",
    "MessageDef",
    "compile_decoder",
    "decode",
    "fixed_dtype",
    "leaf_names",
    "parse_schema",
]

#: ros2msg primitive → (struct code, size in bytes).
PRIMITIVES: Final[Mapping[str, tuple[str, int]]] = {
    "bool": ("?", 1),
    "byte": ("B", 1),
    "char": ("B", 1),
    "int8": ("b", 1),
    "uint8": ("B", 1),
    "int16": ("h", 2),
    "uint16": ("H", 2),
    "int32": ("i", 4),
    "uint32": ("I", 4),
    "int64": ("q", 8),
    "uint64": ("Q", 8),
    "float32": ("f", 4),
    "float64": ("d", 8),
}
_STRINGS: Final = ("string", "wstring")
_TYPE_RE: Final = re.compile(
    r"^(?P<base>[A-Za-z_][\w/]*)(?:<=(?P<sbound>\d+))?(?:\[(?P<arr>(?:<=)?\d*)\])?$"
)
_CONST_RE: Final = re.compile(r"^[A-Z][A-Z0-9_]*\s*=")


@dataclass(frozen=True)
class Field:
    """One field: ``type_name`` is a primitive, ``string``/``wstring`` or a message name.

    ``array_len`` is None for a scalar, ``n`` for a fixed array ``T[n]``; ``sequence`` is
    true for ``T[]`` and ``T[<=n]`` (length on the wire).
    """

    name: str
    type_name: str
    array_len: int | None = None
    sequence: bool = False

    @property
    def is_primitive(self) -> bool:
        return self.type_name in PRIMITIVES


@dataclass(frozen=True)
class MessageDef:
    """A parsed message: its fields in wire order and the definitions it refers to."""

    name: str
    fields: tuple[Field, ...]
    types: Mapping[str, tuple[Field, ...]]


def _norm(name: str) -> str:
    return name.replace("/msg/", "/")


def _parse_fields(text: str, where: str) -> tuple[Field, ...]:
    fields: list[Field] = []
    for raw in text.splitlines():
        line = raw.split("#", 1)[0].strip()
        if not line:
            continue
        parts = line.split(None, 1)
        if len(parts) < 2:
            raise LogFormatError(f"{where}: cannot read schema line {printable(raw.strip())}")
        type_text, rest = parts
        if _CONST_RE.match(rest):
            continue  # a constant, not on the wire
        name = rest.split(None, 1)[0]  # anything after the name is a default value
        m = _TYPE_RE.match(type_text)
        if m is None:
            what = f"the type {printable(type_text)} of {printable(name)}"
            raise LogFormatError(f"{where}: cannot read {what}")
        arr = m.group("arr")
        array_len: int | None = None
        sequence = False
        if arr is not None:
            if arr == "" or arr.startswith("<="):
                sequence = True
            else:
                array_len = int(arr)
        fields.append(Field(name, m.group("base"), array_len, sequence))
    return tuple(fields)


def parse_schema(name: str, text: str, *, where: str = "schema") -> MessageDef:
    """Parse ros2msg text (the main definition, then ``MSG: pkg/Type`` sections)."""
    sections = re.split(r"^=+\s*$", text, flags=re.MULTILINE)
    main = _parse_fields(sections[0], where)
    types: dict[str, tuple[Field, ...]] = {}
    for sec in sections[1:]:
        body = sec.strip("\n")
        first, _, rest = body.partition("\n")
        if not first.startswith("MSG:"):
            msg = f"{where}: schema section without 'MSG:' line ({printable(first)})"
            raise LogFormatError(msg)
        types[_norm(first[4:].strip())] = _parse_fields(rest, where)
    pkg = _norm(name).split("/")[0] if "/" in name else ""
    resolved = {k: tuple(_resolve(f, pkg, types, where) for f in v) for k, v in types.items()}
    fields = tuple(_resolve(f, pkg, types, where) for f in main)
    return MessageDef(_norm(name), fields, resolved)


def _resolve(f: Field, pkg: str, types: Mapping[str, object], where: str) -> Field:
    if f.is_primitive or f.type_name in _STRINGS:
        return f
    full = _norm(f.type_name)
    if full in types:
        return f if full == f.type_name else Field(f.name, full, f.array_len, f.sequence)
    candidates = [k for k in types if k == f"{pkg}/{full}" or k.endswith("/" + full)]
    if not candidates:
        what = f"field {printable(f.name)} has type {printable(f.type_name)}"
        raise LogFormatError(f"{where}: {what}, not defined")
    return Field(f.name, candidates[0], f.array_len, f.sequence)


def leaf_names(msg: MessageDef) -> list[str]:
    """Dotted names of every leaf (``stamp.sec``, ``pressure_bar``); arrays are one leaf."""
    out: list[str] = []

    def walk(fields: tuple[Field, ...], prefix: str) -> None:
        for f in fields:
            if f.is_primitive or f.type_name in _STRINGS or f.sequence or f.array_len:
                out.append(prefix + f.name)
            else:
                walk(msg.types[f.type_name], f"{prefix}{f.name}.")

    walk(msg.fields, "")
    return out


def fixed_dtype(msg: MessageDef, *, little_endian: bool = True) -> np.dtype | None:
    """The structured dtype of the CDR payload after the 4-byte header, or None.

    None when any field has a size that varies (strings, sequences). Field names are the
    dotted leaf names; alignment follows the CDR rules in the module docstring.
    """
    bo = "<" if little_endian else ">"
    names: list[str] = []
    formats: list[Any] = []
    offsets: list[int] = []
    pos = 0

    def walk(fields: tuple[Field, ...], prefix: str) -> bool:
        nonlocal pos
        for f in fields:
            if f.sequence or f.type_name in _STRINGS:
                return False
            if f.is_primitive:
                code, size = PRIMITIVES[f.type_name]
                pos += -pos % size
                fmt = np.dtype(bo + code) if size > 1 else np.dtype(code)
                names.append(prefix + f.name)
                formats.append((fmt, (f.array_len,)) if f.array_len else fmt)
                offsets.append(pos)
                pos += size * (f.array_len or 1)
            elif f.array_len:
                return False  # arrays of messages decode as lists of dicts (general path)
            elif not walk(msg.types[f.type_name], f"{prefix}{f.name}."):
                return False
        return True

    if not walk(msg.fields, ""):
        return None
    return np.dtype({"names": names, "formats": formats, "offsets": offsets, "itemsize": pos})


# Op kinds of a compiled decoder (one op a leaf; nested messages are inlined, since a
# CDR struct has no alignment or header of its own).
_SCALAR, _ARRAY, _SEQUENCE, _STRING, _MESSAGES = range(5)


def compile_decoder(msg: MessageDef) -> Callable[[Any, int, int], dict[str, Any]]:
    """A function ``(buf, start, end) -> {leaf: value}`` decoding one CDR message.

    ``buf[start:end]`` is the message with its 4-byte header. Scalars become Python
    numbers, fixed and variable arrays of primitives numpy arrays (``uint8``/``byte``
    sequences: ``bytes``), strings ``str``, arrays of messages lists of dicts. Raises
    :class:`LogFormatError` on a message shorter than its schema. The field walk is done
    once here, not once a message.
    """
    ops = _compile(msg, msg.fields, "")

    def run(buf: Any, start: int, end: int) -> dict[str, Any]:
        if end - start < 4:
            raise LogFormatError("CDR message shorter than its 4-byte header")
        le = buf[start + 1] & 1 == 1
        out: dict[str, Any] = {}
        pos = _execute(ops, buf, start + 4, start + 4, end, le, out)
        if pos > end:
            raise LogFormatError("CDR message ends inside a field")
        return out

    return run


_Op = tuple[int, str, Any, int, int]


def _compile(msg: MessageDef, fields: tuple[Field, ...], prefix: str) -> list[_Op]:
    ops: list[_Op] = []
    for f in fields:
        name = prefix + f.name
        if f.is_primitive:
            code, size = PRIMITIVES[f.type_name]
            if f.sequence:
                ops.append((_SEQUENCE, name, (code, f.type_name in ("uint8", "byte")), size, 0))
            elif f.array_len:
                ops.append((_ARRAY, name, code, size, f.array_len))
            else:
                ops.append(
                    (_SCALAR, name, (struct.Struct("<" + code), struct.Struct(">" + code)), size, 0)
                )
        elif f.type_name in _STRINGS:
            wide = f.type_name == "wstring"
            n = -1 if f.sequence else (f.array_len or 0)
            ops.append((_STRING, name, wide, 0, n))
        elif f.sequence or f.array_len:
            sub = _compile(msg, msg.types[f.type_name], "")
            ops.append((_MESSAGES, name, sub, 0, -1 if f.sequence else f.array_len or 0))
        else:
            ops.extend(_compile(msg, msg.types[f.type_name], f"{name}."))
    return ops


_U32 = (struct.Struct("<I"), struct.Struct(">I"))


def _execute(
    ops: list[_Op], buf: Any, pos: int, origin: int, end: int, le: bool, out: dict[str, Any]
) -> int:
    bo = 0 if le else 1
    for kind, name, arg, size, count in ops:
        if kind == _SCALAR:
            pos += -(pos - origin) % size
            if pos + size > end:
                raise LogFormatError(f"CDR message ends inside field {printable(name)}")
            out[name] = arg[bo].unpack_from(buf, pos)[0]
            pos += size
        elif kind in (_ARRAY, _SEQUENCE):
            if kind == _SEQUENCE:
                pos += -(pos - origin) % 4
                (count,) = _U32[bo].unpack_from(buf, pos)
                pos += 4
                code, as_bytes = arg
            else:
                code, as_bytes = arg, False
            pos += -(pos - origin) % size if count else 0
            if pos + count * size > end:
                raise LogFormatError(f"CDR message ends inside array {printable(name)}")
            raw = buf[pos : pos + count * size]
            pos += count * size
            if as_bytes:
                out[name] = bytes(raw)
            else:
                dt = np.dtype(("<" if le else ">") + code) if size > 1 else np.dtype(code)
                out[name] = np.frombuffer(raw, dtype=dt).astype(dt.newbyteorder("="))
        elif kind == _STRING:
            n_items = count or 1  # count 0: one string, not an array
            if count == -1:
                pos += -(pos - origin) % 4
                (n_items,) = _U32[bo].unpack_from(buf, pos)
                pos += 4
            values = []
            for _ in range(n_items):
                pos += -(pos - origin) % 4
                (n,) = _U32[bo].unpack_from(buf, pos)
                pos += 4
                width = 4 if arg else 1
                if pos + n * width > end:
                    raise LogFormatError(f"CDR message ends inside string {printable(name)}")
                raw = bytes(buf[pos : pos + n * width])
                pos += n * width
                if arg:
                    values.append(raw.decode("utf-32-le" if le else "utf-32-be").rstrip("\x00"))
                else:
                    values.append(raw.rstrip(b"\x00").decode("utf-8", errors="replace"))
            out[name] = values if count != 0 else values[0]
        else:  # arrays of messages
            n_items = count
            if n_items == -1:
                pos += -(pos - origin) % 4
                (n_items,) = _U32[bo].unpack_from(buf, pos)
                pos += 4
            items = []
            for _ in range(n_items):
                d: dict[str, Any] = {}
                pos = _execute(arg, buf, pos, origin, end, le, d)
                items.append(d)
            out[name] = items
    return pos


def decode(msg: MessageDef, buf: bytes | memoryview, start: int, end: int) -> dict[str, Any]:
    """Decode one CDR message with a decoder compiled for this call (see
    :func:`compile_decoder`, which a caller decoding many messages should keep)."""
    return compile_decoder(msg)(buf, start, end)
