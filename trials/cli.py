"""The ``trial`` command line. Each area registers its subcommands from its own module.

This package is the only place that imports both ``recorder`` and ``pipeline``.
"""

from __future__ import annotations

import importlib
import sys

import typer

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
    add_completion=False,
)

#: Modules that each define ``register(app)``; order is the order in ``--help``.
_COMMAND_MODULES = (
    "trials._cli_record",  # record, plans, demo
    "trials._cli_analyse",  # analyse, compare, info
    "trials._cli_report",  # report
    "trials._cli_view",  # view, replay
    "trials._cli_can",  # emulate (and the CAN options of record/replay)
    "trials._cli_regress",  # regress
    "trials._cli_repair",  # repair
)

for _name in _COMMAND_MODULES:
    importlib.import_module(_name).register(app)


def main() -> None:
    """Console-script entry point. Ctrl-C before a command has taken over exits 130; a
    usage error (an unknown option, a value of the wrong type) is one line and exit 2,
    as every other bad input is, not click's usage box."""
    try:
        code = app(standalone_mode=False)
    except KeyboardInterrupt:
        raise SystemExit(130) from None
    except NoArgsIsHelpError as exc:  # `trial` alone: its help, as `trial --help` gives
        exc.show()
        raise SystemExit(0) from None
    except ClickException as exc:
        ctx = getattr(exc, "ctx", None)
        command = getattr(ctx, "info_name", None)
        hint = f" (trial {command} --help)" if command and command != "trial" else ""
        print(f"error: {exc.format_message()}{hint or ' (trial --help)'}", file=sys.stderr)
        raise SystemExit(exc.exit_code) from None
    except typer.Abort:
        raise SystemExit(130) from None
    raise SystemExit(code if isinstance(code, int) else 0)
