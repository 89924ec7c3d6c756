"""The ``trial`` command line: the top layer, a thin shell over the library.

One module a group of commands (``record``, ``analyse``, ``view``, ...), each a function
whose docstring is its help; :func:`_commands` below registers them all, in one place,
behind one error boundary (``trials.cli._common.handles_errors``: a
:class:`~trials.errors.TrialError` is one line on stderr and its ``exit_code``). This
package is the only one that imports both ``recorder`` and ``pipeline``, and nothing but
the entry point (``trial``, ``python -m trials``) and the tests imports it
(tests/test_layers.py).
"""

from __future__ import annotations

import sys
from collections.abc import Callable
from typing import Annotated, Any

import typer

import trials
from trials.cli._common import handles_errors
from trials.cli._feedback import EXIT_INTERRUPTED, forget_unhandled_interrupt, interrupted_line
from trials.cli._help import TrialCommand, TrialGroup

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


def _commands() -> tuple[tuple[str, Callable[..., Any]], ...]:
    """Every subcommand, by name, in the order of ``--help``: the one place they are
    registered."""
    from trials.cli import (
        analyse,
        campaign,
        can,
        export,
        identify,
        record,
        regress,
        repair,
        report,
        robust,
        sweep,
        view,
    )

    return (
        ("record", record.record_command),
        ("plans", record.plans_command),
        ("demo", record.demo_command),
        ("analyse", analyse.analyse),
        ("compare", analyse.compare),
        ("info", analyse.info),
        ("report", report.report),
        ("identify", identify.identify),
        ("view", view.view),
        ("replay", view.replay),
        ("emulate", can.emulate_command),
        ("regress", regress.regress),
        ("repair", repair.repair),
        ("export", export.export),
        ("batch", campaign.batch),
        ("query", campaign.query),
        ("campaign", campaign.campaign),
        ("sweep", sweep.sweep),
        ("stability", sweep.stability),
        ("robustness", robust.robustness),
    )


# Every command behind the one error boundary (a TrialError: one line, its exit code),
# in one help style (trials.cli._help).
for _name, _command in _commands():
    app.command(_name, cls=TrialCommand)(handles_errors(_command))


def _version() -> str:
    """The software's version (the one the build reads, ``trials/_version.py``)."""
    return trials.__version__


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
    except KeyboardInterrupt:  # before a command took over (see trials.cli._feedback)
        forget_unhandled_interrupt()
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
        forget_unhandled_interrupt()
        print(interrupted_line(), file=sys.stderr)
        raise SystemExit(EXIT_INTERRUPTED) from None
    raise SystemExit(code if isinstance(code, int) else 0)
