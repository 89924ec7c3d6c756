"""What every stage result is: checks, its JSON and back, a data frame.

:class:`StageResult` is the protocol the report relies on: a result gives its
:meth:`~StageResult.checks` (lines of the check table), its JSON section
(:meth:`~StageResult.to_dict`, JSON-safe, non-finite numbers as ``null``), a
``pandas.DataFrame`` (:meth:`~StageResult.to_dataframe`), and rebuilds itself from that
JSON (:meth:`~StageResult.from_dict`): ``type(r).from_dict(r.to_dict()).to_dict() ==
r.to_dict()``. What the JSON does not carry (a stage's parameters, the arrays a renderer
draws) comes back as its default; a rebuilt result is for reading and rendering, not for
feeding to another stage.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from typing import Any, Protocol, Self, TypeVar

from ._check import Check

__all__ = ["StageResult", "build", "one_row_frame"]


class StageResult(Protocol):
    """The interface of a stage's result (see the module docstring)."""

    def checks(self) -> list[Check]: ...

    def to_dict(self) -> dict[str, Any]: ...

    def to_dataframe(self) -> Any: ...

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Self: ...


_T = TypeVar("_T")


def build(cls: type[_T], d: Mapping[str, Any], **given: Any) -> _T:
    """``cls`` (a dataclass) from the keys of ``d`` that are its fields, ``given`` on top.

    Keys of ``d`` that are not fields (derived values such as ``reason`` or
    ``passes_theorem2``) are left out: the rebuilt object derives them again. A missing
    field without a default is a ``TypeError``: a JSON that lacks one is not this
    result's.
    """
    names = {f.name for f in dataclasses.fields(cls)}  # type: ignore[arg-type]
    values = {k: v for k, v in d.items() if k in names}
    values.update(given)
    return cls(**values)


def one_row_frame(d: Mapping[str, Any]) -> Any:
    """The scalar entries of ``d`` as a one-row data frame (for one-value results)."""
    import pandas as pd

    row = {k: v for k, v in d.items() if v is None or isinstance(v, bool | int | float | str)}
    return pd.DataFrame([row])
