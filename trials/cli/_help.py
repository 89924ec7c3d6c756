"""How ``trial COMMAND --help`` reads: one style for every command, set in one place.

typer 0.2x (the one with its own copy of click) shows a parameter's Python type in angle
brackets (``<bool>`` after a flag, ``<str>``, ``<list[str]>``), names a required argument
``{log}`` and an optional one ``[folder]`` on the usage line, and keeps a docstring's
line breaks, so help wraps where the source did rather than at the terminal's width.
:class:`TrialCommand` and :class:`TrialGroup` restore click's conventions for every
command at once: nothing after a flag; after an option, an upper-case metavar (``TEXT``,
``INTEGER``, ``FLOAT``, ``PATH``, ``[sim|can]``) unless the option names its own
(``--json PATH``); arguments in upper case (``LOG``, ``LOGS...``, ``[FOLDER]``); each
paragraph of a docstring reflowed (a paragraph starting with ``\\b`` is kept as written,
as click does).
"""

from __future__ import annotations

import enum
import inspect
from pathlib import PurePath
from typing import Any, get_args, get_origin

from typer.core import TyperArgument, TyperCommand, TyperGroup

__all__ = ["TrialCommand", "TrialGroup", "reflow"]

#: click's names for the plain types, as typer showed them before 0.2x.
_TYPE_NAMES: dict[type, str] = {str: "TEXT", int: "INTEGER", float: "FLOAT", bool: "BOOLEAN"}


def reflow(text: str | None) -> str | None:
    """``text`` (a docstring) with the line breaks inside each paragraph removed."""
    if not text:
        return text
    paragraphs = inspect.cleandoc(text).split("\n\n")
    return "\n\n".join(
        p if p.startswith("\b") else " ".join(line.strip() for line in p.splitlines())
        for p in paragraphs
    )


def _type_name(param: Any) -> str | None:
    """click's metavar for a parameter's type, or None when typer gives no descriptor
    (an older typer on the click package, which already shows click's names)."""
    desc = getattr(param, "type_descriptor", None)
    if desc is None:
        return None
    if desc.choices:
        values = [c.value if isinstance(c, enum.Enum) else c for c in desc.choices]
        return "[" + "|".join(str(v) for v in values) + "]"
    annotation = desc.annotation
    if get_origin(annotation) is list:  # a repeatable option: each use takes one value
        (annotation,) = get_args(annotation)
    if isinstance(annotation, type) and issubclass(annotation, PurePath):
        return "PATH"
    if isinstance(annotation, type):
        return _TYPE_NAMES.get(annotation, annotation.__name__.upper())
    return None


class _Argument(TyperArgument):
    """An argument whose type column reads like an option's (``PATH``, not ``<path>``)."""

    def display_type_rich(self, ctx: Any) -> str | None:
        return _type_name(self)


def _restyle(param: Any) -> None:
    """Give ``param`` click's metavar (idempotent: an explicit one is kept)."""
    if param.param_type_name == "argument":
        if param.metavar is None:
            name = str(param.name).upper()
            param.metavar = name if param.nargs == 1 else f"{name}..."
        if isinstance(param, TyperArgument) and not isinstance(param, _Argument):
            # typer builds its own TyperArgument and offers no hook for another class;
            # _Argument only overrides a method, so the instance can take it on.
            param.__class__ = _Argument
    elif param.metavar is None:
        flag = getattr(param, "is_flag", False) or getattr(param, "count", False)
        metavar = "" if flag else _type_name(param)
        if metavar is not None:
            param.metavar = metavar


class _Restyled:
    """What :class:`TrialCommand` and :class:`TrialGroup` share."""

    def get_params(self, ctx: Any) -> list[Any]:
        params: list[Any] = super().get_params(ctx)  # type: ignore[misc]
        for param in params:  # the --help option is made here, so restyle here
            _restyle(param)
        return params


class TrialCommand(_Restyled, TyperCommand):
    """A ``trial`` subcommand, with the help style of this module."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["help"] = reflow(kwargs.get("help"))
        super().__init__(*args, **kwargs)

    def collect_usage_pieces(self, ctx: Any) -> list[str]:
        pieces = [self.options_metavar] if self.options_metavar else []
        for param in self.get_params(ctx):
            if param.param_type_name != "argument":
                pieces.extend(param.get_usage_pieces(ctx))
            elif param.required:
                pieces.append(str(param.metavar))
            else:
                pieces.append(f"[{param.metavar}]")
        return pieces


class TrialGroup(_Restyled, TyperGroup):
    """The ``trial`` group, with the help style of this module."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        kwargs["help"] = reflow(kwargs.get("help"))
        super().__init__(*args, **kwargs)
