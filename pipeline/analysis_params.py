"""Analysis parameters from text: ``--set stage.key=value`` and ``--params FILE.toml``.

Every key is a field of one stage's frozen parameter dataclass in :class:`AnalysisParams`
(``settling.settling_frac``, ``limit_cycle.band_hz``, ``design.delta_max_v``), so the
parser is built from the dataclasses and a new field is settable without touching this
module. A value is read as TOML (``0.05``, ``true``, ``[0.2, 10.0]``, ``"setpoint"``),
else as a plain string, as ``trial record --set`` reads plan keys, and then checked
against the field's type: float (finite; an integer is taken), int, bool, str or one of
a ``Literal``'s choices, a tuple (a TOML array of the right length), or ``none`` for a
field that may be None. The stage's own ``__post_init__`` then validates the whole.

A ``--params`` file holds one table per stage, with the same keys::

    [settling]
    settling_frac = 0.05

    [limit_cycle]
    band_hz = [0.2, 10.0]

The file is applied first, ``--set`` on top. Every failure is an
:class:`~trials.errors.AnalysisParamsError` naming the key, and an unknown key lists the
valid ones.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
import types
import typing
from collections.abc import Mapping, Sequence
from functools import cache
from pathlib import Path
from typing import Any, Literal

from pipeline.analyse import AnalysisParams
from trials.errors import AnalysisParamsError

__all__ = ["describe", "load_params", "param_keys", "with_overrides"]

#: How a field that may be None is set to None from the command line or a file.
NONE_TEXT = "none"


@cache
def _fields() -> dict[str, dict[str, Any]]:
    """stage -> field -> its resolved type (the dataclasses' annotations are strings)."""
    out: dict[str, dict[str, Any]] = {}
    for stage in dataclasses.fields(AnalysisParams):
        cls = typing.get_type_hints(AnalysisParams)[stage.name]
        hints = typing.get_type_hints(cls)
        out[stage.name] = {f.name: hints[f.name] for f in dataclasses.fields(cls)}
    return out


def param_keys() -> list[str]:
    """Every settable key, ``stage.field``, in the order of :class:`AnalysisParams`."""
    return [f"{stage}.{name}" for stage, names in _fields().items() for name in names]


def _unknown(where: str, key: str) -> AnalysisParamsError:
    stage, _, _name = key.partition(".")
    if stage in _fields():
        valid = ", ".join(f"{stage}.{n}" for n in _fields()[stage])
        return AnalysisParamsError(f"{where}: unknown key {key!r}; {stage} takes {valid}")
    stages = ", ".join(_fields())
    return AnalysisParamsError(
        f"{where}: unknown key {key!r}; keys are STAGE.NAME with STAGE one of {stages} "
        f"(e.g. settling.settling_frac)"
    )


def _text_value(text: str) -> Any:
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text.strip()


def _coerce(where: str, value: Any, kind: Any) -> Any:
    """``value`` as ``kind`` (a resolved annotation), or AnalysisParamsError."""
    origin = typing.get_origin(kind)
    args = typing.get_args(kind)
    if origin in (types.UnionType, typing.Union):
        is_none = value is None or (isinstance(value, str) and value.lower() == NONE_TEXT)
        if is_none and type(None) in args:
            return None
        inner = [a for a in args if a is not type(None)]
        if len(inner) == 1:
            return _coerce(where, value, inner[0])
        raise AnalysisParamsError(f"{where}: cannot set a field of type {kind}")
    if origin is Literal:
        if value in args:
            return value
        choices = ", ".join(repr(a) for a in args)
        raise AnalysisParamsError(f"{where}: expected one of {choices}, got {value!r}")
    if origin is tuple:
        if not isinstance(value, list | tuple):
            msg = f"{where}: expected an array, e.g. [0.2, 10.0], got {value!r}"
            raise AnalysisParamsError(msg)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_coerce(f"{where}[{i}]", v, args[0]) for i, v in enumerate(value))
        if len(value) != len(args):
            raise AnalysisParamsError(
                f"{where}: expected {len(args)} values, got {len(value)} ({value!r})"
            )
        pairs = enumerate(zip(value, args, strict=True))
        return tuple(_coerce(f"{where}[{i}]", v, a) for i, (v, a) in pairs)
    if kind is bool:
        if isinstance(value, bool):
            return value
        raise AnalysisParamsError(f"{where}: expected true or false, got {value!r}")
    if kind is int:
        if isinstance(value, int) and not isinstance(value, bool):
            return value
        raise AnalysisParamsError(f"{where}: expected an integer, got {value!r}")
    if kind is float:
        if isinstance(value, int | float) and not isinstance(value, bool):
            if not math.isfinite(value):
                raise AnalysisParamsError(f"{where}: must be finite, got {value!r}")
            return float(value)
        raise AnalysisParamsError(f"{where}: expected a number, got {value!r}")
    if kind is str:
        if isinstance(value, str):
            return value
        raise AnalysisParamsError(f"{where}: expected a string, got {value!r}")
    raise AnalysisParamsError(f"{where}: cannot set a field of type {kind}")


def _apply(params: AnalysisParams, changes: Sequence[tuple[str, str, Any]]) -> AnalysisParams:
    """``params`` with each (where, dotted key, raw value) applied, stage by stage."""
    by_stage: dict[str, dict[str, tuple[str, Any]]] = {}
    for where, key, raw in changes:
        stage, dot, name = key.partition(".")
        if not dot or stage not in _fields() or name not in _fields()[stage]:
            raise _unknown(where, key)
        by_stage.setdefault(stage, {})[name] = (where, _coerce(where, raw, _fields()[stage][name]))
    out = params
    for stage, values in by_stage.items():
        try:
            given = {n: v for n, (_w, v) in values.items()}
            new = dataclasses.replace(getattr(out, stage), **given)
        except (ValueError, TypeError) as exc:
            wheres = ", ".join(w for w, _v in values.values())
            raise AnalysisParamsError(f"{wheres}: {exc}") from None
        out = dataclasses.replace(out, **{stage: new})
    return out


def with_overrides(params: AnalysisParams, overrides: Sequence[str]) -> AnalysisParams:
    """``params`` with every ``stage.key=value`` of ``overrides`` applied."""
    changes: list[tuple[str, str, Any]] = []
    for item in overrides:
        key, sep, text = item.partition("=")
        key = key.strip()
        if not sep or not key:
            msg = f"--set {item!r}: expected stage.key=value, e.g. settling.settling_frac=0.05"
            raise AnalysisParamsError(msg)
        changes.append((f"--set {key}", key, _text_value(text)))
    return _apply(params, changes)


def _from_file(params: AnalysisParams, path: Path) -> AnalysisParams:
    try:
        doc = tomllib.loads(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise AnalysisParamsError(f"{path}: cannot read it ({exc.strerror or exc})") from None
    except UnicodeDecodeError:
        raise AnalysisParamsError(f"{path}: not a TOML file (not UTF-8 text)") from None
    except tomllib.TOMLDecodeError as exc:
        raise AnalysisParamsError(f"{path}: not valid TOML ({exc})") from None
    changes: list[tuple[str, str, Any]] = []
    for stage, table in doc.items():
        if not isinstance(table, dict):
            raise _unknown(str(path), stage)
        changes.extend((f"{path}: {stage}.{k}", f"{stage}.{k}", v) for k, v in table.items())
    return _apply(params, changes)


def load_params(
    *, params_file: Path | None = None, overrides: Sequence[str] = ()
) -> AnalysisParams:
    """The defaults, then ``params_file`` (TOML), then ``overrides`` (``--set``)."""
    params = AnalysisParams()
    if params_file is not None:
        params = _from_file(params, params_file)
    return with_overrides(params, overrides)


def describe(changed: Mapping[str, Any]) -> str:
    """``settling.settling_frac=0.05, ...`` or ``defaults``."""
    if not changed:
        return "defaults"
    return ", ".join(f"{k}={v}" for k, v in changed.items())
