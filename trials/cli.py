"""The ``trial`` command line. Each area registers its subcommands from its own module.

This package is the only place that imports both ``recorder`` and ``pipeline``.
"""

from __future__ import annotations

import importlib
import sys
from importlib import metadata
from typing import Annotated

import typer
from typer.core import TyperCommand

from trials._cli_feedback import EXIT_INTERRUPTED, interrupted_line
from trials._cli_help import TrialCommand, TrialGroup

try:  # typer 0.2x carries its own click
    from typer._click.exceptions import ClickException, NoArgsIsHelpError
except ImportError:  # pragma: no cover - older typer on the click package
    from click.exceptions import ClickException, NoArgsIsHelpError  # type: ignore[no-redef,assignment,import-not-found,unused-ignore]

__all__ = ["app", "main"]

app = typer.Typer(
    name="trial",
    help="Record, analyse, view and replay field trials of a sprayer's pressure control.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    cls=TrialGroup,
)

#: Modules that each define ``register(app)``; order is the order in ``--help``.
_COMMAND_MODULES = (
    "trials._cli_record",  # record, plans, demo
    "trials._cli_analyse",  # analyse, compare, info
    "trials._cli_report",  # report
    "trials._cli_identify",  # identify
    "trials._cli_view",  # view, replay
    "trials._cli_can",  # emulate (and the CAN options of record/replay)
    "trials._cli_regress",  # regress
    "trials._cli_repair",  # repair
    "trials._cli_export",  # export
    "trials._cli_campaign",  # batch, query, campaign
    "trials._cli_sweep",  # sweep, stability
    "trials._cli_robust",  # robustness
)

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)
for _info in app.registered_commands:  # one help style for all (trials._cli_help)
    if _info.cls in (None, TyperCommand):  # typer's default, not a command's own class
        _info.cls = TrialCommand


def _version() -> str:
    """The installed distribution's version; a tree run without installing has none."""
    try:
        return metadata.version("trial")
    except metadata.PackageNotFoundError:
        return "unknown (not installed)"


def _show_version(value: bool) -> None:
    if value:
        print(f"trial {_version()}")
        raise typer.Exit(0)


@app.callback()
def _trial(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_show_version, is_eager=True, help="Show the version and exit."
        ),
    ] = False,
) -> None:
    """Record, analyse, view and replay field trials of a sprayer's pressure control."""


def _command_names() -> set[str]:
    return {info.name for info in app.registered_commands if info.name}


def main() -> None:
    """Console-script entry point. Ctrl-C before a command has taken over exits 130; a
    usage error (an unknown option, a value of the wrong type) is one line and exit 2,
    as every other bad input is, not click's usage box."""
    try:
        code = app(prog_name="trial", standalone_mode=False)  # `python -m trials` too
    except KeyboardInterrupt:  # before a command took over (see trials._cli_feedback)
        print(interrupted_line(), file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
    except NoArgsIsHelpError as exc:  # `trial` alone: its help, as `trial --help` gives
        exc.show()
        raise SystemExit(0) from None
    except ClickException as exc:
        ctx = getattr(exc, "ctx", None)
        command = getattr(ctx, "info_name", None)
        if command in (None, "trial"):  # some parser errors carry the group's context
            command = next((a for a in sys.argv[1:] if a in _command_names()), command)
        hint = f" (trial {command} --help)" if command and command != "trial" else ""
        print(f"error: {exc.format_message()}{hint or ' (trial --help)'}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except typer.Abort:
        print(interrupted_line(), file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
    raise SystemExit(code if isinstance(code, int) else 0)
